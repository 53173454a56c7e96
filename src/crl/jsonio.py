"""Strict JSON for every artifact: NaN and infinities become ``null``, so any parser reads them.

Python's ``json`` writes bare ``NaN`` by default, which strict parsers (JavaScript, jq, Go, Rust's
serde_json) refuse. A metric with no defined value (a success-only mean with no success) is
``null`` in the file and ``None`` when read back.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from crl.errors import UserError


def finite_or_none(value: Any) -> Any:
    """``value`` with every non-finite float (NaN, +-inf) replaced by None, recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    return value


def strict_dumps(value: Any, **options) -> str:
    """``json.dumps`` of ``value`` with non-finite floats as null; refuses anything else non-standard."""
    return json.dumps(finite_or_none(value), allow_nan=False, **options)


def read_record(path, what: str, hint: str, keys: tuple[str, ...] = ()) -> dict[str, Any]:
    """A JSON object crl wrote (a stage marker, probe.json, diverged.json) holding ``keys``; a truncated, edited or
    foreign file is one UserError line naming it and ``hint`` (what to do), never a traceback."""
    try:
        record = json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise UserError(f"{what} {str(path)!r} is damaged ({type(error).__name__}); {hint}") from None
    missing = [key for key in keys if not isinstance(record, dict) or key not in record]
    if not isinstance(record, dict) or missing:
        raise UserError(f"{what} {str(path)!r} is damaged (no {', '.join(missing) or 'object'}); {hint}")
    return record
