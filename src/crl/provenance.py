"""Where a result came from: package versions, the git commit and the machine, for artifacts and reports."""

from __future__ import annotations

import os
import platform
import subprocess
from importlib.metadata import version
from pathlib import Path

import numpy as np

import crl


def versions() -> dict[str, str]:
    import torch  # only when an artifact records it: configs and the CLI don't pay for torch

    return {"crl": crl.__version__, "python": platform.python_version(), "torch": torch.__version__,
            "numpy": np.__version__, "pybullet": version("pybullet"), "platform": platform.platform()}


def git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5,
                              cwd=Path(__file__).parent).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def machine() -> str:
    return f"{platform.node()}: {platform.platform()}, {os.cpu_count()} CPU(s), Python {platform.python_version()}"
