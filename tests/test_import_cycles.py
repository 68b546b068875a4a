"""No import cycles between modules: the graph of module-level imports inside the five packages is acyclic.

An edge ``a -> b`` is an import that runs when ``a`` is imported: at module level, in a class body, under a
module-level ``if``/``try``. Imports inside functions (lazy by design) and under ``if TYPE_CHECKING:`` (never
run) are left out. ``from pkg import name`` points at ``pkg.name`` when that is a module, else at ``pkg``.
Importing a submodule also runs its package's ``__init__``, but that implicit edge is not counted: a package
re-exporting its submodules is not a cycle. The layers between the packages are import-linter's
(tests/test_layers.py); this is the rule inside each of them."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("conventions", "flightsim", "perception", "planner", "service")


def _modules(root: Path, packages=PACKAGES) -> dict[str, Path]:
    out = {}
    for pkg in packages:
        for f in sorted((root / pkg).rglob("*.py")):
            rel = f.relative_to(root).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out[".".join(parts)] = f
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _eager_imports(body: list[ast.stmt]):
    """The import statements that run with the module: not in functions, not under ``if TYPE_CHECKING:``."""
    for node in body:
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            continue
        elif isinstance(node, ast.If):
            if not _is_type_checking(node.test):
                yield from _eager_imports(node.body)
            yield from _eager_imports(node.orelse)
        elif isinstance(node, ast.ClassDef | ast.With | ast.AsyncWith | ast.For | ast.AsyncFor | ast.While):
            yield from _eager_imports(node.body)
            yield from _eager_imports(getattr(node, "orelse", []))
        elif isinstance(node, ast.Try | ast.TryStar):
            for part in (node.body, node.orelse, node.finalbody, *[h.body for h in node.handlers]):
                yield from _eager_imports(part)
        elif isinstance(node, ast.Match):
            for case in node.cases:
                yield from _eager_imports(case.body)


def _resolve(module: str, is_pkg: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_pkg else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def import_graph(root: Path = ROOT, packages=PACKAGES) -> dict[str, set[str]]:
    """module → the modules of ``packages`` it imports when it is imported."""
    mods = _modules(root, packages)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, f in mods.items():
        is_pkg = f.name == "__init__.py"
        for node in _eager_imports(ast.parse(f.read_text(encoding="utf-8"), str(f)).body):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                src = _resolve(m, is_pkg, node)
                targets = [f"{src}.{a.name}" if f"{src}.{a.name}" in mods else src for a in node.names]
            for t in targets:
                while t and t not in mods:  # `import a.b.c` of a name below a module: the module
                    t = t.rpartition(".")[0]
                if t and t != m:
                    graph[m].add(t)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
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
    return sorted(out)


def test_no_import_cycles_between_modules():
    graph = import_graph()
    assert len(graph) > 100 and graph["service.pipeline"]  # the walk found the tree and its imports
    found = cycles(graph)
    assert not found, "import cycles (module-level imports):\n" + "\n".join(" <-> ".join(c) for c in found)


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)


def test_a_cycle_is_found_and_lazy_or_type_checking_imports_are_not(tmp_path):
    _write(tmp_path, {
        "pkg/__init__.py": "from pkg.a import A  # a package re-exporting its module is no cycle\n",
        "pkg/a.py": "from pkg import b\n\nA = 1\n",
        "pkg/b.py": "import pkg.c\n",
        "pkg/c.py": "from .a import A  # relative, back to the start: a -> b -> c -> a\n",
        "pkg/d.py": "from typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n    from pkg.e import E\n",
        "pkg/e.py": "from pkg.d import TYPE_CHECKING\n\n\ndef f():\n    from pkg.d import x\n\nE = 1\n",
        "pkg/f.py": "try:\n    from pkg.g import G\nexcept ImportError:\n    G = None\n",
        "pkg/g.py": "class K:\n    from pkg.f import G\n\nG = 1\n",
    })
    graph = import_graph(tmp_path, ("pkg",))
    assert graph["pkg.a"] == {"pkg.b"} and graph["pkg.c"] == {"pkg.a"}
    assert graph["pkg.d"] == set() and graph["pkg.e"] == {"pkg.d"}
    assert cycles(graph) == [["pkg.a", "pkg.b", "pkg.c"], ["pkg.f", "pkg.g"]]
