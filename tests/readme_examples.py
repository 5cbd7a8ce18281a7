"""The usage examples of the README and docs/*.md: find them, run them, compare them with
what the text shows.

A usage example is an indented block of README.md or of a page of docs/ whose first line is
``$ tiltalloc ...``;
the lines after each ``$`` line, up to the next one, are the output the README shows.
Install commands, the command synopsis and the development how-to do not start with ``$``
and are not examples.

Comparison (:func:`compare`):

- timing fields are masked on both sides: the number of ``1.82 M steps/s`` (in any
  notation: ``0.0317``, ``5e-05``; the unit is fixed, so ``k steps/s`` is a difference),
  ``in 11.3 s``, and the wall-clock columns (``alloc med``, ``alloc worst``, ``speed``) of
  a comparison table;
- runs of spaces count as one (a table's alignment follows its widest cell), and blank
  lines do not count;
- a README line ``...`` stands for any number of output lines, and a line ending in
  `` ...`` for one line that starts with what precedes it.  Nowhere else may the output
  differ from the README.

Maintainers, after a change of output::

    python tests/readme_examples.py --show          # every example and what it prints now
    python tests/readme_examples.py --show --diff   # only those that differ, with the diff

then bring the text in line by hand.  The test (``tests/test_readme.py``) always compares
with the text, never with a stored run; it runs a command shown in two places once.
"""

from __future__ import annotations

import argparse
import difflib
import os
import re
import shlex
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def pages() -> list[Path]:
    """The files whose examples are run: the README, then every page of docs/."""
    return [README, *sorted((ROOT / "docs").glob("*.md"))]

TIMING_COLUMNS = ("alloc med", "alloc worst", "speed")
_MASKS = [
    # always M (tiltalloc.cli._speed): under load a speed is 0.0317 or 5e-05 M steps/s
    (re.compile(r"\b\d+(?:\.\d*)?(?:e[-+]?\d+)?\s+M steps/s"), "<T> M steps/s"),
    (re.compile(r"\bin \d+(?:\.\d+)? s\b"), "in <T> s"),
]


@dataclass
class Example:
    """One ``$ tiltalloc ...`` command of a page and the output shown under it."""

    line: int            # 1-based line of the ``$`` in its page
    command: str         # without the ``$ ``
    expected: list[str]  # the page's output lines, indentation removed
    page: str = "README.md"  # relative to the repository

    @property
    def where(self) -> str:
        return f"{self.page}:{self.line}"

    def args(self) -> list[str]:
        """The arguments after ``tiltalloc``: what ``tiltalloc.cli.main`` takes."""
        words = shlex.split(self.command)
        assert words[0] == "tiltalloc", self.command
        return words[1:]

    def argv(self) -> list[str]:
        return [sys.executable, "-m", "tiltalloc", *self.args()]


def examples(text: str | None = None, page: str = "README.md") -> list[Example]:
    """Every usage example of ``text`` (a page's text, named ``page``), in order; without
    ``text``, those of every page (:func:`pages`), the README's first."""
    if text is None:
        return [ex for p in pages() for ex in examples(p.read_text(encoding="utf-8"),
                                                       str(p.relative_to(ROOT)))]
    lines = text.splitlines()
    out: list[Example] = []
    i = 0
    in_fence = False
    while i < len(lines):
        ln = lines[i]
        if ln.startswith("```"):
            in_fence = not in_fence
        if not in_fence and ln.startswith("    $ tiltalloc"):
            # the block: lines indented by 4, blank lines inside it included
            j = i
            block = []
            while j < len(lines):
                if lines[j].startswith("    ") and lines[j].strip():
                    block.append((j, lines[j][4:]))
                elif not lines[j].strip() and j + 1 < len(lines) and \
                        lines[j + 1].startswith("    ") and lines[j + 1].strip():
                    block.append((j, ""))
                else:
                    break
                j += 1
            cur: Example | None = None
            for k, b in block:
                if b.startswith("$ "):
                    cur = Example(k + 1, b[2:].strip(), [], page)
                    out.append(cur)
                elif cur is not None:
                    cur.expected.append(b)
            i = j
            continue
        i += 1
    return out


