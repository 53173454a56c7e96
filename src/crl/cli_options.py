"""A stage command's options: one per ``Flag`` field of its config (``crl.config.options``), and the ones every
stage command takes (``--preset``, ``--config``, ``--set``, ``--quiet``, ``--verbose``).

``@config_flags(CollectConfig)`` puts one typer option (or argument) per flag field in front of the command's
own parameters and hands the command their values as ``flags``, ready for ``build(cls, ..., **flags)``: a
value not given is None, so the preset, ``--config`` and ``--set`` decide it as before. ``@stage_options``
adds the common five and hands the command the built config and whether progress is wanted instead.
"""

from __future__ import annotations

import functools
import inspect
import logging
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any, Optional

import typer

from crl.cli_config import ConfigOption, PresetOption, SetOption
from crl.cli_data import QuietOption, _one_of, switch
from crl.config import build
from crl.config.options import FlagField, flag_fields

VerboseOption = switch(False, "--verbose", "-v", help="Debug messages, and tracebacks of OS errors.")


def setup_cli_logging(quiet: bool, verbose: bool) -> bool:
    """Route crl's and Lightning's messages through stdlib logging on stderr; True when progress is wanted."""
    from crl.progress import setup_logging

    setup_logging(logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO)
    return not quiet


class Choices(list):
    """A registry's names in a help template: ``{suites}`` reads ``a, b or c``, ``{suites:,}`` reads ``a, b, c``."""

    def __format__(self, spec: str) -> str:
        return ", ".join(self) if spec == "," else _one_of(self)


def config_flags(cls, choices: dict[str, Any]) -> Callable:
    """Decorate a stage command ``(flags: dict, ...own options)`` with ``cls``'s flags as its leading parameters.

    ``choices`` fills the help templates (``{objectives}``) with registry names, read when the command is made.
    """
    fields = flag_fields(cls)
    values = {name: Choices(names) for name, names in choices.items()}

    def decorate(command: Callable) -> Callable:
        hints = typing.get_type_hints(command)
        own = [p.replace(annotation=hints[p.name]) for p in inspect.signature(command).parameters.values()
               if p.name != "flags"]
        clash = {f.parameter for f in fields} & {p.name for p in own}
        if clash:
            raise ValueError(f"{command.__name__}'s parameters {sorted(clash)} are also {cls.__name__} flags")
        made = [inspect.Parameter(f.parameter, inspect.Parameter.KEYWORD_ONLY, default=_typer_parameter(f, values),
                                  annotation=_cli_type(f)) for f in fields]

        @functools.wraps(command)
        def run(**given):
            flags = {f.path: _setting(f, given.pop(f.parameter)) for f in fields}
            return command(flags=flags, **given)

        parameters = made + [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own]
        run.__signature__ = inspect.Signature(parameters)
        run.__annotations__ = {p.name: p.annotation for p in parameters}
        return run

    return decorate


def _keyword(name: str, default, annotation) -> inspect.Parameter:
    return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=annotation)


COMMON = (_keyword("preset", PresetOption, str), _keyword("config", ConfigOption, Optional[Path]),
          _keyword("sets", SetOption, Optional[list[str]]), _keyword("quiet", QuietOption, bool),
          _keyword("verbose", VerboseOption, bool))
"""What every stage command takes after its own options, in this order in its help."""


def stage_options(cls, choices: dict[str, Any]) -> Callable:
    """Decorate a stage command ``(cfg, show: bool, ...own options)``: ``cls``'s flags, the command's own options
    and ``COMMON``; logging is set up, then ``cfg`` is built (defaults < --preset < --config < flags < --set) and
    ``show`` is False under --quiet."""

    def decorate(command: Callable) -> Callable:
        hints = typing.get_type_hints(command)
        own = [p.replace(annotation=hints[p.name], kind=inspect.Parameter.KEYWORD_ONLY)
               for p in inspect.signature(command).parameters.values() if p.name not in ("cfg", "show")]

        def with_config(flags: dict, preset: str, config: Optional[Path], sets: Optional[list[str]], quiet: bool,
                        verbose: bool, **given):
            show = setup_cli_logging(quiet, verbose)  # before build: its warnings go through logging
            return command(cfg=build(cls, preset, config, sets, **flags), show=show, **given)

        parameters = [inspect.Parameter("flags", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=dict),
                      *own, *COMMON]
        with_config.__signature__ = inspect.Signature(parameters)
        with_config.__annotations__ = {p.name: p.annotation for p in parameters}
        return config_flags(cls, choices)(functools.wraps(command, assigned=("__module__", "__name__",
                                                                             "__qualname__", "__doc__"))(with_config))

    return decorate


def _typer_parameter(f: FlagField, choices: dict[str, Choices]):
    text = f.help.format(**choices) if f.help is not None else None
    if f.flag.argument:
        return typer.Argument(None, help=text)
    if _base(f.annotation) is bool:
        return switch(False, f.option, help=text)
    return typer.Option(None, f.option, help=text)


def _cli_type(f: FlagField):
    """The option's type: a switch for a bool, a repeated text option or one comma list for a list, else the field's."""
    base = _base(f.annotation)
    if base is bool:
        return bool
    if typing.get_origin(base) is list:
        return Optional[list[str]] if f.flag.repeat else Optional[str]
    return Optional[base]


def _setting(f: FlagField, value):
    """None where the option was not given: a switch left off and an empty repeat leave the setting to the config."""
    return None if value is False or value == [] else value


def _base(annotation):
    """``str`` of ``str | None``."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return next(a for a in typing.get_args(annotation) if a is not type(None))
    return annotation
