"""What each config field is for, declared once in its metadata (``field(..., metadata={"role": "machine"})``).

A role says which comparisons may pass the setting by: a resumed run, a dataset's fingerprint, a study's
reductions and its finished-stage markers name the roles they ignore (``differences()``, ``without_roles()``),
so a new setting is one field with its role, never a name added to a list beside it.
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from typing import Any

RESULT = "result"
"""The default role (no ``role`` in the metadata): the setting decides what the stage makes."""
ROLES = {
    "machine": "where and how fast it runs (device, workers, backend): a rerun on another machine may change it",
    "run": "paths it writes and how it is run (out, overwrite, resume): no part of what it makes",
    "resume-safe": "how long or how often (episodes, checkpoint_every): a resumed run may change it",
    "input": "a path to what it reads (data, encoder, policies): the file decides the result, not its name",
    "arm": "what a study varies between its runs (seed, objective, method): decides the result, sets no scale",
    "scale": "how large a study is against the paper's (seeds, runs, evaluation episodes): its reductions list it",
}
"""The closed vocabulary besides ``RESULT``; a role outside it is a bug in the config module that declares it."""
RESUME_MAY_CHANGE = ("machine", "run", "resume-safe")
"""Roles a resumed run (pretrain, finetune, a collect rerun) may change; every other setting must match its own."""
REPRODUCE_NEVER_LISTS = ("machine", "run", "input", "arm")
"""A study's reductions against the paper are the settings of every other role: its scale."""


def role_of(cls, name: str) -> str:
    """The role ``cls`` declares for the field ``name``; ``RESULT`` for a plain dict's keys and retired names."""
    field = _fields(cls).get(name) if cls is not None else None
    role = field.metadata.get("role", RESULT) if field is not None else RESULT
    if role != RESULT and role not in ROLES:
        raise ValueError(f"{cls.__name__}.{name} declares role {role!r}; roles are {', '.join(ROLES)} or none")
    return role


def fields_of_role(cls, role: str) -> tuple[str, ...]:
    """``cls``'s fields that declare ``role``, in field order."""
    return tuple(name for name in _fields(cls) if role_of(cls, name) == role)


def without_roles(settings: dict[str, Any], cls, ignore: tuple[str, ...]) -> dict[str, Any]:
    """``settings`` (a config as plain data) without its top-level fields of the ``ignore`` roles."""
    return {key: value for key, value in settings.items() if role_of(cls, key) not in ignore}


def differences(old: dict[str, Any], new: dict[str, Any], ignore: tuple[str, ...] = (), cls=None,
                where: str = "") -> dict[str, tuple[Any, Any]]:
    """``{"sim.num_uavs": (2, 4), ...}``: every setting, nested ones by dotted path, whose value differs.

    Settings of the ``ignore`` roles (as ``cls`` and its nested configs declare them) are passed by. Keys
    are ``new``'s in order, then ``old``'s others that ``cls`` still declares: a stored setting this crl has
    retired can't be given again, so it differs from nothing. A missing key reads as the field's default (a
    setting added since the file was written ran at its default before it existed), or None where none is declared.
    """
    known = _fields(cls) if cls is not None else None
    keys = list(new) + [key for key in old if key not in new and (known is None or key in known)]
    changes = {}
    for key in keys:
        if role_of(cls, key) in ignore:
            continue
        path = f"{where}{key}"
        before, after = (side[key] if key in side else _default(cls, key) for side in (old, new))
        if isinstance(before, dict) and isinstance(after, dict):
            changes.update(differences(before, after, ignore, _nested_config(cls, key), path + "."))
        elif before != after:
            changes[path] = (before, after)
    return changes


def _default(cls, name: str) -> Any:
    field = _fields(cls).get(name) if cls is not None else None
    if field is None or field.default_factory is not dataclasses.MISSING:
        return None  # a nested config or list: its stored form is compared, not a made-up one
    return None if field.default is dataclasses.MISSING else field.default


@functools.cache
def _fields(cls) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(cls)}


def _nested_config(cls, name: str):
    """The config class of ``cls``'s field ``name`` (``LossConfig | None`` too), or None for a plain dict."""
    if cls is None or name not in _fields(cls):
        return None
    annotation = typing.get_type_hints(cls)[name]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        annotation = next((a for a in typing.get_args(annotation) if a is not type(None)), None)
    return annotation if dataclasses.is_dataclass(annotation) else None


def settings_set_by(cls) -> set[str]:
    """The other configs' settings (``"evaluate.episodes"``) that ``cls``'s fields decide, from their ``sets``."""
    return {path for f in dataclasses.fields(cls) for path in f.metadata.get("sets", ())}
