"""Typed configs, presets and YAML round-trip: the one source of defaults.

One module per stage's settings (``sim``, ``collect``, ``pretrain``, ``finetune``, ``evaluate``,
``reproduce``), the presets (``presets``), the merge/YAML engine (``engine``) and what each field is for
(``roles``). The config layer sits at the bottom: it imports no stage and no simulator, so names of
registered plug-ins are checked by their owners (see ``crl.registry``). ``from crl.config import X``
works for all of them.
"""

from crl.config.collect import INTERVENTION_VARIANTS, CollectConfig
from crl.config.engine import (
                               build,
                               config_yaml,
                               dump_yaml,
                               from_dict,
                               load_yaml,
                               merge,
                               parse_sets,
                               preset_overrides,
                               setting_names,
                               to_dict,
                               validate,
)
from crl.config.evaluate import EvaluateConfig
from crl.config.finetune import (
                               ENCODER_MODES,
                               PRETRAINED_ENCODER_MODES,
                               PRETRAINED_METHOD,
                               RANDOM_ENCODER,
                               FinetuneConfig,
)
from crl.config.loss import LossConfig
from crl.config.presets import PRESETS
from crl.config.pretrain import PretrainConfig
from crl.config.reproduce import ReproduceConfig
from crl.config.roles import RESULT, RESUME_MAY_CHANGE, ROLES, differences, role_of, without_roles
from crl.config.sim import SimConfig

__all__ = [
    "CollectConfig", "ENCODER_MODES", "EvaluateConfig", "FinetuneConfig", "INTERVENTION_VARIANTS", "LossConfig",
    "PRESETS", "PRETRAINED_ENCODER_MODES", "PRETRAINED_METHOD", "PretrainConfig", "RANDOM_ENCODER", "RESULT",
    "RESUME_MAY_CHANGE", "ROLES", "ReproduceConfig", "SimConfig", "build", "config_yaml", "differences", "dump_yaml",
    "from_dict", "load_yaml", "merge", "parse_sets", "preset_overrides", "role_of", "setting_names", "to_dict",
    "validate", "without_roles",
]
