"""Imports inside functions are kept only to defer a heavy library (issue 19).

An import inside a function hides a dependency from the reader and from the tools that draw
the structure, so the toolkit's imports sit at the top of their modules, except where one
defers a heavy library, so that ``import tiltalloc`` and the command line's start-up stay
cheap (``tests/test_architecture.py::test_import_tiltalloc_is_lazy``,
``benchmarks/bench_startup.py``), or a library that is no dependency of the toolkit (pytest,
for the conformance battery).  Such an import names a library in :data:`HEAVY` or
:data:`NOT_DEPENDENCIES`, or a module of the toolkit whose module-level imports reach one
(directly or through other toolkit modules) and that its own module does not load already;
and it carries a comment on its line or the line above saying why (a group of such imports,
one right below the other, may share the comment above the first; a linter pragma alone is
no reason).  Imports under ``if TYPE_CHECKING:`` never run and do not count.
"""

from __future__ import annotations

import ast
import io
import re
import subprocess
import sys
import tokenize
from pathlib import Path

from source_tree import PACKAGES, ROOT, is_type_checking, module_files  # tests/ is on sys.path

#: the libraries slow enough to import that a function may defer them
HEAVY = frozenset({"numba", "control", "matplotlib", "dask", "distributed", "cvxpy", "pyarrow",
                   "typst", "scipy"})

#: libraries that are not dependencies at all (the ``test`` extra brings them): imported at
#: the top, they would make the module fail to import without them
NOT_DEPENDENCIES = frozenset({"pytest"})

DEFERRABLE = HEAVY | NOT_DEPENDENCIES

#: entry modules that must start without more: there numpy counts as heavy too (``tiltalloc
#: --help`` runs in 0.1 s without it, 0.3 s with it, measured)
ENTRY_POINTS = {"tiltalloc/cli.py": DEFERRABLE | {"numpy"}}

#: folders the test leaves out (none: every layer follows the rule)
EXEMPT: tuple[str, ...] = ()




def _imports(tree: ast.AST) -> list[tuple[ast.Import | ast.ImportFrom, bool]]:
    """Every import node with whether it sits inside a function, skipping the bodies of
    ``if TYPE_CHECKING:``."""
    out = []
    stack: list[tuple[ast.AST, bool]] = [(tree, False)]
    while stack:
        node, in_function = stack.pop()
        if isinstance(node, ast.If) and is_type_checking(node.test):
            stack.extend((n, in_function) for n in node.orelse)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            out.append((node, in_function))
            continue
        inner = in_function or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef,
                                                 ast.Lambda))
        stack.extend((n, inner) for n in ast.iter_child_nodes(node))
    return sorted(out, key=lambda t: t[0].lineno)


