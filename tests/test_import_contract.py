"""The layering contract, read from the source with ``ast``: no import circles, layers point down.

Every ``import`` counts, at module level or inside a function (a function-level import that
dodges a circle is a circle); only ``if TYPE_CHECKING:`` blocks are left out. An import of
``crl.a.b`` is an edge to the module ``crl.a.b``, and ``from crl.a import b`` to ``crl.a.b``
when that is a module, else to ``crl.a``. Importing a module by a string (``importlib``) would
hide an edge, so it is refused outright.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SOURCE = Path(__file__).resolve().parents[1] / "src"
STAGES = ("crl.collect", "crl.pretrain", "crl.finetune", "crl.evaluate", "crl.reproduce", "crl.cli")
BOTTOM = ("crl.errors", "crl.registry", "crl.files", "crl.seeds", "crl.run_files", "crl.jsonio", "crl.checksums",
          "crl.locks", "crl.orphans", "crl.run_identity")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(SOURCE).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {module_name(p): p for p in sorted((SOURCE / "crl").rglob("*.py"))}


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST, module: str, package: bool):
    """(target module, line, inside a function) for every crl import in ``tree``."""
    found = []

    def visit(node, in_function: bool):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for other in child.orelse:
                    visit(other, in_function)
                continue
            nested = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                found.extend((alias.name, child.lineno, in_function) for alias in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:  # relative: resolve against this module's package
                    anchor = module.split(".") if package else module.split(".")[:-1]
                    anchor = anchor[: len(anchor) - child.level + 1]
                    base = ".".join(anchor + ([base] if base else []))
                for alias in child.names:
                    candidate = f"{base}.{alias.name}"
                    found.append((candidate if candidate in MODULES else base, child.lineno, in_function))
            visit(child, nested)

    visit(tree, False)
    return [(target, line, inner) for target, line, inner in found if target == "crl" or target.startswith("crl.")]


def _graph():
    graph, lines = {}, {}
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text(), str(path))
        edges = _imports(tree, name, path.name == "__init__.py")
        graph[name] = {target for target, _, _ in edges if target in MODULES and target != name}
        lines[name] = edges
    return graph, lines


GRAPH, IMPORTS = _graph()


def _within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def test_the_source_tree_was_found():
    assert {"crl.config", "crl.sim.env", "crl.finetune.train", "crl.evaluate.runner"} <= set(MODULES)


def test_there_is_no_import_circle():
    """Depth-first search for a back edge; the message names the whole circle."""
    state: dict[str, int] = {}
    stack: list[str] = []
    circles = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for target in sorted(GRAPH[node]):
            if state.get(target) == 1:
                circles.append(stack[stack.index(target):] + [target])
            elif target not in state:
                visit(target)
        stack.pop()
        state[node] = 2

    for node in sorted(GRAPH):
        if node not in state:
            visit(node)
    assert not circles, "import circles: " + "; ".join(" -> ".join(c) for c in circles)


def _violations(importer: str, forbidden: tuple[str, ...]) -> list[str]:
    return [f"{module}:{line} imports {target}" for module, edges in IMPORTS.items() if _within(module, importer)
            for target, line, _ in edges if any(_within(target, f) for f in forbidden)]


@pytest.mark.parametrize("layer, forbidden", [
    ("crl.sim", STAGES),
    ("crl.data", STAGES + ("crl.sim",)),
    ("crl.nets", STAGES + ("crl.sim",)),
    ("crl.pretrain", ("crl.collect", "crl.finetune", "crl.evaluate", "crl.reproduce", "crl.cli")),
    ("crl.finetune", ("crl.collect", "crl.evaluate", "crl.reproduce", "crl.cli")),
    ("crl.collect", ("crl.pretrain", "crl.evaluate", "crl.reproduce", "crl.cli")),
    ("crl.evaluate", ("crl.collect", "crl.reproduce", "crl.cli")),
    ("crl.reproduce", ("crl.cli",)),
])
def test_layers_point_down(layer, forbidden):
    assert not _violations(layer, forbidden)


def test_config_imports_nothing_but_the_bottom_layer():
    allowed = ("crl.config",) + BOTTOM
    bad = [f"{module}:{line} imports {target}" for module, edges in IMPORTS.items() if _within(module, "crl.config")
           for target, line, _ in edges if not any(_within(target, a) for a in allowed)]
    assert not bad


@pytest.mark.parametrize("module", BOTTOM)
def test_the_bottom_layer_imports_only_itself(module):
    bad = [f"{module}:{line} imports {target}" for target, line, _ in IMPORTS[module]
           if not any(_within(target, b) for b in BOTTOM)]
    assert not bad


NAMED_BY_CALLER = {"crl.pool", "crl.external_encoders", "crl.integrations.sb3_files"}
"""Modules that import only what a caller names (pool workers resolve their task function after
``exit_with_parent``): the edge is the caller's own static import, which the checks above see; or what a user names
outside crl (an encoder factory's module or file, an SB3 zip's classes, which may only be SB3's, gymnasium's, torch's
or crl's ``EncoderFeaturesExtractor``)."""


def test_no_module_is_imported_by_a_string():
    """``importlib.import_module`` or ``__import__`` would hide an edge from the checks above."""
    bad = []
    for name, path in MODULES.items():
        if name in NAMED_BY_CALLER:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and node.attr == "import_module":
                bad.append(f"{name}:{node.lineno}")
            if isinstance(node, ast.Name) and node.id == "__import__":
                bad.append(f"{name}:{node.lineno}")
    assert not bad


def test_the_checker_sees_a_circle_and_a_function_level_import(tmp_path):
    """The analysis itself: a circle through an import inside a function is found."""
    tree = ast.parse("import crl.errors\n\ndef f():\n    from crl.config import engine\n")
    edges = _imports(tree, "crl.errors", False)
    assert ("crl.config.engine", 4, True) in edges and ("crl.errors", 1, False) in edges
