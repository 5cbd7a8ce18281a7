"""Typst markup from Python values, and the compilation of a document to PDF.

The report is one Typst document: :mod:`tiltalloc.reports.report` writes its source (a preamble from
``templates/report.typ`` plus one block per page) into a temporary folder beside the SVG
figures and compiles it with the ``typst`` package (a self-contained wheel with embedded
fonts).  System fonts are ignored and the creation time is passed explicitly, so the same
source gives the same bytes on every machine.
"""

from __future__ import annotations

import datetime as _dt
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["text", "strong", "heading", "paragraph", "figure", "bullets", "Column", "table",
           "fmt_sci", "fmt_fixed", "fmt_sig", "fmt_time", "summary_rows", "summary_table",
           "compile_pdf", "TEMPLATE"]

TEMPLATE = Path(__file__).resolve().parent / "templates" / "report.typ"

# Characters with a meaning in Typst markup; a backslash makes each one literal.
_SPECIAL = re.compile(r"([\\#$*_`<>@\[\]~/'\"=+\-])")


def text(s: Any) -> str:
    """``s`` as literal Typst markup text (no character keeps a markup meaning)."""
    out = _SPECIAL.sub(r"\\\1", str(s))
    return out.replace("\n", " ")


def strong(s: Any) -> str:
    return f"*{text(s)}*"


def heading(title: str, level: int = 1, label: str | None = None) -> str:
    """A numbered heading (it becomes an outline entry and a PDF bookmark)."""
    lab = f" <{label}>" if label else ""
    return f"\n{'=' * level} {text(title)}{lab}\n"


def paragraph(s: str, raw: bool = False) -> str:
    """A paragraph; ``raw`` when ``s`` is already markup."""
    return "\n" + (s if raw else text(s)) + "\n"


def bullets(items: Sequence[str], raw: bool = False) -> str:
    return "\n" + "\n".join(f"- {it if raw else text(it)}" for it in items) + "\n"


def figure(path: str, caption: str, width: str = "100%", raw_caption: bool = False,
           height: str | None = None) -> str:
    """An included image (path relative to the document) with a numbered caption."""
    size = f"width: {width}" + (f", height: {height}" if height else "")
    cap = caption if raw_caption else text(caption)
    return f'\n#figure(image("{path}", {size}), caption: [{cap}])\n'


# --- number formats: one per column, digits chosen per quantity ------------------------

_SUP = str.maketrans("-0123456789", "\u207b\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076"
                     "\u2077\u2078\u2079")


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def fmt_sci(digits: int = 2) -> Callable[[Any], str]:
    """Scientific notation with ``digits`` significant digits: ``2.2×10⁻⁷``; 0 as ``0``.

    For quantities spanning orders of magnitude (errors, rates): every cell of the column
    has the same shape, so 1e-20 never sits beside 9182 in another notation.
    """
    def f(v) -> str:
        if not _finite(v):
            return "–"
        if v == 0:
            return "0"
        m, e = f"{v:.{digits - 1}e}".split("e")
        e = int(e)
        m = m.replace("-", "\u2212")
        return m if e == 0 else f"{m}×10{str(e).translate(_SUP)}"
    return f


def fmt_fixed(decimals: int, signed: bool = False) -> Callable[[Any], str]:
    """Fixed point with ``decimals`` decimals (for bounded quantities: angles, omega)."""
    def f(v) -> str:
        if not _finite(v):
            return "–"
        s = f"{v:+.{decimals}f}" if signed else f"{v:.{decimals}f}"
        return s.replace("-", "\u2212")
    return f


def fmt_sig(digits: int = 3) -> Callable[[Any], str]:
    """``digits`` significant digits without an exponent (for values of one magnitude)."""
    def f(v) -> str:
        if not _finite(v):
            return "–"
        if v == 0:
            return "0"
        d = max(0, digits - 1 - int(math.floor(math.log10(abs(v)))))
        return f"{v:.{d}f}".replace("-", "\u2212")
    return f


def fmt_time(decimals: int = 1, none: str = "never") -> Callable[[Any], str]:
    """A time in seconds, fixed point; ``None`` reads ``never``."""
    fixed = fmt_fixed(decimals)

    def f(v) -> str:
        return none if v is None else fixed(v)
    return f


def parse_number(cell: str) -> float:
    """Inverse of the formats above (for tests and checks): ``2.2×10⁻⁷`` -> 2.2e-07."""
    inv = {v: k for k, v in zip("0123456789-", "\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076"
                                "\u2077\u2078\u2079\u207b", strict=True)}
    s = cell.replace("\u2212", "-").replace("+", "")
    if "×10" in s:
        m, e = s.split("×10")
        return float(m) * 10.0 ** int("".join(inv.get(c, c) for c in e))
    return float(s)


