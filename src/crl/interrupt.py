"""Ctrl-C during collection and pretraining, made reliable.

Python raises KeyboardInterrupt wherever the main thread happens to be, and one raised inside
a destructor (h5py and PyBullet objects have many) is printed and dropped, so a plain Ctrl-C is
sometimes lost (a pretrain trained on for a minute after one). Here Ctrl-C only sets a flag, and
the loops turn it into KeyboardInterrupt at points where that is safe: collection between
simulator steps and while waiting for workers, pretraining at the end of each batch. A second
Ctrl-C interrupts at once.
"""

from __future__ import annotations

import contextlib
import signal
import threading

_requested = threading.Event()


def _on_sigint(signum, frame) -> None:
    if _requested.is_set():
        raise KeyboardInterrupt
    _requested.set()


def install_handler() -> bool:
    """Route Ctrl-C to the flag in this process; False where that isn't possible or wanted."""
    if threading.current_thread() is not threading.main_thread():
        return False
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:  # started to ignore Ctrl-C (e.g. a background job)
        return False
    signal.signal(signal.SIGINT, _on_sigint)
    return True


@contextlib.contextmanager
def interrupt_at_safe_points():
    """For the duration: Ctrl-C sets the flag; the previous handler comes back afterwards."""
    previous = signal.getsignal(signal.SIGINT)
    installed = install_handler()
    try:
        yield
    finally:
        if installed:
            signal.signal(signal.SIGINT, previous)
        _requested.clear()


def raise_if_interrupted() -> None:
    if _requested.is_set():
        raise KeyboardInterrupt
