"""Range checks shared by the configs' ``validate()``: one-line UserErrors naming the bad value."""

from __future__ import annotations

from crl.errors import UserError


def check_device(device: str) -> None:
    index = device.removeprefix("cuda:")
    if not (device in ("cpu", "cuda", "auto") or (device.startswith("cuda:") and index.isdigit())):
        raise UserError(f"unknown device {device!r}; choose cpu, cuda, cuda:N or auto")


def positive(name: str, value, accepted: str) -> None:
    if value is None or value <= 0:
        raise UserError(f"{name} {value} is not valid; need {accepted}")


def at_least(name: str, value, minimum) -> None:
    if value is None or value < minimum:
        raise UserError(f"{name} {value} is not valid; need >= {minimum}")
