"""The merge/YAML engine: defaults < preset < YAML file < flags < --set, type-checked by the dataclass fields.

A preset is a small dict of overrides per section; the ``sim`` section applies to every config
that holds a ``SimConfig``, so artifacts made at one preset fit each other (image size, stack,
variants).
"""

from __future__ import annotations

import dataclasses
import difflib
import logging
import re
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from crl.config.checks import check_finite
from crl.config.presets import PRESETS
from crl.errors import UserError, check_choice
from crl.files import atomic_write_text

MAX_YAML_VALUES = 100_000
"""Values a YAML document may expand to through its aliases; a config has a few hundred (an alias bomb, 10^9)."""
MAX_YAML_BYTES = 1_000_000
"""A config file's largest size; ``crl config show`` writes a few KB."""


class YamlLoader(yaml.SafeLoader):
    """Safe YAML that reads ``1e-3`` as a number, as YAML 1.2 does (PyYAML's 1.1 rules need ``1.0e-3``), and
    refuses what a config never holds: a key given twice (the last would silently win) and aliases that
    expand past ``MAX_YAML_VALUES`` values (an alias bomb)."""

    def compose_document(self):
        node = super().compose_document()
        if expanded_size(node) > MAX_YAML_VALUES:
            raise yaml.composer.ComposerError(
                None, None, f"its aliases expand to more than {MAX_YAML_VALUES:,} values", node.start_mark)
        return node

    def construct_mapping(self, node, deep=False):
        seen: dict = {}
        for key_node, _ in node.value if isinstance(node, yaml.MappingNode) else []:
            if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *base` then overriding a key is YAML's own idiom
                continue
            key, line = self.construct_object(key_node, deep=True), key_node.start_mark.line + 1
            try:
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"the key {key!r} is given twice (lines {seen[key]} and {line})",
                        key_node.start_mark)
                seen[key] = line
            except TypeError:  # an unhashable key: SafeLoader refuses it below
                continue
        return super().construct_mapping(node, deep)


def expanded_size(root: yaml.Node) -> int:
    """How many values ``root`` holds once every alias is expanded, counted up to just past the limit."""
    sizes: dict[int, int] = {}

    def size(node: yaml.Node) -> int:
        if id(node) not in sizes:
            sizes[id(node)] = MAX_YAML_VALUES + 1  # a node that holds itself never ends
            children = node.value if isinstance(node, yaml.SequenceNode) else (
                [n for pair in node.value for n in pair] if isinstance(node, yaml.MappingNode) else [])
            total = 1
            for child in children:
                total += size(child)
                if total > MAX_YAML_VALUES:
                    break
            sizes[id(node)] = total
        return sizes[id(node)]

    return size(root)


YamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"))

TRUE_WORDS = ("true", "yes", "on", "1")
FALSE_WORDS = ("false", "no", "off", "0")


def _type_name(annotation: Any) -> str:
    names = {bool: "true or false", int: "an integer", float: "a number", str: "text"}
    origin = typing.get_origin(annotation)
    if origin is list:
        return f"a list of {_type_name(typing.get_args(annotation)[0])} values"
    if origin is tuple:
        return f"a list of {len(typing.get_args(annotation))} numbers"
    if origin is dict:
        return "a mapping of settings"
    return names.get(annotation, getattr(annotation, "__name__", str(annotation)))


def _coerce(value: Any, annotation: Any, where: str) -> Any:  # noqa: C901 (25: one branch per type; to split)
    """Check a YAML or --set value against the field's declared type and convert it; else a UserError.

    Conversions are the lossless ones: text that spells a number or a boolean (PyYAML reads ``1e-3``
    as text), an integral float for an int, a comma list for a list, a list for a tuple.
    """
    origin = typing.get_origin(annotation)
    if dataclasses.is_dataclass(annotation):
        if isinstance(annotation, type) and isinstance(value, annotation):  # typed already (the plan's entries)
            return value
        if not isinstance(value, dict):
            raise UserError(f"{where} must be a mapping of settings, got {value!r}")
        return merge(annotation(), value, where)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        options = [a for a in typing.get_args(annotation) if a is not type(None)]
        for option in options[:-1]:  # the first that takes it: text, else a mapping of settings (PolicySpec)
            try:
                return _coerce(value, option, where)
            except UserError:
                continue
        return _coerce(value, options[-1], where)
    if annotation is Any:
        return value
    if value is None:
        raise UserError(f"{where} needs a value ({_type_name(annotation)}), got none")
    wrong = UserError(f"{where} must be {_type_name(annotation)}, got {value!r}")
    if origin is dict:
        if not isinstance(value, dict):
            raise wrong
        return dict(value)
    if origin in (list, tuple):
        if isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise wrong
        items = typing.get_args(annotation)
        if origin is tuple:
            if len(value) != len(items):
                raise wrong
            return tuple(_coerce(v, t, f"{where}[{i}]") for i, (v, t) in enumerate(zip(value, items)))
        return [_coerce(v, items[0] if items else Any, f"{where}[{i}]") for i, v in enumerate(value)]
    if annotation is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in TRUE_WORDS + FALSE_WORDS:
            return value.strip().lower() in TRUE_WORDS
        raise wrong
    if annotation in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            raise wrong
        try:
            number = float(value) if isinstance(value, str) else value
        except ValueError:
            raise wrong from None
        if annotation is float:
            return float(number)
        if isinstance(number, float) and not number.is_integer():
            raise wrong
        try:
            return int(value) if isinstance(value, str) and value.strip().lstrip("+-").isdigit() else int(number)
        except (OverflowError, ValueError):  # inf, nan
            raise wrong from None
    if annotation is str:
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            raise wrong
        return str(value)
    return value


def setting_names(config, where: str = "") -> list[str]:
    """Every dotted setting of ``config``, nested configs' fields included."""
    names = []
    for f in dataclasses.fields(config):
        path = f"{where}.{f.name}" if where else f.name
        value = getattr(config, f.name)
        names += setting_names(value, path) if dataclasses.is_dataclass(value) else [path]
    return names


def _unknown_setting(config, path: str, where: str) -> UserError:
    """The closest names by spelling (difflib), also when the section was left out (num_uavs -> sim.num_uavs)."""
    known = setting_names(config, where)
    leaf = path.rpartition(".")[2]
    close = [n for n in known if n.rpartition(".")[2] == leaf]
    close += [n for n in difflib.get_close_matches(path, known, n=3, cutoff=0.75) if n not in close]
    close += [n for n in known if n not in close and leaf in n.rpartition(".")[2]][:3 - len(close)]
    stage = where.partition(".")[0] or getattr(config, "section", "")
    hint = f"did you mean {' or '.join(close[:3])}?" if close else f"known: {', '.join(known[:12])}, ..."
    return UserError(f"unknown setting {path!r}; {hint} (crl config show {stage} lists every setting)")


def merge(config, overrides: dict[str, Any], where: str = ""):
    """Return a copy of ``config`` with ``overrides`` (nested dicts for nested configs) applied, type-checked."""
    if not overrides:
        return config
    if not isinstance(overrides, dict):
        raise UserError(f"{where or 'the settings'} must be a mapping of settings, got {overrides!r}")
    hints = typing.get_type_hints(type(config))
    names = {f.name for f in dataclasses.fields(config)}
    changes = {}
    for key, value in overrides.items():
        key = str(key).replace("-", "_")
        path = f"{where}.{key}" if where else key
        if key not in names:
            raise _unknown_setting(config, path, where)
        if key in changes:  # num-uavs and num_uavs
            raise UserError(f"{path} is given twice; keep one")
        current = getattr(config, key)
        if dataclasses.is_dataclass(current) and isinstance(value, dict):
            changes[key] = merge(current, value, path)
        elif isinstance(current, dict) and isinstance(value, dict):  # reproduce's per-stage overrides
            changes[key] = _merge_dicts(current, value)
        else:
            changes[key] = _coerce(value, hints[key], path)
    return dataclasses.replace(config, **changes)


def _merge_dicts(base: dict, overrides: dict) -> dict:
    """``--set pretrain.lr=1e-4`` adds to a preset's ``pretrain: {max_steps: 400}`` rather than replacing it."""
    merged = dict(base)
    for key, value in overrides.items():
        both = isinstance(merged.get(key), dict) and isinstance(value, dict)
        merged[key] = _merge_dicts(merged[key], value) if both else value
    return merged


def parse_sets(cls, assignments: list[str] | None) -> dict[str, Any]:
    """``["sim.num_uavs=3", "episodes=5"]`` -> nested overrides; values are read as YAML (3 is an int).

    A key may start with the stage's own section (``collect.episodes`` for CollectConfig).
    """
    flat: dict[str, Any] = {}
    for assignment in assignments or []:
        key, equals, text = assignment.partition("=")
        key = key.strip()
        if not equals or not key:
            raise UserError(f"--set {assignment!r} is not KEY=VALUE; e.g. --set sim.num_uavs=4")
        try:
            value = yaml.load(text, YamlLoader) if text.strip() else None
        except yaml.YAMLError:
            value = text
        flat[key] = value  # the same key twice: the last wins, as with any repeated flag
    return nested(flat, "--set", cls)


def nested(settings: dict[str, Any], where: str, cls=None) -> dict[str, Any]:
    """Dotted keys (``sim.num_uavs: 2``) as nested mappings, at any depth, in a config file as on ``--set``; a top
    key may start with ``cls``'s own section (``collect.episodes`` for CollectConfig). A setting given both dotted and
    nested (``sim.num_uavs`` beside ``sim: {num_uavs: 3}``) is refused: neither would be seen to win."""
    names = {f.name for f in dataclasses.fields(cls)} if cls is not None else set()
    result: dict[str, Any] = {}
    for key, value in settings.items():
        path = str(key).split(".") if isinstance(key, str) else [key]
        if cls is not None and len(path) > 1 and path[0] == cls.section and path[0] not in names:
            path = path[1:]
        _put(result, path, nested(value, where) if isinstance(value, dict) else value, where)
    return result


def _put(target: dict, path: list, value: Any, where: str, above: str = "") -> None:
    """``value`` at ``path`` in ``target``; a mapping is merged into one already there, any other meeting is a
    setting given twice."""
    head, *rest = path
    name = f"{above}.{head}" if above else str(head)
    if rest:
        inner = target.setdefault(head, {})
        if not isinstance(inner, dict):
            raise UserError(f"{where} gives {name} both a value and settings inside it; keep one")
        _put(inner, rest, value, where, name)
    elif isinstance(value, dict) and isinstance(target.get(head), dict):
        for key, item in value.items():
            _put(target[head], [key], item, where, name)
    elif head in target:
        raise UserError(f"{where} gives {name} twice (once as a dotted key); keep one")
    else:
        target[head] = value


def preset_overrides(cls, preset: str) -> dict[str, Any]:
    """The preset's overrides for ``cls``, with the ``sim`` section routed into its SimConfig."""
    check_choice("preset", preset, PRESETS)
    sections = PRESETS[preset]
    overrides = dict(sections.get(cls.section, {}))
    if "sim" in {f.name for f in dataclasses.fields(cls)} and "sim" in sections:
        overrides["sim"] = {**sections["sim"], **overrides.get("sim", {})}
    return overrides


def load_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.exists():
        raise UserError(f"config file {str(path)!r} does not exist")
    if not path.is_file():  # a folder, a FIFO (which would block the read), a device such as /dev/null
        kind = "a folder" if path.is_dir() else "not a regular file"
        raise UserError(f"config file {str(path)!r} is {kind}; give a YAML file (`crl config show STAGE > FILE`)")
    if path.stat().st_size > MAX_YAML_BYTES:
        raise UserError(f"config file {str(path)!r} is {path.stat().st_size / 1e6:.0f} MB; a config file is at most "
                        f"{MAX_YAML_BYTES / 1e6:.0f} MB (`crl config show` writes a few KB)")
    try:
        data = yaml.load(path.read_text(), YamlLoader) or {}
    except UnicodeDecodeError as error:
        raise UserError(f"config file {str(path)!r} is not UTF-8 text (byte {error.start}); save it as UTF-8") from None
    except yaml.YAMLError as error:
        raise UserError(f"config file {str(path)!r} is not valid YAML: {error}".splitlines()[0]) from None
    if not isinstance(data, dict):
        raise UserError(f"config file {str(path)!r} must hold a mapping of settings")
    return data


def build(cls, preset: str = "paper", config_file: str | Path | None = None, sets: list[str] | None = None,
          check: bool = True, **flags):
    """defaults < preset < YAML file < flags (flags given as None are left out) < ``--set KEY=VALUE``."""
    config = merge(cls(), preset_overrides(cls, preset))
    if config_file is not None:
        config = merge(config, nested(load_yaml(config_file), f"config file {str(config_file)!r}", cls))
    config = merge(config, nested({k: v for k, v in flags.items() if v is not None}, "the flags"))
    config = merge(config, parse_sets(cls, sets))
    if check:
        validate(config)
    logging.getLogger(__name__).debug("%s settings (--preset %s):\n%s", cls.section, preset,
                                      config_yaml(config).rstrip())
    return config


def validate(config) -> None:
    """Run ``validate()`` on the config and every nested config that has one.

    These are the checks the config layer can make alone (types, ranges, settings that exclude
    each other). Names of registered plug-ins (shapes, weathers, objectives, methods, suites) are
    checked by the layer that owns the registry, when its stage starts.
    """
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            validate(value)
    check_finite(config, "sim" if getattr(config, "section", "") == "sim" else "")
    if hasattr(config, "validate"):
        config.validate()


def to_dict(config) -> dict[str, Any]:
    """Plain data (lists, not tuples) for YAML and JSON artifacts."""

    def plain(value):
        if isinstance(value, tuple):
            return [plain(v) for v in value]
        if isinstance(value, list):
            return [plain(v) for v in value]
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        return value

    return plain(dataclasses.asdict(config))


def from_dict(cls, data: dict[str, Any]):
    """Rebuild a config stored in an artifact.

    A field the artifact predates takes its ``absent_means`` metadata, the value that gave the old behaviour
    (``shape_sizing: equal``), not today's default: an old dataset or run keeps meaning what it meant.
    """
    return merge(cls(), with_absent_values(cls, data))


def with_absent_values(cls, data: dict[str, Any]) -> dict[str, Any]:
    """``data`` with every field it lacks that declares ``absent_means`` filled in, nested configs too."""
    if not isinstance(data, dict):
        return data
    filled = dict(data)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name not in filled:
            if "absent_means" in f.metadata:
                filled[f.name] = f.metadata["absent_means"]
        elif dataclasses.is_dataclass(hints.get(f.name)):
            filled[f.name] = with_absent_values(hints[f.name], filled[f.name])
    return filled


def config_yaml(config) -> str:
    """Every setting as YAML, in field order; ``--config`` reads it back to the same config."""
    return yaml.safe_dump(to_dict(config), sort_keys=False)


def dump_yaml(config, path: str | Path) -> None:
    atomic_write_text(path, config_yaml(config))
