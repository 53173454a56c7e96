"""The exception types for problems a user can fix, and the small checks that raise them (a choice, a CSV cell).

The CLI prints the message on one line and exits with the error's ``exit_code``: 2 for bad input
(``UserError``), 1 when the machine refused (``DiskFullError``, like any other OS error). Any
other exception is a bug and keeps its traceback.
"""

import contextlib
import errno
import math
from collections.abc import Callable
from pathlib import Path


class UserError(Exception):
    """Bad input: the message names the bad value and what would be accepted."""

    exit_code = 2


class DiskFullError(UserError):
    """The disk filled while writing: not the input's fault, so exit 1 as other OS errors do; the message
    names where and says what was kept and how to go on."""

    exit_code = 1

    def __init__(self, where, reason: str, kept: str):
        super().__init__(str(where), reason, kept)  # the args rebuild it when it crosses a process boundary
        self.where, self.reason, self.kept = str(where), reason, kept

    def __str__(self) -> str:
        return f"no space left writing {self.where!r} ({self.reason}); {self.kept}"


def check_choice(name: str, value: str, allowed) -> str:
    """Return ``value`` if it is one of ``allowed``, else raise a UserError listing them."""
    allowed = list(allowed)
    if value not in allowed:
        raise UserError(f"unknown {name} {value!r}; choose one of: {', '.join(map(str, allowed))}")
    return value


DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


@contextlib.contextmanager
def disk_full_is_user_error(where, kept: str | Callable[[], str]):
    """Turn "no space left" while writing ``where`` into one line saying what was kept and how to go on; ``kept``
    as a function where that depends on how far the work got (a checkpoint written yet, or not)."""
    try:
        yield
    except OSError as error:
        if error.errno not in DISK_FULL_ERRNOS:
            raise
        raise DiskFullError(where, error.strerror or str(error), kept() if callable(kept) else kept) from None


def resume_advice(checkpoint: Path, resume: str) -> Callable[[], str]:
    """What a full disk's line advises a training run, as ``disk_full_is_user_error`` takes it: ``resume`` where its
    ``checkpoint`` was written by then, else to run it again (a resume of nothing is refused)."""
    def advice() -> str:
        if checkpoint.is_file():
            return resume
        return "no checkpoint was written yet: free some space and run it again (without --resume)"

    return advice


def csv_number(row: dict, column: str, kind: type, source: str, row_number: int, line: int):
    """One cell of a CSV crl reads back (evaluations.csv, trials.csv) as a finite number, else one line naming the
    file, the row and the column."""
    value = row.get(column)
    try:
        number = kind(value)
    except (TypeError, ValueError):
        number = None
    if number is None or not math.isfinite(number):
        found = "no value" if value in (None, "") else repr(value)
        need = "an integer" if kind is int else "a finite number"
        raise UserError(f"{source}: row {row_number} (line {line}) has {found} for {column}, not {need}; "
                        "fix or delete that row")
    return number
