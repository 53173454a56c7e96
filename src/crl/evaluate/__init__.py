"""``crl evaluate``: metrics, scenario suites, the runner, tables in the paper's layout (``tables``), plots,
and the study's between-run statistics (``between_runs``), which ``crl.reproduce.report`` writes up.

``metrics`` and ``suites`` are pure and import neither torch nor matplotlib; ``evaluate`` (the
runner) is imported on first use.
"""

from __future__ import annotations

from typing import Any

__all__ = ["EvaluateResult", "evaluate"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from crl.evaluate import runner

        return getattr(runner, name)
    raise AttributeError(f"module 'crl.evaluate' has no attribute {name!r}")
