"""The toolkit's source as the import checks read it: which folder installs as which package,
every module's file, and the ``if TYPE_CHECKING:`` test (tests/test_import_cycles.py and
tests/test_function_imports.py share them)."""

from __future__ import annotations

import ast
from pathlib import Path

__all__ = ["ROOT", "PACKAGES", "module_files", "is_type_checking"]

ROOT = Path(__file__).resolve().parents[1]

#: source folder -> the package it installs as
PACKAGES = {"tiltalloc": "tiltalloc", "alloc": "tiltalloc.alloc",
            "analysis": "tiltalloc.analysis", "reports": "tiltalloc.reports"}


def module_files(root: Path = ROOT) -> dict[str, Path]:
    """Installed module name -> source file, for every module of the toolkit."""
    out: dict[str, Path] = {}
    for folder, pkg in PACKAGES.items():
        for path in sorted((root / folder).rglob("*.py")):
            rel = path.relative_to(root / folder).with_suffix("").parts
            if rel[-1] == "__init__":
                rel = rel[:-1]
            out[".".join((pkg, *rel))] = path
    return out


def is_type_checking(test: ast.expr) -> bool:
    """Whether an ``if`` test is ``TYPE_CHECKING`` (its body never runs)."""
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")
