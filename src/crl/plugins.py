"""Plug-ins from other packages: modules named by the ``crl.plugins`` entry-point group are imported
(and so register their shapes, weathers, objectives, loss terms, suites or finetune methods) when the
CLI starts and in every worker process.

A package declares them in its ``pyproject.toml``::

    [project.entry-points."crl.plugins"]
    octahedron = "my_package.octahedron"

Inside crl a new plug-in is one new ``register_*`` call beside the built-ins (docs/extending.md).
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import sys
from importlib.metadata import entry_points

GROUP = "crl.plugins"
_loaded: set[str] = set()
_broken: set[str] = set()
log = logging.getLogger(__name__)


def load_plugins() -> list[str]:
    """Import every ``crl.plugins`` entry point once; returns the names loaded by this call.

    One that fails to import (a missing module, an exception at import, a ``sys.exit`` there) is one warning line
    naming it, printed by the main process only: a broken package must not stop the commands that never need it.
    What a plug-in prints while it imports goes to stderr: stdout is the command's (``config show > FILE``,
    ``--json``). A Ctrl-C is not the plug-in's failure and goes on up.
    """
    loaded = []
    for point in entry_points(group=GROUP):
        if point.name in _loaded or point.name in _broken:
            continue
        try:
            with contextlib.redirect_stdout(sys.stderr):
                point.load()
        except (Exception, SystemExit) as error:  # any exception of another package's import code
            _broken.add(point.name)
            if multiprocessing.parent_process() is None:
                reason = " ".join(f"{type(error).__name__}: {error}".split())
                log.warning("warning: plug-in %r (%s) is not loaded, so what it registers is missing: %s",
                            point.name, point.value, reason)
            continue
        _loaded.add(point.name)
        loaded.append(point.name)
    return loaded
