"""No import circles between the toolkit's modules (issue 19).

Every ``import`` statement counts, at module level and inside functions alike: an import
hidden in a function still ties the two modules together, and a circle of them means neither
can be read, tested or moved without the other.  Imports under ``if TYPE_CHECKING:`` do not
count (they never run).  Import strings (a registry's lazy targets) are data, not imports.
"""

from __future__ import annotations

import ast
from pathlib import Path

from source_tree import ROOT, is_type_checking, module_files  # tests/ is on sys.path


def _import_nodes(tree: ast.AST):
    """Every Import/ImportFrom node, skipping the bodies of ``if TYPE_CHECKING:``."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def import_graph(root: Path = ROOT) -> dict[str, dict[str, int]]:
    """Module -> {module it imports: line of the first such import}, inside the toolkit."""
    files = module_files(root)
    graph: dict[str, dict[str, int]] = {}
    for name, path in files.items():
        is_pkg = path.name == "__init__.py"
        here = name.split(".") if is_pkg else name.split(".")[:-1]
        edges: dict[str, int] = {}

        def add(target: str, line: int, name: str = name, edges: dict = edges) -> None:
            # the deepest toolkit module the name reaches ("a.b.c" may be a.b's attribute c)
            parts = target.split(".")
            while parts and ".".join(parts) not in files:
                parts.pop()
            if parts and ".".join(parts) != name:
                edges.setdefault(".".join(parts), line)

        for node in _import_nodes(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                for a in node.names:
                    add(a.name, node.lineno)
                continue
            if node.level:
                base = here[:len(here) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                sub = f"{mod}.{a.name}"
                add(sub if sub in files else mod, node.lineno)
        graph[name] = edges
    return graph


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, {}):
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _describe(comp: list[str], graph: dict[str, dict[str, int]], files) -> str:
    inner = [f"  {a} -> {b} ({files[a].relative_to(ROOT)}:{graph[a][b]})"
             for a in comp for b in graph[a] if b in comp]
    return "\n".join([" <-> ".join(comp), *inner])


def test_no_import_cycle_between_the_toolkits_modules():
    graph = import_graph()
    files = module_files()
    found = cycles(graph)
    assert not found, "import cycles:\n" + "\n".join(_describe(c, graph, files) for c in found)


def test_the_cycle_check_sees_a_cycle_hidden_in_a_function(tmp_path):
    """The check can fail: two modules importing each other, one inside a function, form a
    cycle; the same import under ``if TYPE_CHECKING:`` does not."""
    pkg = tmp_path / "alloc"
    pkg.mkdir()
    for d in ("tiltalloc", "analysis", "reports"):
        (tmp_path / d).mkdir()
        (tmp_path / d / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\n")
    (pkg / "b.py").write_text("def f():\n    from .a import x\n    return x\n")
    (pkg / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                              "    from . import d\n")
    (pkg / "d.py").write_text("from . import c\n")
    assert cycles(import_graph(tmp_path)) == [["tiltalloc.alloc.a", "tiltalloc.alloc.b"]]
