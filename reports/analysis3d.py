"""The analysis section's pages on the 3-D tilt-rotor (issue 24, item 4).

Three pages, each a figure, prose written for the page and a small table:

- **Floquet multipliers** of the tilt-rotor loops (the level circle, the rotated ellipse, the
  wobble; ``pinv`` and ``nullspace``) in the complex plane with the unit circle, each
  labelled tracking or null space (:func:`tiltalloc.analysis.floquet.floquet_analysis`);
- **invertibility maps** (:func:`tiltalloc.analysis.invertibility.invertibility_map`): the
  tilt-rotor's ``J`` over the tilts of two opposite rotors with both stopped (its singular
  lines α₁ = α₃ mod π), and the gait's square pinned system ``[J; C]`` over (α₁, α₂);
- **the drift against the ellipse's rotation angle**
  (:func:`tiltalloc.analysis.null_drift_sweep.ellipse_angle_sweep`; :data:`DRIFT_ANGLE_PAGE`
  turns the page off, for a small test report).

Every job is a module-level function of keyword arguments returning a picklable dict, so it
runs on the report's engine (:mod:`.tasks`) like every other job.  The figure and text
functions take those dicts (``floquet_figure(results)``, ``drift_angle_body(d)``), so a
test can call them on dicts it builds itself.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from tiltalloc.analysis.floquet import floquet_analysis
from tiltalloc.analysis.invertibility import invertibility_map
from tiltalloc.analysis.null_drift_sweep import ellipse_angle_sweep

from . import typeset as T
from .analysis_text import number
from .figures import LEGEND_MARGIN, PORTRAIT_FIGURE, report_style, row_legends
from .pages import Job, Page, PageData, ReportConfig, register_pages

__all__ = ["FLOQUET_SCENARIOS", "FLOQUET_ALLOCATORS", "DRIFT_ANGLE_PAGE", "floquet_job",
           "invertibility_job", "drift_angle_job", "map_plan", "drift_angles",
           "floquet_figure", "floquet_body", "invertibility_figure", "invertibility_body",
           "drift_angle_figure", "drift_angle_body", "floquet_plan", "floquet_rows",
           "analysis3d_pages"]

FLOQUET_SCENARIOS = ("tiltrotor", "tiltrotor-ellipse", "tiltrotor-wobble")
FLOQUET_ALLOCATORS = ("pinv", "nullspace")

#: the drift-against-angle page is in the report when this is true: the module it needs
#: (another branch's) is found
DRIFT_ANGLE_PAGE = True

#: |mu| below this is drawn at it on the log axis (tracking multipliers are ~1e-6)
_MU_FLOOR = 1e-9
_MARK = {"pinv": "o", "nullspace": "x"}
_COLOUR = {"tracking": "C0", "null space": "C1"}


def _failure(call: str, exc: BaseException) -> dict[str, Any]:
    return {"ok": False, "error": f"{type(exc).__name__}: {exc}", "call": call}


# --- the jobs (in the report's workers) ------------------------------------------------------

def floquet_job(scenario: str, allocator: str) -> dict[str, Any]:
    """``floquet_analysis(scenario, allocator).to_dict()`` with ``ok``; an error is a dict
    saying so (a failed analysis is a row saying so, never a missing page)."""
    try:
        return {"ok": True, **floquet_analysis(scenario, allocator).to_dict()}
    except Exception as exc:  # noqa: BLE001 - see the docstring
        return _failure(f"floquet_analysis({scenario!r}, {allocator!r})", exc)


def invertibility_job(scenario: str, allocator: str, coordinates: tuple[str, str],
                      points: int, pinned: tuple[tuple[str, float], ...] = (),
                      ranges: tuple[tuple[str, tuple[float, float]], ...] = ()
                      ) -> dict[str, Any]:
    """One invertibility map's ``to_dict()`` with ``ok`` (or the error)."""
    try:
        m = invertibility_map(scenario, allocator, tuple(coordinates), points=points,
                              pinned=dict(pinned), ranges=dict(ranges))
        return {"ok": True, **m.to_dict()}
    except Exception as exc:  # noqa: BLE001 - see floquet_job
        return _failure(f"invertibility_map({scenario!r}, {allocator!r})", exc)


