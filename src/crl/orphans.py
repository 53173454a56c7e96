"""Worker processes that end with their parent, even when the parent is killed with ``kill -9``.

A killed parent runs no clean-up, so a pool's workers (and multiprocessing's resource tracker,
which lives as long as a worker holds its pipe) would fly on for nothing. Each worker asks the
kernel for SIGKILL when its parent dies (Linux ``prctl(PR_SET_PDEATHSIG)``) and, where that is
not available, a thread notices the parent is gone within a second and ends the process.

The ranks > 0 of a DDP pretrain are started by Lightning (rank 0 runs the command again, as a child
process); they do the same from ``PretrainModule``, which every rank builds before training. A
rank whose rank 0 was killed before the rendezvous would otherwise wait out its 30-minute timeout.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1
_watched_parent: int | None = None
"""The parent this process already ends with (a second call, e.g. a second model built in a DDP rank, adds nothing)."""


def exit_with_parent(poll_seconds: float = 1.0) -> None:
    """Call first thing in a worker process (a pool initializer, a DDP rank > 0)."""
    global _watched_parent
    parent = os.getppid()
    if parent == _watched_parent:
        return
    _watched_parent = parent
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
