"""The one exception type for mistakes a user can fix.

The CLI prints its message on one line and exits 2; any other exception is a bug and keeps
its traceback.
"""

import contextlib
import errno


class UserError(Exception):
    """Bad input: the message names the bad value and what would be accepted."""


def check_choice(name: str, value: str, allowed) -> str:
    """Return ``value`` if it is one of ``allowed``, else raise a UserError listing them."""
    allowed = list(allowed)
    if value not in allowed:
        raise UserError(f"unknown {name} {value!r}; choose one of: {', '.join(map(str, allowed))}")
    return value


DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


@contextlib.contextmanager
def disk_full_is_user_error(where, kept: str):
    """Turn "no space left" while writing ``where`` into one line saying what was kept and how to go on."""
    try:
        yield
    except OSError as error:
        if error.errno not in DISK_FULL_ERRNOS:
            raise
        raise UserError(f"no space left writing {str(where)!r} ({error.strerror}); {kept}") from None
