"""Named plug-ins: a dict filled by a decorator, the way robomimic registers algorithms.

Each layer owns the registries of the things it defines (``crl.sim.shapes.SHAPES``,
``crl.pretrain.objectives.OBJECTIVES``, ...) and registers its built-ins where they are
defined, so a new shape, objective, suite or finetune method is one new module that calls
``register``. CLI choices, validation, logged columns and report labels are read from the
registries, never listed again by hand. Names keep their registration order.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Generic, TypeVar

from crl.errors import UserError

T = TypeVar("T")


class Registry(Generic[T]):
    """A name -> object dict; ``kind`` names the thing in error messages ("unknown shape 'x'")."""

    def __init__(self, kind: str, check_name: Callable[[str], None] | None = None):
        self.kind = kind
        self._entries: dict[str, T] = {}
        self._check_name = check_name

    def register(self, name: str, entry: T | None = None, *, replace: bool = False):
        """``register(name, entry)``, or ``@register(name)`` above a class or function.

        Registering a name twice is a mistake unless ``replace`` says it is meant.
        """
        def add(value: T) -> T:
            if not isinstance(name, str) or not name or name != name.strip() or "," in name or "=" in name:
                raise ValueError(f"{self.kind} name {name!r} must be a non-empty word without commas or '='")
            if self._check_name is not None:
                self._check_name(name)
            if name in self._entries and not replace:
                raise ValueError(f"{self.kind} {name!r} is registered already; pass replace=True to override it")
            self._entries[name] = value
            return value

        return add if entry is None else add(entry)

    def unregister(self, name: str) -> None:
        """Remove ``name`` (tests that register a plug-in of their own clean up with this)."""
        self._entries.pop(name, None)

    def get(self, name: str) -> T:
        """The entry, or a UserError naming the bad value and every registered one."""
        try:
            return self._entries[name]
        except (KeyError, TypeError):
            raise UserError(f"unknown {self.kind} {name!r}; choose one of: {', '.join(self._entries)}") from None

    def check(self, name: str) -> str:
        self.get(name)
        return name

    def names(self) -> tuple[str, ...]:
        return tuple(self._entries)

    def items(self) -> list[tuple[str, T]]:
        return list(self._entries.items())

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(tuple(self._entries))

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {', '.join(self._entries)})"
