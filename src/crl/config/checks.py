"""Range checks shared by the configs' ``validate()``: one-line UserErrors naming the bad value."""

from __future__ import annotations

from crl.errors import UserError


def positive(name: str, value, accepted: str) -> None:
    if value is None or value <= 0:
        raise UserError(f"{name} {value} is not valid; need {accepted}")


def at_least(name: str, value, minimum) -> None:
    if value is None or value < minimum:
        raise UserError(f"{name} {value} is not valid; need >= {minimum}")
