"""The structure docs/architecture.md describes, checked from the code's own imports."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "usd_layered_ground"
MODULES = {p: ".".join(p.relative_to(PKG.parent).with_suffix("").parts).removesuffix(".__init__")
           for p in sorted(PKG.rglob("*.py"))}
#: Lines past which a module is a sign of two topics in one room (a ceiling, not a shape).
MAX_LINES = 600
#: The folders in data-flow order, each above all that it may use: a folder
#: imports only the folders before it (and the leaf modules errors, files, version, words).
STAGES = ["core", "params", "usd", "shot", "output", "baking", "regions"]
#: What each folder beside the stages may use.
USES = {
    "tools": {"core", "params", "usd", "output"},  # they read a bake back, never bake
    "commands": {*STAGES, "tools"},
    "dcc": set(),
}
LEAVES = {"errors", "files", "version", "words"}
#: The folders that never import pxr: the pure numpy core and the parameter model.
NO_PXR = {"core", "params"}


def _imports(path: Path) -> set[str]:
    """Every module the file imports, relative imports resolved (names inside
    functions included: a lazy import is still a dependency)."""
    name = MODULES[path]
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            subs = {f"{mod}.{a.name}" for a in node.names} & set(MODULES.values())
            out |= subs  # "from . import x": the module x
            if len(subs) < len(node.names):
                out.add(mod)  # "from .m import name": the module m
    return out


def _internal(path: Path) -> set[str]:
    names = set(MODULES.values())
    return {m for m in _imports(path) if m in names and m != MODULES[path]}


def _folder(name: str) -> str:
    """The first part under the package: a folder's name, or a top-level module's."""
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_every_arrow_runs_down_the_stages():
    wrong = []
    for path, name in MODULES.items():
        here = _folder(name)
        if here in STAGES:
            allowed = set(STAGES[:STAGES.index(here) + 1])
        elif here in USES:
            allowed = USES[here] | {here}
        else:
            continue  # the top: api, cli, __init__, __main__
        for m in _internal(path):
            there = _folder(m)
            if there and there not in allowed | LEAVES:
                wrong.append(f"{name} imports {m}")
    assert wrong == []


def test_the_leaves_import_nothing_of_the_package():
    for path, name in MODULES.items():
        if _folder(name) in LEAVES:
            assert _internal(path) == set(), name


def test_core_and_params_never_import_pxr():
    offenders = [name for path, name in MODULES.items() if _folder(name) in NO_PXR
                 and any(m.split(".")[0] == "pxr" for m in _imports(path))]
    assert offenders == []


def test_the_import_graph_has_no_cycle():
    graph = {MODULES[p]: _internal(p) for p in MODULES}
    state: dict[str, int] = {}

    def visit(n: str, stack: list[str]) -> None:
        state[n] = 1
        for m in graph.get(n, ()):
            if state.get(m) == 1:
                pytest.fail("import cycle: " + " -> ".join(stack[stack.index(m):] + [m]))
            if m not in state:
                visit(m, stack + [m])
        state[n] = 2

    for n in graph:
        if n not in state:
            visit(n, [n])


def test_every_module_names_its_topic():
    """A module's docstring says in its first line what the module is about."""
    missing = [name for path, name in MODULES.items()
               if not (doc := ast.get_docstring(ast.parse(path.read_text()))) or not doc.splitlines()[0].strip()]
    assert missing == []


def test_no_module_is_a_house_of_its_own():
    big = {name: n for path, name in MODULES.items() if (n := len(path.read_text().splitlines())) > MAX_LINES}
    assert big == {}


def test_only_the_cli_touches_process_state():
    """Signal handlers, the warning display and logging configuration are the CLI's."""
    needles = ("signal.signal(", "warnings.showwarning =", "logging.basicConfig", "SetDiagnosticDelegate",
               "DiagnosticDelegate(")
    # usd.diagnostics wraps USD's coalescing delegate in a context manager, for the CLI alone;
    # launch is the command's entry point, holding its signals while the CLI's modules import.
    cli_only = ("usd_layered_ground.cli", "usd_layered_ground.launch", "usd_layered_ground.usd.diagnostics")
    offenders = [(name, n) for path, name in MODULES.items() if name not in cli_only
                 for n in needles if n in path.read_text()]
    assert offenders == []
    users = [name for path, name in MODULES.items() if "usd_layered_ground.usd.diagnostics" in _imports(path)]
    assert users == ["usd_layered_ground.cli"]


def _module_level_imports(path: Path) -> set[str]:
    """The modules a file imports outside any function (at import time)."""
    out, todo = set(), list(ast.parse(path.read_text()).body)
    while todo:
        node = todo.pop()
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and not node.level:
            out.add(node.module)
        elif not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            todo.extend(ast.iter_child_nodes(node))
    return out


def test_dcc_scripts_stand_alone():
    """usd_layered_ground/dcc/ runs inside a DCC's own Python: it imports nothing of the
    package, and USD (pxr) only inside functions, where it is the DCC's own copy at run
    time; nothing in the package imports it."""
    for path, name in MODULES.items():
        internal = {m for m in _internal(path) if m != "usd_layered_ground.dcc"}
        if name.startswith("usd_layered_ground.dcc"):
            assert internal == set(), f"{name} imports {internal}"
            assert not {m for m in _module_level_imports(path) if m.startswith("pxr")}, name
        else:
            assert not {m for m in internal if m.startswith("usd_layered_ground.dcc")}, name
