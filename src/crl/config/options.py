"""Which config fields are command-line flags, declared once in their metadata (``metadata={"flag": Flag()}``).

A stage command's per-setting options are made from ``flag_fields(cls)`` (``crl.cli_options``): the flag's
name, its help (the ``Flag``'s, else the field's docstring) and its type (the field's annotation), so a setting
with a flag is one field, never an option, a help text and a ``build(...)`` argument restated in ``cli.py``.
This module reads metadata and source only; it imports no command-line library and no registry.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import re
import textwrap
import typing
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Flag:
    """How a config field shows on its stage's command line; on a nested config (``PretrainConfig.loss``), that its
    own flags are the command's too."""

    help: str | None = None
    """Help text; ``{objectives}`` and the like are a registry's names, filled in by the CLI (``crl.cli_options``).
    None: the field's docstring."""
    name: str | None = None
    """The option, e.g. ``--loss-form``; None: ``--`` and the field's name with dashes."""
    argument: bool = False
    """A positional argument (``crl pretrain DATA``) rather than an option."""
    repeat: bool = False
    """A list given as a repeated option (``--policy A --policy B``) rather than one comma list."""


@dataclass(frozen=True)
class FlagField:
    """A flag as the CLI makes it: the setting's dotted path, its type and its help, resolved from the field."""

    path: str
    """``loss.form``: the key ``build(...)`` takes it under."""
    annotation: Any
    flag: Flag
    help: str | None

    @property
    def parameter(self) -> str:
        """The command function's parameter name (``loss_form``)."""
        return self.path.replace(".", "_")

    @property
    def option(self) -> str:
        return _option(self.flag, self.path.rpartition(".")[2])


def flag_fields(cls, where: str = "") -> list[FlagField]:
    """``cls``'s fields that declare a ``Flag``, in field order; a ``Flag`` on a nested config brings its flags."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    names = {f.name: _option(f.metadata["flag"], f.name) for f in dataclasses.fields(cls) if "flag" in f.metadata}
    found = []
    for f in dataclasses.fields(cls):
        if "flag" not in f.metadata:
            continue
        if dataclasses.is_dataclass(hints[f.name]):  # PretrainConfig.loss: --loss-form
            found += flag_fields(hints[f.name], f"{where}{f.name}.")
        else:
            flag = f.metadata["flag"]
            text = flag.help if flag.help is not None else _as_help(docs.get(f.name), names)
            found.append(FlagField(f"{where}{f.name}", hints[f.name], flag, text))
    return found


def _option(flag: Flag, name: str) -> str:
    return flag.name or "--" + name.replace("_", "-")


@functools.cache
def field_docs(cls) -> dict[str, str]:
    """Each field's docstring (the string literal under it in the class body), by field name."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    return {stmt.target.id: inspect.cleandoc(after.value.value)
            for stmt, after in zip(body, body[1:])
            if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)
            and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)}


def _as_help(doc: str | None, flags: dict[str, str]) -> str | None:
    """A docstring as one line of help: ````out```` of a field with a flag reads ``--out``, other markup plain.

    Its braces are doubled: a help text is a template the CLI fills with registry names, a docstring is not.
    """
    if doc is None:
        return None
    text = re.sub(r"``([^`]+)``", lambda m: flags.get(m.group(1), m.group(1)), " ".join(doc.split()))
    return text.replace("{", "{{").replace("}", "}}")
