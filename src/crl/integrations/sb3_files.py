"""Reading an SB3 model zip without running code it carries.

SB3 stores the entries of a model's ``data`` that are not plain JSON (its policy class, spaces, schedules, policy
keyword arguments) as cloudpickle, and its loader unpickles them: a zip can run any code on load (a pickled
``os.system`` in ``lr_schedule`` does). Here each such entry is unpickled with a restricted unpickler that builds
only what a model needs (gymnasium spaces, numpy arrays, SB3's own policy, buffer, extractor and schedule classes,
torch activations and optimizers, crl's encoder extractor), and the results are handed to SB3's loader as
``custom_objects``, which then unpickles nothing. Schedules and settings only training reads are replaced where they
are code (a lambda). Anything else (a user's own extractor class, a function by value) is refused in one line
unless the model is given as ``sb3-trusted:PATH``; its weights are read weights-only by SB3 either way.
"""

from __future__ import annotations

import base64
import importlib
import io
import json
import pickle
import zipfile
from pathlib import Path
from typing import Any

from crl.errors import UserError

SERIALIZED = ":serialized:"

_PLAIN = {
    "builtins": {"set", "frozenset", "slice", "complex", "tuple", "list", "dict", "bytearray", "bytes", "bool",
                 "int", "float", "str", "object", "range"},
    "collections": {"OrderedDict", "deque"},
    "copyreg": {"_reconstructor"},
    "numpy": {"dtype", "ndarray"},
    "numpy._core.numeric": {"_frombuffer"},
    "numpy.core.numeric": {"_frombuffer"},
    "numpy._core.multiarray": {"_reconstruct", "scalar"},
    "numpy.core.multiarray": {"_reconstruct", "scalar"},
    "numpy.random._pickle": {"__generator_ctor", "__bit_generator_ctor", "__randomstate_ctor"},
    "numpy.random._generator": {"Generator"},  # a space's seeded np_random
    "numpy.random._pcg64": {"PCG64", "PCG64DXSM"},
    "numpy.random._mt19937": {"MT19937"},
    "numpy.random._philox": {"Philox"},
    "numpy.random._sfc64": {"SFC64"},
    "numpy.random.mtrand": {"RandomState"},
    "numpy.random.bit_generator": {"SeedSequence", "__pyx_unpickle_SeedSequence"},
}
"""Plain data, numpy's array and generator constructors: the globals a space or an array pickles with."""

TRAINING_ONLY = {"lr_schedule": None, "learning_rate": 0.0, "clip_range": 0.2, "clip_range_vf": None,
                 "exploration_schedule": None, "train_freq": 1, "replay_buffer_class": None,
                 "rollout_buffer_class": None, "ep_info_buffer": None, "ep_success_buffer": None}
"""Entries a deterministic ``predict`` never reads, and what stands in for one that is code (None: SB3's default;
``lr_schedule`` and ``exploration_schedule`` are rebuilt by SB3 from the plain settings)."""


def _allowed_class(module: str, name: str):
    """The class ``module.name`` if it is one a model may hold, else None (its module is imported only if listed)."""
    if not module.startswith(("gymnasium.spaces", "stable_baselines3.", "torch.nn.modules.", "torch.optim.",
                              "crl.integrations.sb3")):
        return None
    found = getattr(importlib.import_module(module), name, None)
    if not isinstance(found, type):
        return None
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.buffers import BaseBuffer
    from stable_baselines3.common.policies import BasePolicy
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit
    from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule, LinearSchedule

    kinds = (spaces.Space, BasePolicy, BaseBuffer, BaseFeaturesExtractor, torch.optim.Optimizer)
    if issubclass(found, kinds) or found in (TrainFreq, TrainFrequencyUnit, ConstantSchedule, FloatSchedule,
                                             LinearSchedule):
        return found
    if module.startswith("torch.nn.modules.activation") and issubclass(found, torch.nn.Module):
        return found
    return None


class RefusedGlobal(pickle.UnpicklingError):
    def __init__(self, module: str, name: str):
        super().__init__(f"{module}.{name}")
        self.qualified = f"{module}.{name}"


class _Restricted(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if name in _PLAIN.get(module, ()):
            return super().find_class(module, name)
        found = _allowed_class(module, name)
        if found is None:
            raise RefusedGlobal(module, name)
        return found


def model_data(path: Path) -> dict[str, Any]:
    """The zip's ``data`` entry as JSON, its serialized entries left serialized."""
    with zipfile.ZipFile(path) as archive:
        return json.loads(archive.read("data"))


def safe_objects(data: dict[str, Any], path: Path) -> dict[str, Any]:
    """Every serialized entry of ``data``, built by the restricted unpickler or replaced (``TRAINING_ONLY``); a
    ``UserError`` naming the entry and what it holds where neither is possible."""
    objects = {}
    for key, entry in data.items():
        if not (isinstance(entry, dict) and SERIALIZED in entry):
            continue
        try:
            objects[key] = _Restricted(io.BytesIO(base64.b64decode(entry[SERIALIZED]))).load()
        except RefusedGlobal as refused:
            if key not in TRAINING_ONLY:
                raise UserError(
                    f"SB3 model {str(path)!r} holds {refused.qualified} in its {key!r} entry, which crl does not "
                    f"unpickle (a pickle can run any code); if you trust the file, give it as sb3-trusted:{path}"
                ) from None
            objects[key] = TRAINING_ONLY[key]
        except (pickle.UnpicklingError, ValueError, TypeError, EOFError, AttributeError, ImportError) as error:
            raise UserError(f"SB3 model {str(path)!r}: its {key!r} entry cannot be read ({type(error).__name__})"
                            ) from None
    return objects
