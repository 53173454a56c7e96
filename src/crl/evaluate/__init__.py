"""``crl evaluate``: metrics, scenario suites, the runner, tables in the paper's layout and plots.

``metrics`` and ``suites`` are pure and import neither torch nor matplotlib.
"""

from crl.evaluate.runner import EvaluateResult, evaluate

__all__ = ["EvaluateResult", "evaluate"]
