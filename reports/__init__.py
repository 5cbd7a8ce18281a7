"""The PDF report (``tiltalloc report``): figures, tables, analysis pages and findings.

:func:`tiltalloc.reports.report.build_report` is the entry point; :mod:`tiltalloc.reports.figures`
holds the page builders and the shared print style, :mod:`tiltalloc.reports.findings` the sentences
generated from the measured numbers, :mod:`tiltalloc.reports.cli` the command.  May import
:mod:`tiltalloc.analysis` and :mod:`tiltalloc.alloc`.
"""

from __future__ import annotations

from typing import Any

__all__ = ["build_report"]


def __getattr__(name: str) -> Any:
    if name == "build_report":
        from .report import build_report  # deferred: numba, the whole toolkit

        return build_report
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
