"""Write docs/floquet-table.md: the Floquet multipliers and margins of every built-in scenario.

``python docs/gen_floquet_table.py`` writes it (minutes: an orbit, its linearisation and the
margin scans per scenario and allocator); ``--whole-input NAME[,NAME]`` also runs the
whole-input gain scan (``u_i -> g u_i``, the orbit shot again at each g) for those scenarios:
several minutes per 3-D scenario, so the table says which ones were skipped.  ``--resume
FILE[,FILE]`` keeps the rows those pages already have (a run cut short, or a part run
elsewhere with ``--page``) and makes only the others.  Nothing reruns it in the test suite: the
page says when and from which commit it was made.

For each built-in scenario (``tiltalloc scenarios``) and each of ``pinv`` and ``nullspace``
where its loop has them: the period, the tracking multipliers (|mu| range and geometric mean),
the null-space multipliers, the verdict, the delay / rate / motor-lag boundaries on the orbit,
and the gain intervals per input on the deviation (``du_i -> g du_i``) and, where run, on the
whole input.  A scenario that cannot be analysed says why in one cell.
"""

from __future__ import annotations

import argparse
import math
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from tiltalloc.alloc.scenario import builtin_scenarios, load_scenario
from tiltalloc.analysis.floquet import floquet_analysis
from tiltalloc.analysis.floquet_margins import input_names, orbit_margins, whole_input_gains

__all__ = ["rows", "render", "main", "PAGE"]

PAGE = Path(__file__).resolve().parent / "floquet-table.md"
ALLOCATORS = ("pinv", "nullspace")


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _mu(z: np.ndarray) -> str:
    a = np.abs(z)
    if len(a) == 0:
        return "none"
    if len(a) <= 2:
        return ", ".join(f"{v:.7g}" for v in a)
    gm = float(np.exp(np.mean(np.log(np.maximum(a, 1e-300)))))
    return f"{len(a)}: {a.min():.3g} .. {a.max():.3g} (geo. mean {gm:.4g})"


def _g(v) -> str:
    if v is None:
        return "-"
    return "inf" if math.isinf(v) else f"{v:.3g}"


def _intervals(gains: list[dict]) -> str:
    """Inputs with equal intervals grouped: ``dw1,dw3 0.114..3.32``."""
    groups: dict[str, list[str]] = {}
    for g in gains:
        groups.setdefault(f"{_g(g['lower'])}..{_g(g['upper'])}", []).append(g["input"])
    return "; ".join(f"{','.join(v)} {k}" for k, v in groups.items())


def _whole(ws: list[dict] | None) -> str:
    if not ws:
        return "skipped (see the page's head)"

    def edge(w, side):
        return f">{w[side + '_scanned_to']:.3g}" if w[side] is None else f"{w[side]:.3g}"
    return "; ".join(f"{w['input']} {edge(w, 'lower').replace('>', '<')}..{edge(w, 'upper')}"
                     for w in ws)


def row(name: str, allocator: str, whole: bool) -> list[str]:
    """One table row (errors in one cell)."""
    t0 = time.time()
    try:
        res = floquet_analysis(name, allocator)
    except Exception as exc:  # noqa: BLE001 - the table says why, in one cell
        return [name, allocator, f"not analysed: {type(exc).__name__}: {exc}"]
    head = [name, allocator, f"{res.period:.4g}", _mu(res.tracking), _mu(res.null),
            res.verdict()]
    try:
        m = orbit_margins(res, simulate_checks=False, whole_input=whole)
    except Exception as exc:  # noqa: BLE001
        return head + [f"margins failed: {type(exc).__name__}: {exc}"]
    k = m["largest_stable_delay_samples"]
    ktxt = ("unstable" if k == -1 else ">64" if k is None else str(k))
    lag = m["motor_lag_boundary_s"]
    null_lag = m.get("motor_lag_null_multiplier")
    lagtxt = _g(lag) + (f" (null |mu| {null_lag:.3g} at 0.9x)" if null_lag and null_lag > 1
                        else "")
    unconf = m.get("unconfirmed") or []
    conf_txt = ("planar: tests/test_floquet.py" if "confirmed" not in m
                else f"unconfirmed: {', '.join(unconf)}" if unconf
                else "yes: tests/test_floquet_margins3d.py")
    return head + [f"{ktxt} @ {m['rate_Hz']:g} Hz", _g(m["lowest_stable_rate_Hz"]), lagtxt,
                   _intervals(m["gain_margins_deviation"]),
                   _whole(m["gain_margins_whole_input"]), conf_txt,
                   f"{time.time() - t0:.0f}"]


def whole_cell(name: str, allocator: str) -> str:
    """The whole-input column alone (``--whole-only``: a row made without it keeps the rest)."""
    t0 = time.time()
    try:
        res = floquet_analysis(name, allocator)
        ws = [{**whole_input_gains(res, i), "index": i}
              for i in range(len(input_names(res.system)))]
    except Exception as exc:  # noqa: BLE001 - the table says why, in one cell
        return f"failed: {type(exc).__name__}: {exc}"
    return _whole(ws) + f" ({time.time() - t0:.0f} s)"


COLS = ["scenario", "allocator", "period [s]", "tracking |mu|", "null-space |mu|",
        "verdict", "largest stable delay [samples]", "lowest stable rate [Hz]",
        "motor-lag tau boundary [s]", "gain on the deviation (du -> g du) per input",
        "gain on the whole input (u -> g u) per input", "margins confirmed", "time [s]"]


