"""Progress and log output that reads well in a terminal and in a log file alike.

On a terminal a stage shows a rich progress bar on stderr; when output goes to a file or a pipe
(nohup, CI, ``| tee``) it logs a plain line every ``$CRL_PROGRESS_INTERVAL`` seconds (30) instead, so a log
holds no carriage-return redraws. Messages go through stdlib ``logging`` (``crl`` and Lightning's
loggers), which ``--quiet`` and ``--verbose`` set; Lightning's tips are dropped and each of its
messages is shown once per process, not once per stage.
"""

from __future__ import annotations

import logging
import os
import sys
import time
import warnings

from crl.errors import UserError

PLAIN_INTERVAL_ENV = "CRL_PROGRESS_INTERVAL"


def plain_interval_s() -> float:
    """Seconds between plain progress lines when output is not a terminal: ``$CRL_PROGRESS_INTERVAL``, else 30.
    Read when a stage starts, so a bad value is one line from the command, not a traceback at import."""
    text = os.environ.get(PLAIN_INTERVAL_ENV, "30")
    try:
        seconds = float(text)
    except ValueError:
        seconds = float("nan")
    if not 0 <= seconds < float("inf"):
        raise UserError(f"{PLAIN_INTERVAL_ENV}={text!r} is not a number of seconds >= 0; unset it or give e.g. 30")
    return seconds

log = logging.getLogger("crl")


def interactive() -> bool:
    """Both streams on a terminal: a redrawn bar would otherwise land in a file."""
    return sys.stdout.isatty() and sys.stderr.isatty()


class _OncePerProcess(logging.Filter):
    """Drop Lightning's tips (``💡 Tip: ...``); show each library message (Lightning's, warnings) once."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        if record.name == "crl" or record.name.startswith("crl."):
            return True
        message = record.getMessage()
        if "Tip:" in message or message in self.seen:
            return False
        self.seen.add(message)
        if record.name == "py.warnings":  # "path:line: Category: text" without the quoted source line
            record.msg, record.args = message.strip().splitlines()[0], None
        return True


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is now (typer's CliRunner swaps it per call)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass


def setup_logging(level: int = logging.INFO) -> None:
    """One stderr handler of plain lines on the root logger, at ``level``, for crl, Lightning and warnings.

    Lightning adds a handler of its own only when the root logger has none, and sets its logger to
    INFO on import; the root handler's level is what ``--quiet`` then relies on.
    """
    root = logging.getLogger()
    handler = next((h for h in root.handlers if isinstance(h, _StderrHandler)), None)
    if handler is None:
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("%(message)s"))
        handler.addFilter(_OncePerProcess())
        root.addHandler(handler)
    handler.setLevel(level)
    root.setLevel(max(level, logging.INFO))  # --verbose: crl's debug lines, not every library's
    log.setLevel(level)
    logging.captureWarnings(True)


def logging_level() -> int | None:
    """The level ``setup_logging`` set in this process, for a spawned worker to set again; None: never set up
    (crl used as a library, whose caller's logging stays alone)."""
    handler = next((h for h in logging.getLogger().handlers if isinstance(h, _StderrHandler)), None)
    return None if handler is None else handler.level


LIGHTNING_NOISE = ((r"`isinstance\(treespec, LeafSpec\)` is deprecated", FutureWarning),
                   (r"Checkpoint directory .* exists and is not empty", UserWarning),
                   (r"The dirpath has changed from .* won't be reloaded", UserWarning))
"""Warnings Lightning gives on every crl pretrain that no user can act on: a deprecation inside Lightning itself
(shown even under ``--quiet``), the run folder's checkpoints found again on ``--resume``, which crl wants, and a
run folder resumed where it was moved or copied to (its ``last.ckpt`` is rewritten in place, not versioned)."""


def adopt_lightning_logging() -> None:
    """Once crl's handler is set up: Lightning's own console handler (added when ``lightning`` is
    imported) would print each message a second time, tips included; let the root handler print them."""
    if not any(isinstance(h, _StderrHandler) for h in logging.getLogger().handlers):
        return  # crl used as a library: leave the caller's logging alone
    for message, category in LIGHTNING_NOISE:
        warnings.filterwarnings("ignore", message=message, category=category)
    for name in ("lightning", "lightning.pytorch", "lightning.fabric", "pytorch_lightning"):
        logger = logging.getLogger(name)
        for handler in list(logger.handlers):
            logger.removeHandler(handler)
        logger.propagate = True
        logger.setLevel(logging.NOTSET)


def duration(seconds: float) -> str:
    """``42 s``, ``17 min``, ``3.5 h``."""
    seconds = max(0.0, float(seconds))
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


class StageProgress:
    """Work done of ``total`` (episodes, steps): a rich bar on a terminal, plain lines otherwise.

    ``update(completed=..., status=...)`` or ``advance(n, status=...)``; ``status`` is a short text
    such as ``"return 3.2  success 40%"``. Nothing is shown when ``show`` is false.
    """

    def __init__(self, name: str, total: int, completed: int = 0, show: bool = True, unit: str = "episodes",
                 plain: bool | None = None, interval_s: float | None = None):
        self.name, self.total, self.completed, self.unit = name, total, completed, unit
        self.show = show
        self.plain = (not interactive()) if plain is None else plain
        self.interval_s = plain_interval_s() if interval_s is None else interval_s
        self.status = ""
        self._start = time.perf_counter()
        self._first = completed
        self._last_line = -float("inf")
        self._printed: int | None = None
        self._bar = None

    def __enter__(self) -> StageProgress:
        if self.show and not self.plain:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(TextColumn(self.name), BarColumn(), MofNCompleteColumn(), TextColumn(self.unit),
                                 TextColumn("{task.fields[status]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                                 console=Console(stderr=True))
            self._task = self._bar.add_task(self.name, total=self.total, completed=self.completed, status="")
            self._bar.start()
        elif self.show:
            self._line()
        return self

    def advance(self, n: int = 1, status: str | None = None) -> None:
        self.update(self.completed + n, status)

    def update(self, completed: int | None = None, status: str | None = None) -> None:
        if completed is not None:
            self.completed = completed
        if status is not None:
            self.status = status
        if not self.show:
            return
        if self._bar is not None:
            self._bar.update(self._task, completed=self.completed, status=self.status)
        elif time.perf_counter() - self._last_line >= self.interval_s or self.completed >= self.total:
            self._line()

    def _line(self) -> None:
        self._last_line = now = time.perf_counter()
        self._printed = self.completed
        elapsed = now - self._start
        done = self.completed - self._first
        eta = ""
        if 0 < done and self.completed < self.total:
            eta = f", ETA {duration(elapsed / done * (self.total - self.completed))}"
        percent = 100 * self.completed / self.total if self.total else 100.0
        status = f"; {self.status}" if self.status else ""
        log.info(f"{self.name}: {self.completed}/{self.total} {self.unit} ({percent:.0f}%), "
                 f"{duration(elapsed)} elapsed{eta}{status}")

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.stop()
        elif self.show and self._printed != self.completed:  # where it stopped, also when interrupted
            self._line()
