"""Plug-ins from other packages: modules named by the ``crl.plugins`` entry-point group are imported
(and so register their shapes, weathers, objectives, loss terms, suites or finetune methods) when the
CLI starts and in every worker process.

A package declares them in its ``pyproject.toml``::

    [project.entry-points."crl.plugins"]
    octahedron = "my_package.octahedron"

Inside crl a new plug-in is one new ``register_*`` call beside the built-ins (docs/extending.md).
"""

from __future__ import annotations

from importlib.metadata import entry_points

GROUP = "crl.plugins"
_loaded: set[str] = set()


def load_plugins() -> list[str]:
    """Import every ``crl.plugins`` entry point once; returns the names loaded by this call."""
    loaded = []
    for point in entry_points(group=GROUP):
        if point.name in _loaded:
            continue
        point.load()
        _loaded.add(point.name)
        loaded.append(point.name)
    return loaded
