"""printerd's import graph, from its source: no cycles, the core below the fronts, and the
printer threads using only the engine's declared interface (``PrinterHost``).

Every module is parsed (nothing is imported), relative imports are resolved, and every
import counts: at the top, inside functions and under ``TYPE_CHECKING``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "printerd"
#: The fronts (what serves the engine to the outside); only serve.py, which wires them to
#: the engine, imports them from the core.
FRONTS = ("printerd.fronts",)
WIRING = {"printerd.daemon.serve"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The printerd module ``name`` is, or is inside (``pkg.mod.attr`` -> ``pkg.mod``)."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def import_graph() -> dict[str, set[str]]:
    """module -> the printerd modules it imports."""
    modules = _modules()
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - (node.level - 1)]
                    stem = ".".join(base + ([node.module] if node.module else []))
                else:
                    stem = node.module or ""
                # ``from pkg import mod`` imports the module pkg.mod
                targets = [f"{stem}.{a.name}" for a in node.names]
            else:
                continue
            for target in targets:
                resolved = _resolve(target, modules)
                if resolved is not None and resolved != name:
                    edges.add(resolved)
        graph[name] = edges
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph()


def test_the_graph_is_read_from_the_source(graph):
    # the parser finds the imports it must: relative, absolute, from-package-import-module
    assert "printerd.daemon.jobs" in graph["printerd.daemon.engine"]
    assert "printerd.daemon.printers" in graph["printerd.daemon.engine"]
    assert "printerd.fronts.ipp.attributes" in graph["printerd.fronts.ipp.operations"]  # from . import attributes as A
    assert "printerd.daemon.jobs" in graph["printerd.client"]
    assert len(graph) > 30


def test_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


#: Cycles known and owned elsewhere, each with what removes it. Only through imports inside
#: functions; no other cycle may appear.
KNOWN_CYCLES = [
    # printerd.appearance takes the proof's atomic text write and default ink set: removed
    # when those get their home below both (issue 28 item 3, "one home for shared contracts")
    ["printerd.appearance", "printerd.proof"],
]


def test_no_import_cycles_among_printerds_modules(graph):
    assert [c for c in _cycles(graph) if c not in KNOWN_CYCLES] == []


def test_the_core_does_not_import_the_fronts(graph):
    core = [m for m in graph if m.startswith("printerd.daemon") and not m.startswith(FRONTS)]
    upward = {m: sorted(t for t in graph[m] if t.startswith(FRONTS)) for m in core if m not in WIRING}
    assert {m: t for m, t in upward.items() if t} == {}


def _engine_members_used(path: Path) -> set[str]:
    """Attributes printers.py takes from the engine (``self.engine.X``, or an alias of it)."""
    tree = ast.parse(path.read_text(), str(path))

    def is_engine(node: ast.AST, aliases: set[str]) -> bool:
        return (isinstance(node, ast.Attribute) and node.attr == "engine") or \
            (isinstance(node, ast.Name) and node.id in aliases)

    aliases: set[str] = set()
    for node in ast.walk(tree):  # eng = self.engine; eng, job_id = self.engine, ...
        if isinstance(node, ast.Assign):
            for target in node.targets:
                pairs = (zip(target.elts, node.value.elts)
                         if isinstance(target, ast.Tuple) and isinstance(node.value, ast.Tuple)
                         else [(target, node.value)])
                for t, v in pairs:
                    if isinstance(t, ast.Name) and is_engine(v, set()):
                        aliases.add(t.id)
    return {node.attr for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and is_engine(node.value, aliases)}


def test_printers_use_only_the_declared_interface_of_the_engine():
    from printerd.daemon.printers import PrinterHost

    used = _engine_members_used(PACKAGE / "daemon" / "printers.py")
    assert {"claim", "finish", "spool"} <= used  # the finder sees the engine's uses
    assert sorted(m for m in used if m.startswith("_")) == []
    declared = {m for m in dir(PrinterHost) if not m.startswith("_")} | set(PrinterHost.__annotations__)
    assert sorted(used - declared) == []


def test_printers_do_not_import_the_engine(graph):
    assert "printerd.daemon.engine" not in graph["printerd.daemon.printers"]


@pytest.mark.parametrize("protocol", ["printerd.daemon.printers:PrinterHost", "printerd.daemon.service:PrintService"])
def test_the_engine_has_each_member_of_its_interfaces_with_their_signatures(protocol):
    """The Protocols are what the printer threads and the fronts are typed against; the
    engine is their implementation (mypy checks the same structurally)."""
    import importlib
    import inspect

    from printerd.daemon.engine import Engine

    module, name = protocol.split(":")
    proto = getattr(importlib.import_module(module), name)
    members = [m for m in vars(proto) if not m.startswith("_") and callable(vars(proto)[m])]
    assert members
    for member in members:
        assert hasattr(Engine, member), member
        declared = list(inspect.signature(vars(proto)[member]).parameters)
        assert list(inspect.signature(getattr(Engine, member)).parameters) == declared, member
    engine_init = inspect.getsource(Engine.__init__)
    for attribute in getattr(proto, "__annotations__", {}):
        assert f"self.{attribute} =" in engine_init, attribute
