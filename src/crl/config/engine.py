"""The merge/YAML engine: defaults < preset < YAML file < flags, typed by the dataclass fields.

A preset is a small dict of overrides per section; the ``sim`` section applies to every config
that holds a ``SimConfig``, so artifacts made at one preset fit each other (image size, stack,
variants).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from crl.config.checks import check_finite
from crl.config.presets import PRESETS
from crl.errors import UserError, check_choice
from crl.files import atomic_write_text


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    """Turn YAML/CLI values into the field's declared type (tuples from lists, nested configs)."""
    origin = typing.get_origin(annotation)
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, dict):
            raise UserError(f"{where} must be a mapping of settings, got {value!r}")
        return merge(annotation(), value, where)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        options = [a for a in typing.get_args(annotation) if a is not type(None)]
        return _coerce(value, options[0], where)
    if origin in (tuple, list):
        if origin is list and isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise UserError(f"{where} must be a list, got {value!r}")
        return tuple(float(v) for v in value) if origin is tuple else list(value)
    if annotation is bool and isinstance(value, str):
        return value.lower() in ("1", "true", "yes", "on")
    if annotation in (int, float) and not isinstance(value, bool):
        try:
            return annotation(value)
        except (TypeError, ValueError):
            raise UserError(f"{where} must be a number, got {value!r}") from None
    return value


def merge(config, overrides: dict[str, Any], where: str = ""):
    """Return a copy of ``config`` with ``overrides`` (nested dicts for nested configs) applied."""
    if not overrides:
        return config
    hints = typing.get_type_hints(type(config))
    names = {f.name for f in dataclasses.fields(config)}
    changes = {}
    for key, value in overrides.items():
        key = key.replace("-", "_")
        path = f"{where}.{key}" if where else key
        if key not in names:
            raise UserError(f"unknown setting {path!r}; known: {', '.join(sorted(names))}")
        current = getattr(config, key)
        if dataclasses.is_dataclass(current) and isinstance(value, dict):
            changes[key] = merge(current, value, path)
        else:
            changes[key] = _coerce(value, hints[key], path)
    return dataclasses.replace(config, **changes)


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
    if not path.is_file():
        raise UserError(f"config file {str(path)!r} does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except UnicodeDecodeError as error:
        raise UserError(f"config file {str(path)!r} is not UTF-8 text (byte {error.start}); save it as UTF-8") from None
    except yaml.YAMLError as error:
        raise UserError(f"config file {str(path)!r} is not valid YAML: {error}".splitlines()[0]) from None
    if not isinstance(data, dict):
        raise UserError(f"config file {str(path)!r} must hold a mapping of settings")
    return data


def build(cls, preset: str = "paper", config_file: str | Path | None = None, **flags):
    """defaults < preset < YAML file < flags (flags given as None are left out)."""
    config = merge(cls(), preset_overrides(cls, preset))
    if config_file is not None:
        config = merge(config, load_yaml(config_file))
    config = merge(config, _nest({k: v for k, v in flags.items() if v is not None}))
    validate(config)
    return config


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    """``{"sim.num_uavs": 4}`` -> ``{"sim": {"num_uavs": 4}}``."""
    nested: dict[str, Any] = {}
    for key, value in flat.items():
        *parents, leaf = key.split(".")
        target = nested
        for parent in parents:
            target = target.setdefault(parent, {})
        target[leaf] = value
    return nested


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
    """Rebuild a config stored in an artifact."""
    return merge(cls(), data)


def dump_yaml(config, path: str | Path) -> None:
    atomic_write_text(path, yaml.safe_dump(to_dict(config), sort_keys=False))
