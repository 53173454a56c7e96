"""Type-check src/ with mypy and fail if it finds more errors than the recorded baseline (issue 34: the count
may only fall). Lower .ci/mypy-baseline when a change removes errors."""

import re
import subprocess
import sys
from pathlib import Path

BASELINE = Path(__file__).with_name("mypy-baseline")

result = subprocess.run([sys.executable, "-m", "mypy"], capture_output=True, text=True)
summary = (result.stdout.strip().splitlines() or [""])[-1]
found = re.match(r"Found (\d+) errors? in", summary)
if (found is None and not summary.startswith("Success")) or "prevented further checking" in summary:
    sys.exit(f"mypy did not finish: {result.stdout[-2000:]}{result.stderr[-2000:]}")
errors, allowed = int(found.group(1)) if found else 0, int(BASELINE.read_text().split()[0])
print(f"mypy: {errors} errors in src/ (baseline {allowed})")
if errors > allowed:
    print(result.stdout)
    sys.exit(f"mypy found {errors - allowed} error(s) more than the baseline; fix them (the list is above)")
