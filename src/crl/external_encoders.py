"""A researcher's own encoder, named by its factory: ``module:function`` or ``path/to/file.py:function``.

The factory takes no arguments (weights and settings are its own business: load them inside it) and returns a
``torch.nn.Module`` that maps depth stacks in metres ``[B, stack, H, W]`` to features ``[B, d]``. ``crl probe``
probes it, ``crl finetune --encoder-mode frozen`` trains the policy head on its features, and the policy file records
the factory and the module's weights, so ``crl evaluate`` flies it like any other policy. Its input is checked by
one pass on the dataset's or world's shape before any work: a module that cannot take it is one line, exit 2.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from crl.errors import UserError

FACTORY = re.compile(r"^(?P<module>[A-Za-z_][\w.]*|.+\.py):(?P<function>[A-Za-z_]\w*)$")


def is_factory(source: str | None) -> bool:
    """Whether ``source`` names an encoder factory rather than an ``encoder.pt`` (a file of that name wins)."""
    return bool(source) and FACTORY.match(str(source)) is not None and not Path(str(source)).is_file()


def canonical(source: str) -> str:
    """The factory as a policy file records it: a file's path made absolute, so workers and later runs find it."""
    match = FACTORY.match(source)
    module = match["module"]
    if module.endswith(".py"):
        module = str(Path(module).expanduser().resolve())
    return f"{module}:{match['function']}"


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

    module: object
    feature_dim: int


def build(source: str, stack: int, image_size: int, device: str = "cpu") -> ExternalEncoder:
    """The factory's module, checked on one batch of depth ``[2, stack, image_size, image_size]``, all 5 m."""
    import torch

    match = FACTORY.match(source)
    if match is None:
        raise UserError(f"encoder factory {source!r} is not module:function or path/to/file.py:function")
    factory = getattr(_module(match["module"], source), match["function"], None)
    if not callable(factory):
        raise UserError(f"encoder factory {source!r}: {match['module']!r} has no function {match['function']!r}")
    try:
        module = factory()
    except Exception as error:
        raise UserError(f"encoder factory {source!r} failed ({type(error).__name__}: {error})".splitlines()[0]
                        ) from None
    if not isinstance(module, torch.nn.Module):
        raise UserError(f"encoder factory {source!r} returned a {type(module).__name__}, not a torch.nn.Module")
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