def drift_angle_job(scenario: str, allocator: str, angles_deg: tuple[float, ...]
                    ) -> dict[str, Any]:
    """``ellipse_angle_sweep(...).to_dict()`` with ``ok`` (or the error)."""
    try:
        sw = ellipse_angle_sweep(scenario=scenario, allocator=allocator,
                                     angles_deg=np.asarray(angles_deg, dtype=float))
        return {"ok": True, **sw.to_dict()}
    except Exception as exc:  # noqa: BLE001 - see floquet_job
        return _failure(f"ellipse_angle_sweep({scenario!r}, {allocator!r})", exc)


def floquet_plan(quick: bool = False) -> list[tuple[str, str]]:
    """(scenario, allocator) of the multipliers page (a test may empty it: no page)."""
    return [(sc, al) for sc in FLOQUET_SCENARIOS for al in FLOQUET_ALLOCATORS]


def map_plan(quick: bool = False) -> list[dict[str, Any]]:
    """The two maps of the invertibility page (keyword arguments of :func:`invertibility_job`).

    Odd point counts put 0 and ±π on the grid: the singular lines pass through grid points.
    The gait's map is over a quarter turn either side of α₁ = α₂ = π, where its singular set
    lies (over a whole turn it is a few corner cells).
    """
    n = 41 if quick else 121
    near_pi = (math.pi / 2, 3 * math.pi / 2)
    return [
        {"scenario": "tiltrotor", "allocator": "pinv", "coordinates": ("alpha1", "alpha3"),
         "points": n, "pinned": (("omega1", 0.0), ("omega3", 0.0))},
        {"scenario": "tiltrotor", "allocator": "gait", "coordinates": ("alpha1", "alpha2"),
         "points": n, "pinned": (), "ranges": (("alpha1", near_pi), ("alpha2", near_pi))},
    ]


def drift_angles(quick: bool = False) -> tuple[float, ...]:
    """The ellipse's rotation angles of the drift page [deg]: 19 (every 5°), 7 quick."""
    return tuple(float(a) for a in np.linspace(0.0, 90.0, 7 if quick else 19))


# --- Floquet multipliers -----------------------------------------------------------------------

def _key(scenario: str, allocator: str) -> str:
    return f"{scenario} + {allocator}"


def floquet_figure(results: dict[str, dict[str, Any]]):
    """The multipliers: a column per path; top, the complex plane with the unit circle;
    below, |μ| (log) against arg μ, where the tracking multipliers (|μ| ~ 1e-6, all at the
    origin above) separate from the null space's near 1.

    ``results`` maps ``"scenario + allocator"`` to a :func:`floquet_job` dict.
    """
    from matplotlib.figure import Figure  # deferred: matplotlib, only when a figure is drawn

    scen = [s for s in FLOQUET_SCENARIOS if any(k.startswith(s + " + ") for k in results)]
    size = (PORTRAIT_FIGURE[0], 4.3)
    fig = Figure(figsize=size)
    gs = fig.add_gridspec(2, len(scen), left=0.62 / size[0],
                          right=1.0 - LEGEND_MARGIN / size[0], top=1.0 - 0.3 / size[1],
                          bottom=0.45 / size[1], hspace=0.42, wspace=0.12)
    grid = np.empty((2, len(scen)), dtype=object)
    ring = np.linspace(0.0, 2 * math.pi, 361)
    for j, sc in enumerate(scen):
        top = fig.add_subplot(gs[0, j], sharex=grid[0, 0], sharey=grid[0, 0])
        low = fig.add_subplot(gs[1, j], sharey=grid[1, 0])
        grid[:, j] = top, low
        top.plot(np.cos(ring), np.sin(ring), color="0.6", lw=0.7, label="unit circle")
        low.axhline(1.0, color="0.6", lw=0.7)
        for al in FLOQUET_ALLOCATORS:
            d = results.get(_key(sc, al))
            if not d or not d.get("ok"):
                continue
            for lab in ("tracking", "null space"):
                mu = [complex(m["re"], m["im"]) for m in d["multipliers"]
                      if m["label"] == lab]
                if not mu:
                    continue
                z = np.array(mu)
                kw = dict(ls="none", marker=_MARK[al], color=_COLOUR[lab], ms=4.5,
                          mfc="none" if al == "pinv" else _COLOUR[lab], mew=0.9,
                          label=f"{al}: {lab}")
                top.plot(z.real, z.imag, **kw)
                low.plot(np.angle(z), np.maximum(np.abs(z), _MU_FLOOR), **kw)
        top.set_aspect("equal", adjustable="box")  # shared axes: the box, not the limits
        top.set_title(sc, loc="left")
        top.set_xlabel("Re μ")
        low.set_yscale("log")
        low.set_xlim(-1.1 * math.pi, 1.1 * math.pi)
        low.set_xticks([-math.pi, 0.0, math.pi], ["−π", "0", "π"])
        low.set_xlabel("arg μ [rad]")
        low.set_title("|μ| against arg μ", loc="left")
        if j == 0:
            top.set_ylabel("Im μ")
            low.set_ylabel("|μ|")
        else:
            top.tick_params(labelleft=False)
            low.tick_params(labelleft=False)
    if len(scen):
        grid[0, 0].set_xlim(-1.25, 1.25)
        grid[0, 0].set_ylim(-1.25, 1.25)
        grid[1, 0].set_ylim(_MU_FLOOR / 3, 3.0)
        # one legend for the figure, right of the top row (the rows draw the same series)
        row_legends(np.array([list(grid[0]), ]))
    return fig