@dataclass(frozen=True)
class Column:
    """One table column: header, unit (shown in the header), key into a row, format."""

    header: str
    unit: str
    key: str
    fmt: Callable[[Any], str]
    group: str = ""
    align: str = "right"


def table(columns: Sequence[Column], rows: Sequence[dict[str, Any]], first: str = "",
          first_key: str = "name", caption: str = "", label: str | None = None,
          font_size: str = "8pt", inset: str = "(x: 4pt, y: 3pt)"
          ) -> tuple[str, list[list[str]]]:
    """A typeset table and its formatted cells (``inset``: the cells' padding, Typst).

    Returns the markup and the cells as printed (first column included), so callers can
    record what the page shows beside the numbers it came from.
    """
    cells = [[str(r.get(first_key, ""))] + [c.fmt(r.get(c.key)) for c in columns]
             for r in rows]
    ncol = len(columns) + 1
    aligns = ["left"] + [c.align for c in columns]
    groups: list[tuple[str, int]] = []
    for c in columns:
        if groups and groups[-1][0] == c.group:
            groups[-1] = (c.group, groups[-1][1] + 1)
        else:
            groups.append((c.group, 1))
    head = []
    if any(g for g, _ in groups):
        head.append("[]")
        for g, n in groups:
            head.append(f"table.cell(colspan: {n}, align: center)[{strong(g) if g else ''}]")
    head.append(f"[{strong(first)}]")
    for c in columns:
        unit = f" \\ [{text(c.unit)}]" if c.unit else ""
        head.append(f"[{strong(c.header)}{unit}]")
    body = [f"[{text(v)}]" for row in cells for v in row]
    src = (f"#figure(text(size: {font_size})[#table(columns: {ncol}, "
           f"align: ({', '.join(aligns)}), stroke: none, inset: {inset},\n"
           "  table.hline(stroke: 0.8pt),\n"
           f"  table.header({', '.join(head)}),\n  table.hline(stroke: 0.5pt),\n  "
           + ", ".join(body) + ",\n  table.hline(stroke: 0.8pt))]"
           + (f", caption: [{caption}], kind: table" if caption else ", kind: table")
           + ")" + (f" <{label}>" if label else "") + "\n")
    return src, cells


def summary_rows(lines: Sequence[str]) -> list[tuple[str, str]]:
    """``(label, text)`` rows of a ``tiltalloc analyze`` section: each line is two spaces,
    a label padded to 19 columns, then its text; a line with a blank label continues the
    row above, and a line without the two-space indent is a sub-heading (empty label)."""
    rows: list[tuple[str, str]] = []
    for ln in lines:
        if not ln.strip():
            continue
        if not ln.startswith("  "):
            rows.append(("", ln.strip()))
            continue
        label, rest = ln[2:21].strip(), ln[21:].strip()
        if len(ln) > 21 and ln[20] != " " and ln[21] != " ":  # a label past its column
            head, sep, tail = ln.strip().partition("  ")
            if sep:
                label, rest = head, tail.strip()
        if not label and rows:
            rows[-1] = (rows[-1][0], f"{rows[-1][1]} {rest}")
        else:
            rows.append((label, rest))
    return rows


def summary_table(lines: Sequence[str], caption: str = "", font_size: str = "7pt") -> str:
    """The rows of :func:`summary_rows` as a two-column table (label, text)."""
    body = ", ".join(f"[{strong(a) if a else ''}], [{text(b)}]" for a, b in summary_rows(lines))
    return (f"#figure(text(size: {font_size})[#table(columns: (auto, 1fr), align: (left, left),"
            " stroke: none, inset: (x: 4pt, y: 2.5pt),\n  table.hline(stroke: 0.8pt),\n  "
            + body + ",\n  table.hline(stroke: 0.8pt))]"
            + (f", caption: [{caption}]" if caption else "") + ", kind: table)\n")


# --- compilation ------------------------------------------------------------------------

def compile_pdf(main: Path, date: _dt.datetime, fonts: Sequence[str] = (),
                format: str = "pdf", ppi: float | None = None) -> Any:
    """Compile ``main`` (a .typ file; images relative to its folder) to PDF bytes (or, with
    ``format="png"``, a list of page images at ``ppi``).

    ``date`` is the creation time written into the PDF; with ``SOURCE_DATE_EPOCH`` the
    caller passes that time, and the output is byte-identical from run to run.  ``fonts``:
    folders of the fonts the figures' text needs, besides Typst's own (never the system's,
    so that every machine sets the same text).
    """
    import typst  # deferred: typst, only when the PDF is compiled

    kw = {"ppi": ppi} if ppi else {}
    return typst.compile(str(main), root=str(main.parent), ignore_system_fonts=True,
                         font_paths=list(fonts), timestamp=int(date.timestamp()),
                         format=format, **kw)
