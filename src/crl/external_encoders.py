"""A researcher's own encoder, named by its factory: ``module:function``, ``path/to/file.py:function`` or
``entry:NAME`` (an installed package's entry point in ``crl.encoders``), with optional keyword arguments:
``mine.py:cnn(features=64, weights="w.pt")``.

The factory is called with the keyword arguments (literals) and returns a ``torch.nn.Module``; ``weights``, crl's own
keyword, is a state-dict file loaded into it afterwards. The module maps depth stacks in metres ``[B, stack, H, W]``
to features ``[B, d]``. ``crl probe`` probes it, ``crl pretrain --encoder`` trains it with an objective (crl's decoder
on its features), ``crl finetune --encoder-mode frozen`` trains the policy head on its features, and the policy file
records
the factory and the module's weights, so ``crl evaluate`` flies it like any other policy. Its input is checked by
one pass on the dataset's or world's shape before any work: a module that cannot take it is one line, exit 2.
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import importlib.metadata
import importlib.util
import pickle
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from crl.errors import UserError

if TYPE_CHECKING:
    import torch

FACTORY = re.compile(r"^(?P<module>[A-Za-z_][\w.]*|.+?\.py):(?P<function>[A-Za-z_]\w*)(?:\((?P<kwargs>.*)\))?$",
                     re.DOTALL)
"""``module:function``, ``path/to/file.py:function`` or ``entry:NAME``, each with optional keyword arguments."""
ENTRY_POINTS = "crl.encoders"
"""The entry-point group ``entry:NAME`` looks in: a package declares ``NAME = "its.module:function"`` there."""
WEIGHTS = "weights"
"""The keyword crl keeps for itself: a state-dict file loaded into the module after the factory built it."""


def is_factory(source: str | None) -> bool:
    """Whether ``source`` names an encoder factory rather than an ``encoder.pt`` (a file of that name wins)."""
    return bool(source) and FACTORY.match(str(source)) is not None and not Path(str(source)).is_file()


@dataclass(frozen=True)
class Factory:
    """A parsed factory: where the function is, its keyword arguments and the weights file crl loads (or None)."""

    module: str
    function: str
    kwargs: dict
    weights: str | None


def parse(source: str) -> Factory:
    """``source`` as a ``Factory``: keyword arguments must be literals (``features=64, weights="w.pt"``); an entry
    point is looked up in ``ENTRY_POINTS``."""
    match = FACTORY.match(source)
    if match is None:
        raise UserError(f"encoder factory {source!r} is not module:function, path/to/file.py:function or entry:NAME "
                        "(each with optional keyword arguments, e.g. mine.py:cnn(features=64, weights='w.pt'))")
    kwargs = {}
    if match["kwargs"] is not None and match["kwargs"].strip():
        try:
            call = ast.parse(f"f({match['kwargs']})", mode="eval").body
            if not isinstance(call, ast.Call) or call.args:
                raise ValueError("positional arguments")
            kwargs = {k.arg: ast.literal_eval(k.value) for k in call.keywords}
            if None in kwargs:
                raise ValueError("**")
        except (SyntaxError, ValueError) as error:
            raise UserError(f"encoder factory {source!r}: its arguments must be keywords with literal values, such as "
                            f"(features=64, weights='w.pt') ({error})".splitlines()[0]) from None
    weights = kwargs.pop(WEIGHTS, None)
    if weights is not None and not isinstance(weights, str):
        raise UserError(f"encoder factory {source!r}: weights must be a file path, got {weights!r}")
    module, function = match["module"], match["function"]
    if module == "entry":
        module, function = _entry_point(function, source)
    return Factory(module, function, kwargs, weights)


def _entry_point(name: str, source: str) -> tuple[str, str]:
    found = [e for e in importlib.metadata.entry_points(group=ENTRY_POINTS) if e.name == name]
    if not found:
        raise UserError(f"encoder factory {source!r}: no installed package declares {name!r} in the entry-point "
                        f"group {ENTRY_POINTS!r}; install it, or name module:function")
    module, _, function = found[0].value.partition(":")
    return module.strip(), function.strip()


def canonical(source: str) -> str:
    """The factory as a policy file records it: an entry point resolved, a file's path and the weights' made
    absolute, so workers and later runs find them."""
    factory = parse(source)
    module = factory.module
    if module.endswith(".py"):
        module = str(Path(module).expanduser().resolve())
    kwargs = dict(factory.kwargs)
    if factory.weights is not None:
        kwargs[WEIGHTS] = str(Path(factory.weights).expanduser().resolve())
    arguments = ", ".join(f"{key}={value!r}" for key, value in kwargs.items())
    return f"{module}:{factory.function}" + (f"({arguments})" if arguments else "")


def _module(name: str, source: str):
    if name.endswith(".py"):
        path = Path(name).expanduser()
        if not path.is_file():
            raise UserError(f"encoder factory {source!r}: {str(path)!r} does not exist")
        # One module per file, named by its path: the same file imported twice is one module.
        module_name = "crl_user_encoder_" + hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:12]
        if module_name in sys.modules:
            return sys.modules[module_name]
        spec = importlib.util.spec_from_file_location(module_name, path)
        if spec is None or spec.loader is None:
            raise UserError(f"encoder factory {source!r}: {str(path)!r} is not a Python module")
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module
        try:
            spec.loader.exec_module(module)
        except Exception as error:
            del sys.modules[module_name]
            raise UserError(f"encoder factory {source!r}: importing {str(path)!r} failed "
                            f"({type(error).__name__}: {error})".splitlines()[0]) from None
        return module
    try:
        return importlib.import_module(name)
    except ImportError as error:
        raise UserError(f"encoder factory {source!r}: module {name!r} is not importable ({error}); install it, put "
                        "its folder on PYTHONPATH, or name its file (path/to/file.py:function)") from None


@dataclass
class ExternalEncoder:
    """What ``build`` gives: the module and how many features it gives."""

    module: torch.nn.Module
    feature_dim: int


def build(source: str, stack: int, image_size: int, device: str = "cpu", load_weights: bool = True) -> ExternalEncoder:
    """The factory's module (called with its keyword arguments, then its ``weights`` file loaded unless
    ``load_weights`` is off: a policy file brings its own), checked on one batch of depth
    ``[2, stack, image_size, image_size]``, all 5 m."""
    import torch

    parsed = parse(source)
    factory = getattr(_module(parsed.module, source), parsed.function, None)
    if not callable(factory):
        raise UserError(f"encoder factory {source!r}: {parsed.module!r} has no function {parsed.function!r}")
    try:
        module = factory(**parsed.kwargs)
    except Exception as error:
        raise UserError(f"encoder factory {source!r} failed ({type(error).__name__}: {error})".splitlines()[0]
                        ) from None
    if not isinstance(module, torch.nn.Module):
        raise UserError(f"encoder factory {source!r} returned a {type(module).__name__}, not a torch.nn.Module")
    if parsed.weights is not None and load_weights:
        try:
            state = torch.load(Path(parsed.weights).expanduser(), map_location="cpu", weights_only=True)
            module.load_state_dict(state)
        except (OSError, RuntimeError, TypeError, AttributeError, pickle.UnpicklingError) as error:
            raise UserError(f"encoder factory {source!r}: its weights {parsed.weights!r} do not load into the module "
                            f"({type(error).__name__}: {error})".splitlines()[0]) from None
    module = module.to(device).eval()
    shape = (2, stack, image_size, image_size)
    try:
        with torch.no_grad():
            features = module(torch.full(shape, 5.0, device=device))
    except Exception as error:
        raise UserError(f"encoder {source!r} does not take depth of shape {list(shape)} (batch, stack, height, width, "
                        f"in metres) as this data gives it: {type(error).__name__}: {error}".splitlines()[0]) from None
    if not isinstance(features, torch.Tensor) or features.dim() != 2 or features.shape[0] != shape[0]:
        found = list(features.shape) if isinstance(features, torch.Tensor) else type(features).__name__
        raise UserError(f"encoder {source!r} gave {found} for depth of shape {list(shape)}; it must give features "
                        "[batch, d]")
    return ExternalEncoder(module, int(features.shape[1]))
