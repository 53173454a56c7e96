"""The one exception type for mistakes a user can fix.

The CLI prints its message on one line and exits 2; any other exception is a bug and keeps
its traceback.
"""


class UserError(Exception):
    """Bad input: the message names the bad value and what would be accepted."""


def check_choice(name: str, value: str, allowed) -> str:
    """Return ``value`` if it is one of ``allowed``, else raise a UserError listing them."""
    allowed = list(allowed)
    if value not in allowed:
        raise UserError(f"unknown {name} {value!r}; choose one of: {', '.join(map(str, allowed))}")
    return value