def floquet_rows(results: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One table row per (path, allocator): the largest tracking |μ|, the null space's
    |μ|, each coordinate's change over one period, the verdict."""
    rows = []
    for sc in FLOQUET_SCENARIOS:
        for al in FLOQUET_ALLOCATORS:
            d = results.get(_key(sc, al))
            if d is None:
                continue
            row: dict[str, Any] = {"name": _key(sc, al)}
            if not d.get("ok"):
                row["verdict"] = "failed"
                rows.append(row)
                continue
            tr = [m["abs"] for m in d["multipliers"] if m["label"] == "tracking"]
            nl = sorted((m["abs"] for m in d["multipliers"] if m["label"] == "null space"),
                        reverse=True)
            dr = d.get("drift") or {}
            per = dict(zip(dr.get("names", []), dr.get("per_period", []), strict=False))
            row.update(track=max(tr) if tr else None, null1=nl[0] if nl else None,
                       null2=nl[1] if len(nl) > 1 else None,
                       tilt=per.get("alternating_tilt"), thrust=per.get("alternating_thrust"),
                       verdict="drifts" if d.get("drifts") else (
                           "contracts" if nl and max(nl) < 1 - 1e-6 else "neutral"))
            rows.append(row)
    return rows


def floquet_body(results: dict[str, dict[str, Any]]) -> str:
    """The page's prose and table, from the numbers of ``results``."""
    rows = floquet_rows(results)
    ok = [r for r in rows if r.get("verdict") != "failed"]
    tr = max((r["track"] for r in ok if r.get("track") is not None), default=None)
    parts = ["\nThe multipliers μ are the eigenvalues of the monodromy matrix over one period "
             "of the reference (2π s) on the orbit the run from each scenario's start "
             "reaches. Each is labelled from the block-triangular chart: the tracking "
             "errors, and the two null-space coordinates of the actuator state (the "
             "alternating tilt and thrust)."]
    if tr is not None:
        parts.append(f" Every tracking multiplier lies at |μ| ≤ {number(tr, 2)}: the "
                     "designed poles contract the tracking error by that factor per period "
                     "on every path, with either allocator.")
    for al in FLOQUET_ALLOCATORS:
        mine = [r for r in ok if r["name"].endswith(" + " + al) and r.get("null1") is not None]
        if not mine:
            continue
        hi = max(r["null1"] for r in mine)
        lo = min(r["null1"] for r in mine)
        drifting = [r["name"].split(" + ")[0] for r in mine if r["verdict"] == "drifts"]
        if al == "pinv":
            parts.append(f" Under `pinv` the largest null-space multiplier is {number(lo, 4)}"
                         f" to {number(hi, 4)}: nothing holds the null space, so it is "
                         "neutral or contracts only slowly, and the orbit is that of the "
                         "loop with the null-space coordinates frozen.")
            if drifting:
                parts.append(" On " + ", ".join(f"`{s}`" for s in drifting)
                             + " the true loop moves them over each period (the table's "
                             "drift columns): the state drift. On the level circle it does "
                             "not.")
        else:
            parts.append(f" `nullspace` pulls both coordinates to its preferred input: its "
                         f"null-space multipliers are at most {number(hi, 2)}, and nothing "
                         "drifts.")
    failed = [r["name"] for r in rows if r.get("verdict") == "failed"]
    if failed:
        parts.append(" The analysis failed for " + ", ".join(T.text(f) for f in failed)
                     + " (row marked).")
    sci = T.fmt_sci(2)
    cols = [T.Column("tracking max", "", "track", sci, "|μ|"),
            T.Column("null space 1", "", "null1", T.fmt_fixed(4), "|μ|"),
            T.Column("null space 2", "", "null2", T.fmt_fixed(4), "|μ|"),
            T.Column("alt. tilt", "rad", "tilt", sci, "change per period"),
            T.Column("alt. thrust", "rad²/s²", "thrust", sci, "change per period"),
            T.Column("null space", "", "verdict", str, "", "left")]
    src, _ = T.table(cols, rows, first="path + allocator",
                     caption="Floquet multipliers of the tilt-rotor loops and the null-space "
                             "coordinates' change over one period of the true loop.",
                     font_size="7.5pt")
    return "\n" + "".join(parts) + "\n" + src


def _floquet_results(data: PageData) -> dict[str, dict[str, Any]]:
    return {j: data.jobs[j] for j in data.params["jobs"]}


def _floquet_page_figure(data: PageData):
    with report_style():
        return floquet_figure(_floquet_results(data))


def _floquet_page_body(data: PageData) -> str:
    return floquet_body(_floquet_results(data))


# --- invertibility maps -------------------------------------------------------------------------

def _map_title(d: dict[str, Any]) -> str:
    pin = ", ".join(f"{_pretty(k)} = {v:g}" for k, v in (d.get("pinned") or {}).items())
    what = "[J; C]" if d["matrix"].startswith("[J; C]") else d["matrix"].split(" (")[0]
    return f"{d['scenario']} + {d['allocator']}: {what}" + (f", {pin}" if pin else "")


def _pretty(name: str) -> str:
    """``alpha1`` as α₁, ``omega3`` as ω₃ (axis labels)."""
    sub = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")
    for word, sym in (("alpha", "α"), ("omega", "ω")):
        if name.startswith(word):
            return sym + name[len(word):].translate(sub)
    return name


#: the maps' colour floor, log10 sigma_min / sigma_max
_LOG_FLOOR = -6.0


def _quarter_turns(lo: float, hi: float) -> tuple[list[float], list[str]]:
    """Ticks at the multiples of π/2 in [lo, hi], labelled −π, π/2, 3π/2 ..."""
    names = {0: "0", 1: "π/2", 2: "π", 3: "3π/2", 4: "2π"}
    ks = range(math.ceil(lo / (math.pi / 2) - 1e-9), math.floor(hi / (math.pi / 2) + 1e-9) + 1)
    lab = [("−" if k < 0 else "") + names.get(abs(k), f"{abs(k)}π/2") for k in ks]
    return [k * math.pi / 2 for k in ks], lab


def invertibility_figure(maps: Sequence[dict[str, Any]]):
    """The maps side by side: log₁₀ σ_min/σ_max of the scaled matrix as colour, the
    σ_min = 0 set (the normalised determinant's zero contour) in red; each map's colour bar
    under it, the legend under the figure."""
    from matplotlib.figure import Figure  # deferred: matplotlib, only when a figure is drawn
    from matplotlib.lines import Line2D

    maps = [m for m in maps if m.get("ok")]
    size = (PORTRAIT_FIGURE[0], 3.7)
    fig = Figure(figsize=size)
    n = max(len(maps), 1)
    gs = fig.add_gridspec(2, n, height_ratios=(1.0, 0.05), left=0.62 / size[0],
                          right=1.0 - 0.2 / size[0], top=1.0 - 0.3 / size[1],
                          bottom=0.85 / size[1], hspace=0.55, wspace=0.3)
    for k, d in enumerate(maps):
        ax = fig.add_subplot(gs[0, k])
        a, b = d["coordinates"]
        x = np.asarray(d["grid"][a])
        y = np.asarray(d["grid"][b])
        smin, smax = np.asarray(d["sigma_min"]), np.asarray(d["sigma_max"])
        z = np.log10(np.maximum(smin / np.where(smax > 0, smax, 1.0), 1e-16))
        # below 1e-6 the colour saturates: the few singular cells (~1e-16) would otherwise
        # take the whole scale and leave the rest of the map one colour
        mesh = ax.pcolormesh(x, y, z, shading="nearest", cmap="viridis", rasterized=True,
                             vmin=_LOG_FLOOR, vmax=max(float(np.max(z)), _LOG_FLOOR + 1))
        cax = fig.add_subplot(gs[1, k])
        fig.colorbar(mesh, cax=cax, orientation="horizontal", extend="min",
                     label=r"$\log_{10}\,\sigma_{\min}/\sigma_{\max}$ (scaled)")
        for c in d.get("contours") or []:
            c = np.asarray(c)
            ax.plot(c[:, 0], c[:, 1], color="tab:red", lw=1.3)
        ax.set_xlabel(f"{_pretty(a)} [{d['units'][0]}]")
        ax.set_ylabel(f"{_pretty(b)} [{d['units'][1]}]")
        for arr, unit, put in ((x, d["units"][0], ax.set_xticks),
                               (y, d["units"][1], ax.set_yticks)):
            if unit == "rad":
                put(*_quarter_turns(float(arr[0]), float(arr[-1])))
        ax.set_aspect("equal")
        ax.set_title(_map_title(d), loc="left")
    if maps:
        fig.legend([Line2D([], [], color="tab:red", lw=1.3)],
                   [r"$\sigma_{\min} = 0$ (singular set)"], loc="lower right",
                   bbox_to_anchor=(1.0 - 0.2 / size[0], 0.0), frameon=False)
    return fig


def _lines_mod_pi(d: dict[str, Any]) -> float | None:
    """The largest distance [rad] of the map's singular contour from the lines a = b mod π
    (the analytic singular set of two stopped opposite rotors), or None without contours."""
    pts = [np.asarray(c) for c in d.get("contours") or [] if len(c)]
    if not pts:
        return None
    p = np.vstack(pts)
    diff = np.mod(p[:, 0] - p[:, 1] + math.pi / 2, math.pi) - math.pi / 2
    return float(np.max(np.abs(diff)) / math.sqrt(2.0))


def invertibility_body(maps: Sequence[dict[str, Any]]) -> str:
    """The page's prose and table."""
    parts = ["\nOver a grid of two tilts (the rest of the state at the scenario's start, or "
             "pinned), the colour is the smallest singular value of the decoupling matrix "
             "relative to its largest, each input's column scaled by its norm at the start "
             "(a fixed scale: it moves no zero). Red: where σ#sub[min] = 0, the zero contour of "
             "the normalised determinant."]
    rows = []
    for d in maps:
        if not d.get("ok"):
            parts.append(" " + T.text(f"A map failed: {d.get('call')}: {d.get('error')}."))
            continue
        smin, smax = np.asarray(d["sigma_min"]), np.asarray(d["sigma_max"])
        ratio = smin / np.where(smax > 0, smax, 1.0)
        rank = np.asarray(d["rank"])
        a, b = d["coordinates"]
        rows.append({"name": _map_title(d), "pts": f"{len(d['grid'][a])} × {len(d['grid'][b])}",
                     "lo": float(np.min(ratio)), "hi": float(np.max(ratio)),
                     "sing": int(np.sum(rank < d["full_rank"])),
                     "curves": len(d.get("contours") or [])})
        if d["allocator"] == "pinv":
            off = _lines_mod_pi(d)
            parts.append(
                " *Left, `J` with rotors 1 and 3 stopped* (ω₁ = ω₃ = 0): a rotor's thrust "
                "and tilt columns span a plane that does not turn with its tilt, so `J` "
                "keeps its rank while at most one rotor is stopped; with two stopped, each "
                "gives only its thrust line, and for the opposite pair the determinant is "
                "proportional to sin(α₁ − α₃) (docs/theory/invertibility.md). The map's "
                "singular curves are the lines α₁ = α₃ mod π"
                + (f" (they lie within {number(off, 2)} rad of them)" if off is not None
                   else "") + ": the two thrust lines mirror each other.")
        elif d["allocator"] == "gait":
            pts = np.asarray(d.get("singular_points") or np.zeros((0, 2)))
            curves = [np.asarray(c) for c in d.get("contours") or [] if len(c)]
            near = ""
            if curves:
                reach = max(float(np.max(np.hypot(c[:, 0] - math.pi, c[:, 1] - math.pi)))
                            for c in curves)
                near = (f"; its {len(curves)} zero curves on this map all lie within "
                        f"{number(reach, 2)} rad of (π, π)")
            a, b = d["coordinates"]
            gx, gy = np.meshgrid(np.asarray(d["grid"][a]), np.asarray(d["grid"][b]))
            far = np.hypot(gx - math.pi, gy - math.pi) > 0.5
            smin, smax = np.asarray(d["sigma_min"]), np.asarray(d["sigma_max"])
            ratio = smin / np.where(smax > 0, smax, 1.0)
            away = (f" More than 0.5 rad from (π, π) σ#sub[min]/σ#sub[max] stays at or above "
                    f"{number(float(np.min(ratio[far])), 2)} on this map." if far.any() else "")
            where = ("; grid points below full rank: " + ", ".join(
                f"({number(p[0], 3)}, {number(p[1], 3)})" for p in pts[:4])
                + (" …" if len(pts) > 4 else "")) if len(pts) else ""
            parts.append(
                " *Right, the gait's square pinned system* \\[J; C\\] (C: the alternating "
                "tilt and thrust rows the gait prescribes), the rest at the start (hover "
                "thrust, α₃ = α₄ = 0), over a quarter turn either side of α₁ = α₂ = π: it "
                "is singular where C restricted to the null space of `J` is, and that null "
                "space turns with the tilts. Its singular set is at rotors 1 and 2 flipped "
                "over" + T.text(near + where) + "." + away + " This is the map's answer, in "
                "this slice, to Shen & Tsuchiya's question of where the tilt-rotor's gait "
                "is invertible.")
    src = ""
    if rows:
        cols = [T.Column("grid", "", "pts", str),
                T.Column("min", "", "lo", T.fmt_sci(2), "smallest / largest σ"),
                T.Column("max", "", "hi", T.fmt_sci(2), "smallest / largest σ"),
                T.Column("points below full rank", "", "sing", str),
                T.Column("singular curves", "", "curves", str)]
        src, _ = T.table(cols, rows, first="map", caption="The invertibility maps.",
                         font_size="7.5pt")
    return "\n" + "".join(parts) + "\n" + src


def _maps(data: PageData) -> list[dict[str, Any]]:
    return [data.jobs[j] for j in data.params["jobs"]]


def _map_page_figure(data: PageData):
    with report_style():
        return invertibility_figure(_maps(data))


def _map_page_body(data: PageData) -> str:
    return invertibility_body(_maps(data))


# --- the drift against the ellipse's rotation angle ---------------------------------------------

_COORDS = (("alternating_tilt", "alternating tilt", "rad/s"),
           ("alternating_thrust", "alternating thrust", "rad²/s³"))


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def drift_angle_figure(d: dict[str, Any]):
    """Predicted (line) and simulated (markers) drift rate of each null-space coordinate
    against the ellipse's rotation angle; ``d`` is an ``AngleSweep.to_dict()``."""
    from matplotlib.figure import Figure  # deferred: matplotlib, only when a figure is drawn

    size = (PORTRAIT_FIGURE[0], 2.6)
    fig = Figure(figsize=size)
    axs = fig.subplots(1, 2, squeeze=False, gridspec_kw=dict(
        left=0.75 / size[0], right=1.0 - LEGEND_MARGIN / size[0], top=1.0 - 0.3 / size[1],
        bottom=0.45 / size[1], wspace=0.45))
    ang = np.asarray(d["angles_deg"], dtype=float)
    for ax, (key, name, unit) in zip(axs[0], _COORDS, strict=True):
        ax.axhline(0.0, color="0.6", lw=0.6)
        pr = np.asarray(d["predicted"][key], dtype=float)
        sm = np.asarray(d["simulated"][key], dtype=float)
        win = _window(d, key)
        # a power of ten in the unit, not matplotlib's offset text over the panel title
        big = float(np.nanmax(np.abs(np.concatenate([pr, sm])))) if len(ang) else 0.0
        p10 = math.floor(math.log10(big)) if big > 0 and math.isfinite(big) else 0
        if -2 <= p10 <= 3:
            p10 = 0
        else:
            pr, sm = pr / 10.0 ** p10, sm / 10.0 ** p10
            win = None if win is None else win / 10.0 ** p10
            unit = f"10{str(p10).translate(_SUPERSCRIPT)} {unit}"
        ax.plot(ang, pr, color="C0", label="start's orbit")
        if win is not None:
            ax.plot(ang, win, color="C2", ls="--", lw=1.0,
                    label="mid-window")
        ax.plot(ang, sm, ls="none", marker="o", ms=3.5, mfc="none", color="C1",
                label="simulated")
        ax.set(xlabel="ellipse rotation [deg]", ylabel=f"rate [{unit}]", xlim=(0, 90))
        ax.set_xticks(np.arange(0, 91, 15))
        ax.set_title(name, loc="left")
    row_legends(axs)
    return fig


def _window(d: dict[str, Any], key: str) -> np.ndarray | None:
    """The slow flow at the coordinates reached mid-way through the fitted periods, if the
    sweep gives it (the tilt's rate moves with the thrust's drift: the start's value is not
    what the slope over periods 4-30 sees)."""
    w = d.get("predicted_window")
    return None if not w or key not in w else np.asarray(w[key], dtype=float)


def drift_angle_body(d: dict[str, Any]) -> str:
    """The page's prose and table from an ``AngleSweep.to_dict()``."""
    ang = np.asarray(d["angles_deg"], dtype=float)
    pr = {k: np.asarray(d["predicted"][k], dtype=float) for k, _, _ in _COORDS}
    sm = {k: np.asarray(d["simulated"][k], dtype=float) for k, _, _ in _COORDS}
    parts = [f"\nThe ellipse of `{d.get('scenario', 'tiltrotor-ellipse')}` turned "
             f"from {number(ang[0])}° to {number(ang[-1])}° in {len(ang)} steps: the drift "
             "rate of each null-space coordinate predicted by the averaged slow flow, and "
             "simulated (the least-squares slope of the once-per-period samples)."]
    for key, name, unit in _COORDS:
        p, s = pr[key], sm[key]
        scale = max(float(np.max(np.abs(s))) if len(s) else 0.0, 1e-300)
        worst = float(np.max(np.abs(p - s))) / scale if len(s) else math.nan
        k = int(np.argmax(np.abs(s))) if len(s) else 0
        zero = ang[np.abs(p) <= 1e-3 * max(float(np.max(np.abs(p))), 1e-300)]
        parts.append(
            f" The {name} drifts fastest at {number(ang[k])}° "
            f"({number(s[k])} {unit} simulated, {number(p[k])} predicted); the prediction "
            f"at the start's orbit is within {number(100 * worst, 2)} % of the largest "
            "simulated rate at every angle" + (
                ", and vanishes at " + ", ".join(f"{number(z)}°" for z in zero)
                if len(zero) else "") + ".")
        win = _window(d, key)
        if win is not None:
            ww = float(np.max(np.abs(win - s))) / scale if len(s) else math.nan
            parts.append(f" Taken where the run is mid-way through the fitted periods, the "
                         f"slow flow is within {number(100 * ww, 2)} %.")
    cells = [("p", "predicted", pr), ("s", "simulated", sm)]
    wins = {k: _window(d, k) for k, _, _ in _COORDS}
    if all(v is not None for v in wins.values()):
        cells.insert(1, ("w", "mid-window", wins))
    rows = [{"name": f"{a:g}", **{f"{k}_{w}": float(v[k][i]) for k, _, _ in _COORDS
                                  for w, _h, v in cells}}
            for i, a in enumerate(ang)]
    sci = T.fmt_sci(2)
    cols = [T.Column(h, u, f"{k}_{w}", sci, n) for k, n, u in _COORDS
            for w, h, _v in cells]
    src, _ = T.table(cols, rows, first="angle [deg]", font_size="7pt",
                     caption="The null-space coordinates' drift rate against the ellipse's "
                             "rotation angle.")
    return "\n" + "".join(parts) + "\n" + src


def _angle_data(data: PageData) -> dict[str, Any]:
    return data.jobs[data.params["jobs"][0]]


def _angle_page_figure(data: PageData):
    d = _angle_data(data)
    if not d.get("ok"):
        return None
    with report_style():
        return drift_angle_figure(d)


def _angle_page_body(data: PageData) -> str:
    d = _angle_data(data)
    if not d.get("ok"):
        return "\n*This analysis failed.* " + T.text(f"{d['call']} raised: {d['error']}") + "\n"
    return drift_angle_body(d)


# --- the pages ---------------------------------------------------------------------------------

def _page(key: str, title: str, jobs: list[Job], figure, body, caption: str) -> Page:
    """One of this section's pages: its jobs' labels as its parameters, on the sheet of
    what comes before it."""
    return Page(key, "analysis", title, jobs=jobs, figure=figure, body=body,
                params={"jobs": [j.label for j in jobs]}, new_sheet=False, caption=caption)


@register_pages
def analysis3d_pages(cfg: ReportConfig) -> list[Page]:
    """The analysis section's 3-D pages (module docstring); every job on the report's
    engine."""
    fl = [Job(_key(sc, al), floquet_job, (("allocator", al), ("scenario", sc)), 1.5)
          for sc, al in floquet_plan(cfg.quick)]
    maps = [Job(f"map {m['scenario']} + {m['allocator']}", invertibility_job,
                tuple(sorted(m.items())), 0.5) for m in map_plan(cfg.quick)]
    # the maps first: their shorter figure fits under the planar drift page
    out = []
    if maps:
        out.append(_page("analysis-invertibility3d",
                         "Invertibility maps of the tilt-rotor and of its gait", maps,
                         _map_page_figure, _map_page_body,
                         "σ#sub[min] / σ#sub[max] of the scaled decoupling matrix (colour, "
                         "log scale) over two tilts; red: the singular set σ#sub[min] = 0. "
                         "Left: `J` of the tilt-rotor with rotors 1 and 3 stopped. Right: the "
                         "`gait`'s square pinned system \\[J; C\\], the rest of the state at "
                         "the scenario's start, over a quarter turn either side of "
                         "α₁ = α₂ = π."))
    if fl:
        out.append(_page("analysis-floquet3d", "Floquet multipliers of the tilt-rotor loops",
                         fl, _floquet_page_figure, _floquet_page_body,
                         "Floquet multipliers μ of the tilt-rotor loops, a column per path; "
                         "circles `pinv`, crosses `nullspace`; blue tracking, red null space. "
                         "Top: the complex plane with the unit circle (the tracking "
                         "multipliers all sit at the origin; where a cross is not seen it "
                         "lies under a circle). Bottom: |μ| (log scale) against arg μ; the "
                         "grey line is the unit circle, |μ| = 1."))
    if DRIFT_ANGLE_PAGE:
        job = Job("drift against the ellipse angle", drift_angle_job,
                  (("allocator", "pinv"), ("angles_deg", drift_angles(cfg.quick)),
                   ("scenario", "tiltrotor-ellipse")), 3.0)
        out.append(_page("analysis-drift-angle",
                         "State drift of the tilt-rotor against the ellipse's rotation", [job],
                         _angle_page_figure, _angle_page_body,
                         "Drift rate of the alternating tilt (left) and the alternating thrust "
                         "(right) of `tiltrotor-ellipse` + `pinv` against the ellipse's "
                         "rotation angle: predicted by the slow flow at the orbit the start "
                         "reaches (solid, \"start's orbit\") and where the run is mid-way "
                         "through periods 4-30 (dashed, \"mid-window\"), and simulated, the "
                         "slope over those periods (circles)."))
    return out