def rows(whole_for: set[str], names: list[str] | None = None,
         done=None, skip: set[tuple[str, str]] = frozenset()) -> list[list[str]]:
    """Every scenario's rows; ``done(table)`` after each (the page is rewritten as it goes,
    so a run cut short leaves the rows it made and the rest marked not run)."""
    out = []
    for name in names or builtin_scenarios():
        for al in ALLOCATORS:  # a loop without one: its row says so
            if (name, al) in skip:
                continue
            r = row(name, al, name in whole_for)
            print(" | ".join(r), file=sys.stderr, flush=True)
            out.append(r)
            if done is not None:
                done(out)
    return out


def made_rows(page: Path) -> list[list[str]]:
    """The rows a page already has (those not marked "not run"), cells unescaped."""
    out = []
    for line in page.read_text().splitlines():
        if not line.startswith("| ") or line.startswith("| scenario |"):
            continue
        cells = [c.strip().replace("\\|", "|")
                 for c in re.split(r"(?<!\\)\|", line.strip()[1:-1])]
        if len(cells) > 2 and not cells[2].startswith("not run"):
            out.append(cells)
    return out


def whole_run_for(table: list[list[str]]) -> set[str]:
    """The scenarios whose rows have the whole-input scan (column 11)."""
    col = COLS.index("gain on the whole input (u -> g u) per input")
    return {r[0] for r in table if len(r) > col and r[col] and not r[col].startswith("skipped")}


def render(table: list[list[str]], whole_for: set[str]) -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, cwd=PAGE.parent, check=False).stdout.strip()
    except OSError:
        rev = "?"
    lines = [
        "# Floquet multipliers and margins of the built-in scenarios",
        "",
        "<!-- Generated by `python docs/gen_floquet_table.py`; do not edit by hand. -->",
        "",
        f"Made on {time.strftime('%Y-%m-%d', time.gmtime())} from commit {rev} (plus the "
        "working tree). Every figure is on the orbit (a small-perturbation statement, "
        "[analysis.md](analysis.md)): the orbit by shooting, its multipliers from the "
        "variational equations; the margins from the loop linearised along it and split at "
        "the actuators. The delay boundary is at the scenario's `controller.rate` (100 Hz "
        "where it has none); the lowest rate without delay; the motor lag on the propellers' "
        "inputs (3-D: each rotor's w'), scanned from 0.1 ms (3-D: from ~5 ms, the "
        "integrator's floor). `tiltalloc analyze NAME --allocator A` prints each with its "
        "simulation from the scenario's start.",
        "",
        "The whole-input gain scan (the orbit shot again at each g, 2 + 3 shootings a side "
        "per input) was run for: "
        + (", ".join(sorted(whole_for)) if whole_for else "none")
        + "; skipped for the others (several minutes per 3-D scenario and allocator on this "
        "machine): `tiltalloc analyze NAME` runs it.",
        "",
        "| " + " | ".join(COLS) + " |",
        "|" + "---|" * len(COLS),
    ]
    for r in table:
        r = r + [""] * (len(COLS) - len(r))
        lines.append("| " + " | ".join(_cell(c) for c in r) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--whole-input", default="", help="scenarios to run the whole-input "
                    "gain scan for (comma-separated)")
    ap.add_argument("--only", default="", help="these scenarios only (comma-separated)")
    ap.add_argument("--page", type=Path, default=PAGE, help="the page to write")
    ap.add_argument("--resume", default="", help="pages whose rows are kept (comma-separated)")
    ap.add_argument("--whole-only", action="store_true", help="fill only the whole-input "
                    "column of the kept rows of the --whole-input scenarios that skipped it")
    a = ap.parse_args(argv)
    whole = {s for s in a.whole_input.split(",") if s}
    kept: list[list[str]] = []
    for f in (s for s in a.resume.split(",") if s):
        kept += [r for r in made_rows(Path(f)) if (r[0], r[1]) not in {(k[0], k[1]) for k in kept}]
    # the 3-D loop's scenarios first: their margins are the newer ones
    every = sorted(builtin_scenarios(), key=lambda n: (load_scenario(n).loop.name != "fl3d", n))
    names = [s for s in a.only.split(",") if s] or every
    have = {(r[0], r[1]) for r in kept}

    def done(table):
        made = {(r[0], r[1]) for r in table} | have
        listed = names if a.only else every
        rest = [[n, al, "not run: the generator was stopped before this row"]
                for n in listed for al in ALLOCATORS if (n, al) not in made]
        order = {(n, al): k for k, (n, al) in enumerate(
            (n, al) for n in every for al in ALLOCATORS)}
        full = sorted(kept + table + rest, key=lambda r: order.get((r[0], r[1]), 1 << 30))
        a.page.write_text(render(full, whole_run_for(full)))

    if a.whole_only:
        col = COLS.index("gain on the whole input (u -> g u) per input")
        for r in kept:
            if r[0] in whole and len(r) > col and r[col].startswith("skipped"):
                r[col] = whole_cell(r[0], r[1])
                print(" | ".join(r), file=sys.stderr, flush=True)
                done([])
        done([])  # also with nothing to fill: the pages merged into one
        print(f"wrote {a.page}")
        return 0
    rows(whole, names, done, skip=have)
    print(f"wrote {a.page}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