def _targets(node: ast.Import | ast.ImportFrom, name: str, is_pkg: bool) -> list[str]:
    """The absolute dotted names an import statement asks for (``from m import a`` gives
    ``m.a``, which is a module or an attribute of ``m``)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if node.level:
        here = name.split(".") if is_pkg else name.split(".")[:-1]
        base = here[:len(here) - node.level + 1]
        mod = ".".join(base + ([node.module] if node.module else []))
    else:
        mod = node.module or ""
    return [f"{mod}.{a.name}" for a in node.names]


def _toolkit_module(target: str, files: dict) -> str | None:
    """The deepest toolkit module a dotted name reaches, or None outside the toolkit."""
    parts = target.split(".")
    while parts and ".".join(parts) not in files:
        parts.pop()
    return ".".join(parts) if parts else None


def _with_parents(module: str) -> list[str]:
    """Importing ``a.b.c`` runs ``a``, ``a.b`` and ``a.b.c``."""
    parts = module.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts) + 1)]


def heavy_reach(root: Path = ROOT, libs: frozenset[str] = DEFERRABLE) -> dict[str, set[str]]:
    """Toolkit module -> the libraries of ``libs`` that importing it loads, through module-level
    imports only (its own, its parent packages', and those of every toolkit module they
    import, transitively)."""
    files = module_files(root)
    direct: dict[str, set[str]] = {}
    edges: dict[str, set[str]] = {}
    for name, path in files.items():
        direct[name], edges[name] = set(), set()
        tree = ast.parse(path.read_text(), str(path))
        for node, in_function in _imports(tree):
            if in_function:
                continue
            for target in _targets(node, name, path.name == "__init__.py"):
                mod = _toolkit_module(target, files)
                if mod is not None:
                    edges[name].update(m for m in _with_parents(mod) if m in files)
                elif target.split(".")[0] in libs:
                    direct[name].add(target.split(".")[0])
        edges[name].update(m for m in _with_parents(name)[:-1] if m in files)
    reach: dict[str, set[str]] = {}
    for name in files:
        seen, todo, found = {name}, [name], set()
        while todo:
            m = todo.pop()
            found |= direct[m]
            todo.extend(e for e in edges[m] - seen)
            seen |= edges[m]
        reach[name] = found
    return reach


#: linter pragmas, which say nothing about why
_PRAGMA = re.compile(r"noqa(:\s*[A-Z]+[0-9]+(\s*,\s*[A-Z]+[0-9]+)*)?|type:\s*ignore(\[[^]]*\])?"
                     r"|pragma:\s*no\s*cover", re.IGNORECASE)


def _comment_lines(source: str) -> set[int]:
    """Lines holding a comment that says something (not a linter pragma alone)."""
    toks = tokenize.generate_tokens(io.StringIO(source).readline)
    return {t.start[0] for t in toks if t.type == tokenize.COMMENT
            and _PRAGMA.sub("", t.string).strip("#-:; \t")}


def function_imports(root: Path = ROOT) -> list[dict]:
    """Every import inside a function of the toolkit: file, line, what it imports, the heavy
    libraries it loads that its module does not load already at its top (empty: it defers
    nothing heavy, so it belongs at the top) and whether a comment sits on its line or the
    line above (or above the group of imports, one per line, that it ends)."""
    files = module_files(root)
    reaches = {libs: heavy_reach(root, libs) for libs in {DEFERRABLE, *ENTRY_POINTS.values()}}
    out = []
    for name, path in files.items():
        source = path.read_text()
        libs = ENTRY_POINTS.get(path.relative_to(root).as_posix(), DEFERRABLE)
        reach = reaches[libs]
        comments = _comment_lines(source)
        # the last line of each function-level import -> whether it is commented: an import
        # right below a commented one (a group) shares its comment
        group: dict[int, bool] = {}
        for node, in_function in _imports(ast.parse(source, str(path))):
            if not in_function:
                continue
            commented = bool({node.lineno, node.lineno - 1} & comments) or group.get(
                node.lineno - 1, False)
            group[node.end_lineno] = commented
            heavy: set[str] = set()
            targets = _targets(node, name, path.name == "__init__.py")
            for target in targets:
                mod = _toolkit_module(target, files)
                if mod is not None:
                    heavy |= reach[mod]
                elif target.split(".")[0] in libs:
                    heavy.add(target.split(".")[0])
            out.append({"file": path.relative_to(root).as_posix(), "line": node.lineno,
                        "imports": targets, "heavy": sorted(heavy - reach[name]),
                        "commented": commented})
    return out


def problems(root: Path = ROOT, exempt: tuple[str, ...] = EXEMPT) -> list[str]:
    """One line per function-level import that is not a commented deferral of a heavy
    library."""
    out = []
    for imp in function_imports(root):
        if imp["file"].startswith(exempt):
            continue
        where = f"{imp['file']}:{imp['line']} ({', '.join(imp['imports'])})"
        if not imp["heavy"]:
            out.append(f"{where}: defers nothing heavy, move it to the top of the module")
        elif not imp["commented"]:
            out.append(f"{where}: defers {', '.join(imp['heavy'])}; say so in a comment")
    return out


def test_function_level_imports_only_defer_heavy_libraries():
    found = problems()
    assert not found, "imports inside functions:\n" + "\n".join(found)


def test_the_scan_sees_a_light_import_hidden_in_a_function(tmp_path):
    """The check can fail: in a throw-away toolkit tree, a stdlib import and an import of a
    light toolkit module inside functions are flagged, so is a deferral of a heavy library
    with no comment (also after a blank line below a commented group, or with a linter
    pragma for its only comment), and an import of a
    heavy toolkit module from a module that loads that library already; a commented
    deferral, a commented group, an import of a toolkit module that reaches matplotlib
    through another module, and one under ``if TYPE_CHECKING:`` pass."""
    for d in PACKAGES:
        (tmp_path / d).mkdir()
        (tmp_path / d / "__init__.py").write_text("")
    pkg = tmp_path / "alloc"
    (pkg / "light.py").write_text("import json\n")
    (pkg / "plot.py").write_text("import matplotlib.pyplot as plt\n")
    (pkg / "uses_plot.py").write_text("from . import plot\n")
    (pkg / "user.py").write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n"
        "    from . import light\n"
        "def a():\n"
        "    import json\n"                                    # 5: stdlib
        "def b():\n"
        "    from .light import x\n"                           # 7: light toolkit module
        "def c():\n"
        "    import scipy.linalg\n"                            # 9: heavy, no comment
        "def d():\n"
        "    import cvxpy  # deferred: slow to import\n"      # 11: fine
        "def e():\n"
        "    # deferred: pulls in matplotlib\n"
        "    from .uses_plot import f\n"                       # 14: fine, transitively heavy
        "def g():\n"
        "    if TYPE_CHECKING:\n"
        "        from . import light\n"
        "def h():\n"
        "    # deferred: Dask\n"
        "    import dask\n"                                    # 20: fine
        "    from distributed import (\n"                      # 21: fine, in the group
        "        Client)\n"
        "    import pyarrow\n"                                 # 23: fine, in the group
        "\n"
        "    import typst\n"                                   # 25: after a blank line
        "def i():\n"
        "    import matplotlib  # noqa: F401\n")               # 27: a pragma says no why
    (pkg / "heavy_user.py").write_text(
        "import matplotlib\n"
        "def f():\n"
        "    from .plot import plt  # deferred: matplotlib, but loaded already\n")  # 3
    assert heavy_reach(tmp_path)["tiltalloc.alloc.uses_plot"] == {"matplotlib"}
    found = problems(tmp_path)
    assert [p.split(" ")[0] for p in found] == [
        "alloc/heavy_user.py:3", "alloc/user.py:5", "alloc/user.py:7", "alloc/user.py:9",
        "alloc/user.py:25", "alloc/user.py:27"]
    assert all("move it to the top" in found[i] for i in (0, 1, 2))
    assert "defers scipy" in found[3] and "defers typst" in found[4]
    assert "defers matplotlib" in found[5]


def test_the_command_lines_entry_may_defer_numpy_and_nothing_else_may(tmp_path):
    """:data:`ENTRY_POINTS`: in ``tiltalloc/cli.py`` a toolkit module that loads numpy may be
    deferred; the same import anywhere else is flagged."""
    for d in PACKAGES:
        (tmp_path / d).mkdir()
        (tmp_path / d / "__init__.py").write_text("")
    (tmp_path / "alloc" / "io.py").write_text("import numpy as np\n")
    body = "def f():\n    from tiltalloc.alloc.io import x  # deferred: numpy\n"
    (tmp_path / "tiltalloc" / "cli.py").write_text(body)
    (tmp_path / "tiltalloc" / "api.py").write_text(body)
    assert [p.split(" ")[0] for p in problems(tmp_path)] == ["tiltalloc/api.py:2"]


def test_help_loads_no_numpy():
    """What :data:`ENTRY_POINTS` keeps: ``tiltalloc --help`` builds its parser without numpy."""
    code = ("import sys\nfrom tiltalloc import cli\ncli.build_parser().format_help()\n"
            "print(sorted(m for m in ('numpy', *HEAVY) if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code.replace("HEAVY", repr(sorted(HEAVY)))],
                         capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
