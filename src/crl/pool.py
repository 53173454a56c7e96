"""Run independent tasks in worker processes, with progress reported from inside them.

Collection (shards) and evaluation (scenario x seed) share this: one worker runs in this
process; more are spawned (never forked: PyBullet and torch state must not be copied). A task
is ``run(task, report)`` (entry-point plug-ins are loaded in each worker; a plug-in registered
by a script itself is not, so run such a script with one worker), where ``report(n)`` forwards progress
to the parent's ``on_progress`` through a queue; ``on_result(index, result)`` is called as each task finishes.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import multiprocessing
import os
import signal
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from crl.errors import UserError
from crl.orphans import exit_with_parent
from crl.plugins import load_plugins
from crl.progress import logging_level

_report = None
_run = None


def _start_worker(queue, run: str, setup: str | None, parent_ignores_ctrl_c: bool = False) -> None:
    global _report, _run
    exit_with_parent()  # a parent killed with kill -9 leaves no worker (nor resource tracker) behind
    signal.signal(signal.SIGINT, signal.SIG_IGN if parent_ignores_ctrl_c else signal.default_int_handler)
    _report, _run = queue.put, _function(run)
    load_plugins()  # a spawned worker starts from the built-ins: registered plug-ins must be importable
    if setup is not None:
        _function(setup)()  # its own Ctrl-C handler (collection stops at a safe point), before a held one arrives
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # held since its start (``_ctrl_c_held``)


def _name(function: Callable) -> str:
    """A module-level function by name: a worker imports its module only after ``exit_with_parent``, where passing
    the function itself would import it (torch, PyBullet: seconds) first, and a parent killed meanwhile would leave
    the worker running until then."""
    return f"{function.__module__}:{function.__qualname__}"


def _function(name: str) -> Callable:
    module, _, attribute = name.partition(":")
    return getattr(importlib.import_module(module), attribute)


def _run_in_worker(task):
    return _run(task, _report)


def run_tasks(run: Callable[[Any, Callable[[int], None]], Any], tasks: Sequence, workers: int,
              on_progress: Callable[[int], None], on_result: Callable[[int, Any], None] | None = None,
              worker_setup: Callable[[], None] | None = None, poll: Callable[[], None] | None = None) -> list:
    """Every task's result, in task order. ``run`` and ``worker_setup`` must be module-level functions.

    ``poll()`` is called about every 0.2 s while workers run (e.g. to stop on Ctrl-C); an exception
    from it or from a task cancels the tasks not yet started.
    """
    results: dict[int, Any] = {}

    def finish(index: int, result) -> None:
        results[index] = result
        if on_result is not None:
            on_result(index, result)

    if workers == 1 or len(tasks) <= 1:
        for index, task in enumerate(tasks):
            finish(index, run(task, on_progress))
        return [results[i] for i in range(len(tasks))]
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    ignored = signal.getsignal(signal.SIGINT) in (signal.SIG_IGN, None)
    pool = ProcessPoolExecutor(min(workers, len(tasks)), mp_context=context, initializer=_start_worker,
                               initargs=(queue, _name(run), worker_setup and _name(worker_setup), ignored))

    def drain() -> None:
        while not queue.empty():
            on_progress(queue.get())

    try:
        with _ctrl_c_held():  # the workers start here, holding a Ctrl-C until their initializer has run
            running = {pool.submit(_run_in_worker, task): index for index, task in enumerate(tasks)}
        pending = set(running)
        while pending:
            finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            drain()
            if poll is not None:
                poll()
            for future in finished:
                finish(running[future], future.result())
        drain()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return [results[i] for i in range(len(tasks))]


@contextlib.contextmanager
def _ctrl_c_held():
    """SIGINT blocked (held, not lost) for the block. A spawned worker inherits the signal mask through its exec, so
    a Ctrl-C while it imports (seconds: crl, torch) waits until its initializer has set its handler, instead of
    printing a KeyboardInterrupt traceback from inside an import; this process gets its own when the block ends."""
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


@contextlib.contextmanager
def ray_session(address: str | None, num_cpus: int):
    """Ray for a ``--backend ray`` command: the caller's if it is running, else started here (at ``address`` or
    ``RAY_ADDRESS``, or a local Ray of ``num_cpus``) and shut down when the block ends, whatever ends it."""
    try:
        import ray
    except ImportError:
        raise UserError("backend 'ray' needs Ray: pip install 'crl[ray]', or use --backend process") from None
    started_here = not ray.is_initialized()
    if started_here:
        address = address or os.environ.get("RAY_ADDRESS")
        try:
            # Ray's own start-up lines are INFO: --quiet (WARNING) drops them as it drops crl's.
            ray.init(address=address, num_cpus=None if address else num_cpus, include_dashboard=False,
                     log_to_driver=False, logging_level=max(logging_level() or logging.INFO, logging.INFO))
        except ConnectionError as error:
            raise UserError(f"can't reach the Ray cluster at {address!r}: {error}".splitlines()[0]) from None
    try:
        yield ray
    finally:
        if started_here:
            ray.shutdown()
