"""Strict JSON for every artifact: NaN and infinities become ``null``, so any parser reads them.

Python's ``json`` writes bare ``NaN`` by default, which strict parsers (JavaScript, jq, Go, Rust's
serde_json) refuse. A metric with no defined value (a success-only mean with no success) is
``null`` in the file and ``None`` when read back.
"""

from __future__ import annotations

import json
import math
from typing import Any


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
