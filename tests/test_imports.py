"""The import graph of dsnvo: no cycles between modules, the layering the packages promise, and the
size limits of modules and pipeline functions.

Every import statement counts, also those inside functions (they run when the function does);
imports under ``if TYPE_CHECKING:`` do not, since they never run. Importing a module's own
parent package is not an edge (Python does it for every submodule import).
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "dsnvo"


def modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        name = ".".join(p.relative_to(REPO).with_suffix("").parts)
        out[name[: -len(".__init__")] if name.endswith(".__init__") else name] = p
    return out


def _targets(mods: dict, cur: str, node) -> list[str]:
    if isinstance(node, ast.Import):
        out = []
        for a in node.names:
            n = a.name
            while n and n not in mods:
                n = n.rpartition(".")[0]
            if n:
                out.append(n)
        return out
    base = cur.split(".")
    pkg = base if mods[cur].name == "__init__.py" else base[:-1]
    if node.level:
        pkg = pkg[: len(pkg) - (node.level - 1)]
        b = ".".join(pkg + ([node.module] if node.module else []))
    else:
        b = node.module or ""
    subs = [f"{b}.{a.name}" for a in node.names if f"{b}.{a.name}" in mods]
    return subs + ([b] if len(subs) < len(node.names) and b in mods else [])


def import_graph() -> dict[str, dict[str, int]]:
    """module -> {imported dsnvo module: line of the first such import}."""
    mods = modules()
    graph: dict[str, dict[str, int]] = {m: {} for m in mods}
    for m, path in mods.items():
        tree = ast.parse(path.read_text())
        skip = {id(x) for n in ast.walk(tree) if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test)
                for s in n.body for x in ast.walk(s)}
        for node in ast.walk(tree):
            if id(node) in skip or not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            if isinstance(node, ast.ImportFrom) and node.module == "__future__":
                continue
            for t in _targets(mods, m, node):
                if t != m and not m.startswith(t + "."):
                    graph[m].setdefault(t, node.lineno)
    return graph


def cycles(graph: dict[str, dict]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]
    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in list(graph):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}, "d": {"a": 1}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b": 1}, "b": {}}) == []


def test_no_import_cycles():
    graph = import_graph()
    found = cycles(graph)
    detail = "\n".join(f"{c}: " + "; ".join(f"{m} -> {t} (line {graph[m][t]})" for m in c for t in graph[m] if t in c)
                       for c in found)
    assert not found, f"import cycles:\n{detail}"


def test_layering():
    """numpy-only ``core`` at the bottom; torch only under ``depth``; gtsam only under ``backend``;
    ``viz`` renders and never imports the pipeline."""
    graph = import_graph()
    for m, path in modules().items():
        text = path.read_text()
        tree = ast.parse(text)
        names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        names |= {(n.module or "").split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and not n.level}
        if "torch" in names:
            assert m.startswith("dsnvo.depth"), f"{m} imports torch"
        if "gtsam" in names:
            assert m.startswith("dsnvo.backend"), f"{m} imports gtsam"
        if m.startswith("dsnvo.core"):
            assert not [t for t in graph[m] if not t.startswith("dsnvo.core")], f"{m} imports above core"
        if m.startswith("dsnvo.viz"):
            assert not [t for t in graph[m] if t.startswith(("dsnvo.pipeline", "dsnvo.cli"))], f"{m} imports the pipeline"


#: the largest module (lines) and the longest pipeline function (lines, decorators and docstring included)
MAX_MODULE_LINES = 500
MAX_PIPELINE_FUNCTION_LINES = 80


def test_no_module_is_over_500_lines():
    big = {str(p.relative_to(PKG.parent)): n for p in PKG.rglob("*.py")
           if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not big, f"modules over {MAX_MODULE_LINES} lines: {big}"


def test_no_pipeline_function_is_over_80_lines():
    long = {}
    for p in (PKG / "pipeline").rglob("*.py"):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_PIPELINE_FUNCTION_LINES:
                    long[f"{p.name}:{node.name}"] = n
    assert not long, f"pipeline functions over {MAX_PIPELINE_FUNCTION_LINES} lines: {long}"


def test_no_private_name_is_imported_from_another_module():
    crossing = []
    for name, path in modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module != "__future__":
                crossing += [f"{name}: {a.name}" for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
    assert not crossing, "private names imported across modules: " + ", ".join(crossing)