#: the environment of every example: no reproducible-build date, a wide terminal
ENV_SET, ENV_UNSET = {"COLUMNS": "200"}, ("SOURCE_DATE_EPOCH",)


def run(ex: Example, cwd: Path, timeout: float = 600.0) -> tuple[int, str]:
    """Run one example as a user would (a fresh process, in ``cwd``): status, stdout.  The
    test runs them in its own process instead (``main()``, in ``cwd``, with this
    environment): the same output without a new interpreter per example."""
    env = {k: v for k, v in os.environ.items() if k not in ENV_UNSET}
    env.update(ENV_SET)
    # stdout only: progress bars and warnings go to stderr, which the README does not show
    p = subprocess.run(ex.argv(), cwd=cwd, env=env, capture_output=True,
                       text=True, timeout=timeout)
    return p.returncode, p.stdout


def _mask_table(lines: list[str]) -> list[str]:
    """Blank the wall-clock columns of a comparison table (columns are 2+ spaces apart)."""
    out, cols = [], None
    for ln in lines:
        cells = re.split(r"\s{2,}", ln.strip())
        if any(c in cells for c in TIMING_COLUMNS) and "verdict" in cells:
            cols = cells
        elif cols is not None and ln.strip().startswith("verdicts:"):
            cols = None
        elif cols is not None and len(cells) == len(cols) + 1:
            for c in TIMING_COLUMNS:
                if c in cols:
                    cells[1 + cols.index(c)] = "<T>"
            ln = "  ".join(cells)
        out.append(ln)
    return out


def normalise(lines: list[str]) -> list[str]:
    """Masked, whitespace-collapsed lines, trailing blank lines dropped."""
    out = []
    for ln in _mask_table(lines):
        for rx, rep in _MASKS:
            ln = rx.sub(rep, ln)
        ln = re.sub(r"\s+", " ", ln).strip()
        if ln:  # blank lines separate groups; they carry no result
            out.append(ln)
    return out


def compare(expected: list[str], actual: list[str]) -> str | None:
    """``None`` when the output matches what the page shows, else why not."""
    exp, act = normalise(expected), normalise(actual)

    def match(i: int, j: int) -> bool:
        # simple backtracking: "..." lines match any run of lines
        while i < len(exp):
            e = exp[i]
            if e == "...":
                return any(match(i + 1, k) for k in range(j, len(act) + 1))
            if j >= len(act):
                return False
            a = act[j]
            if e.endswith(" ...") and e != "...":
                if not a.startswith(e[:-4]):
                    return False
            elif e != a:
                return False
            i, j = i + 1, j + 1
        return j == len(act)

    if match(0, 0):
        return None
    diff = difflib.unified_diff(exp, act, "text (masked)", "actual (masked)", lineterm="")
    return "\n".join(diff)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Run the usage examples of the README and "
                                             "docs/*.md and show what they print now.")
    ap.add_argument("--show", action="store_true", help="print every example's actual output")
    ap.add_argument("--diff", action="store_true", help="only examples that differ, with a "
                                                        "diff against the README")
    ap.add_argument("-k", metavar="TEXT", help="only examples whose command contains TEXT")
    a = ap.parse_args(argv)
    bad = 0
    runs: dict[str, tuple[int, str]] = {}  # a command shown twice runs once
    with tempfile.TemporaryDirectory() as d:
        for ex in examples():
            if a.k and a.k not in ex.command:
                continue
            if ex.command not in runs:
                runs[ex.command] = run(ex, Path(d))
            rc, out = runs[ex.command]
            why = compare(ex.expected, out.splitlines())
            bad += why is not None
            if a.diff and why is None:
                continue
            print(f"--- {ex.where}: $ {ex.command}   (exit {rc}, "
                  f"{'matches' if why is None else 'DIFFERS'})")
            if a.show or a.diff:
                print("\n".join("    " + ln for ln in out.rstrip("\n").splitlines()))
            if a.diff and why:
                print(why)
            print()
    print(f"{bad} example(s) differ from their page")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
