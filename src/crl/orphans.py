"""Worker processes that end with their parent, even when the parent is killed with ``kill -9``.

A killed parent runs no clean-up, so a pool's workers (and multiprocessing's resource tracker,
which lives as long as a worker holds its pipe) would fly on for nothing. Each worker asks the
kernel for SIGKILL when its parent dies (Linux ``prctl(PR_SET_PDEATHSIG)``) and, where that is
not available, a thread notices the parent is gone within a second and ends the process.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1


def exit_with_parent(poll_seconds: float = 1.0) -> None:
    """Call first thing in a worker process (a pool initializer)."""
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent or parent == 1:  # the parent died before the request took effect
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_seconds)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
