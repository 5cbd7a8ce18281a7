"""Studies built from sweeps: what holds over many starts and parameters, not one.

Each study runs one sweep (:func:`tiltalloc.analysis.sweep.sweep`, so on Dask when it is large
enough) and returns a :class:`Study`: its data, ``to_dict()``, ``plot()`` and a one-sentence
``finding`` written from the numbers.  ``quick=True`` makes each small (for CI and
``tiltalloc report --quick``).

- :func:`gait_nnls_vs_clipping` -- (a) the gait loop, NNLS (``qp``) against the paper's
  clipping (``pinv`` with the ``clip`` plant), over random initial position and velocity
  offsets: fraction diverging for each, distribution of the ISE ratio, the paper's start;
- :func:`drift_vs_tilt_weight` -- (b) FL3 drift rate against the ``wpinv`` tilt weight, for
  two gain sets, beside the drift theory's rate (:func:`tiltalloc.analysis.drift.drift_rate`);
- :func:`mismatch_study` -- (c) ``nullspace`` against ``pinv`` under a grid of plant mass x
  K_F mismatch (needs the realism keys ``plant.mass``, ``plant.k_f``);
- :func:`convergence_region` -- (d) the empirical region of convergence over a grid of
  initial position errors, optionally over a certified ellipse.
"""

from __future__ import annotations

import contextlib
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tiltalloc.alloc.io import json_safe
from tiltalloc.alloc.scenario import load_scenario, resolve_scenario
from tiltalloc.alloc.simulator import simulate

from . import metrics as M
from .drift import drift_rate
from .frames import Family, from_world
from .mismatch_drift import mismatch_drift
from .roa import roa_ellipsoid
from .satmodel import saturated_model
from .sweep import sweep

__all__ = ["Study", "gait_nnls_vs_clipping", "drift_vs_tilt_weight", "mismatch_study",
           "convergence_region"]


@dataclass
class Study:
    """The outcome of one study: parameters, data (arrays by name) and the finding."""

    name: str
    title: str
    params: dict[str, Any]
    data: dict[str, Any]
    finding: str
    _plot: Any = field(default=None, repr=False)
    _figsize: tuple[float, float] = field(default=(9.0, 3.8), repr=False)

    def to_dict(self) -> dict[str, Any]:
        return json_safe({"name": self.name, "title": self.title, "params": self.params,
                          "data": self.data, "finding": self.finding})

    def plot(self, fig=None):
        """The study's figure (matplotlib)."""
        import matplotlib.pyplot as plt  # deferred: matplotlib, only when a figure is drawn

        fig = fig or plt.figure(figsize=self._figsize)
        if fig.get_layout_engine() is None:  # labels must fit (a caller's engine is kept)
            fig.set_layout_engine("constrained")
        self._plot(self, fig)
        fig.suptitle(self.title, fontsize=10)
        return fig


@contextlib.contextmanager
def _outdir(out):
    if out is not None:
        yield Path(out)
        return
    with tempfile.TemporaryDirectory(prefix="tiltalloc-study-") as d:
        yield Path(d) / "rows"


def _run(spec: dict, out, **kw):
    """Run ``spec`` and return its rows as a dict of numpy arrays (by column)."""
    with _outdir(out) as d:
        res = sweep(spec, d, resume=out is not None, **kw)
        t = res.rows()
        return {c: np.asarray(t.column(c).to_pylist(), dtype=object
                              if t.schema.field(c).type == "string" else float)
                for c in t.column_names}


def _q(x, qs=(0.05, 0.25, 0.5, 0.75, 0.95)) -> list[float]:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return [float(v) for v in np.quantile(x, qs)] if x.size else [math.nan] * len(qs)


# --- (a) gait: NNLS against clipping ------------------------------------------------------

def gait_nnls_vs_clipping(n_starts: int = 500, position_box: float = 5.0,
                          velocity_box: float = 5.0, duration: float = 10.0, seed: int = 1,
                          quick: bool = False, out=None, **engine) -> Study:
    """NNLS (``qp``) against the paper's clipping (``pinv`` + ``clip`` plant), gait loop.

    Parameters
    ----------
    n_starts : int
        Random initial states (``quick``: 60).
    position_box, velocity_box : float
        Offsets of the initial position [m] and velocity [m/s] from the paper's start,
        uniform in ``[-box, box]`` per axis.
    duration : float
        Simulated time [s]; the ISE is taken over it.
    seed : int
    quick : bool
    out : path, optional
        Keep the sweep's rows there (default a temporary directory).
    **engine
        ``scheduler``, ``workers``, ``progress`` for :func:`tiltalloc.analysis.sweep.sweep`.

    Returns
    -------
    Study
        ``data``: per start the offsets, each method's ISE, final error and verdict, the ISE
        ratio qp/pinv (where both converge); the counts and quantiles; the paper's start.
    """
    n = 60 if quick else int(n_starts)
    sets = {"plant.saturation": "clip"}
    spec = {"scenario": "gait", "allocators": ["pinv", "qp"], "duration": float(duration),
            "seed": int(seed), "samples": n, "set": sets,
            "random": {"initial.position": {"uniform": [-position_box, position_box],
                                            "offset": True},
                       "initial.velocity": {"uniform": [-velocity_box, velocity_box],
                                            "offset": True}}}
    rows = _run(spec, out, **engine)
    pinv, qp = rows["allocator"] == "pinv", rows["allocator"] == "qp"
    # rows come sorted by index: pinv and qp of one start are neighbours (same draw)
    if not np.array_equal(rows["point"][pinv], rows["point"][qp]):
        raise RuntimeError("the sweep's rows do not pair pinv and qp start by start")
    ise_p, ise_q = rows["ise"][pinv], rows["ise"][qp]
    div_p = rows["verdict"][pinv] == "diverges"
    div_q = rows["verdict"][qp] == "diverges"
    both = ~div_p & ~div_q & np.isfinite(ise_p) & np.isfinite(ise_q) & (ise_p > 0)
    ratio = np.full(n, np.nan)
    ratio[both] = ise_q[both] / ise_p[both]
    # the paper's start: no offset
    sc = load_scenario("gait").with_overrides(sets)
    paper = {}
    for name in ("pinv", "qp"):
        r = simulate(sc, name, duration=duration)
        m = M.compute_metrics(r)
        paper[name] = {"ise": M.integral_squared_error(r), "final_error": m.final_error,
                       "verdict": m.verdict}
    paper["ratio"] = paper["qp"]["ise"] / paper["pinv"]["ise"]
    qs = _q(ratio)
    data = {
        "n_starts": n,
        "position_offset": np.column_stack([rows["initial.position[0]"][pinv],
                                            rows["initial.position[1]"][pinv]]).tolist(),
        "velocity_offset": np.column_stack([rows["initial.velocity[0]"][pinv],
                                            rows["initial.velocity[1]"][pinv]]).tolist(),
        "ise_pinv": ise_p.tolist(), "ise_qp": ise_q.tolist(),
        "final_error_pinv": rows["final_error"][pinv].tolist(),
        "final_error_qp": rows["final_error"][qp].tolist(),
        "verdict_pinv": rows["verdict"][pinv].tolist(),
        "verdict_qp": rows["verdict"][qp].tolist(),
        "ratio": ratio.tolist(),
        "diverge_fraction": {"pinv": float(div_p.mean()), "qp": float(div_q.mean())},
        "diverge_count": {"pinv": int(div_p.sum()), "qp": int(div_q.sum()),
                          "pinv_only": int((div_p & ~div_q).sum()),
                          "qp_only": int((div_q & ~div_p).sum()),
                          "both": int((div_p & div_q).sum())},
        "both_converge": int(both.sum()),
        "qp_lower_fraction": float(np.mean(ratio[both] < 1.0)) if both.any() else math.nan,
        "ratio_quantiles": dict(zip(("5%", "25%", "50%", "75%", "95%"), qs, strict=True)),
        "paper_start": paper,
    }
    finding = (
        f"Over {n} random starts (position offsets within ±{position_box:g} m and velocity "
        f"offsets within ±{velocity_box:g} m/s per axis, {duration:g} s), the paper's "
        f"clipping (pinv) diverged in {div_p.mean():.1%} and NNLS (qp) in {div_q.mean():.1%}"
        f"; where both converged ({int(both.sum())} starts) the ISE ratio qp/pinv had median "
        f"{qs[2]:.2f} (5-95 %: {qs[0]:.2f}-{qs[4]:.2f}) and NNLS was lower in "
        f"{data['qp_lower_fraction']:.0%} of them, against {paper['ratio']:.2f} at the "
        "paper's start.")
    params = {"n_starts": n, "position_box": position_box, "velocity_box": velocity_box,
              "duration": duration, "seed": seed, "spec": spec}
    return Study("gait_nnls_vs_clipping", "Gait loop: NNLS (qp) against clipping (pinv), "
                 f"{n} random starts", params, data, finding, _plot_gait)


def _plot_gait(st: Study, fig) -> None:
    d = st.data
    names = ["pinv", "qp"]
    frac = [d["diverge_fraction"][k] for k in names]
    # no start diverging with either method: a bar chart of 0 % against 0 % would be an
    # empty axes; the finding says it in a sentence
    a1, a2 = fig.subplots(1, 2) if max(frac) > 0 else (fig.subplots(1, 1), None)
    r = np.asarray(d["ratio"], dtype=float)
    r = r[np.isfinite(r) & (r > 0)]
    a1.hist(np.log10(r), bins=40, color="0.5")
    a1.axvline(math.log10(d["paper_start"]["ratio"]), color="C3",
               label=f"paper's start ({d['paper_start']['ratio']:.2f})")
    a1.axvline(0.0, color="k", lw=0.8, ls=":")
    a1.set_xlabel("log10 ISE(qp) / ISE(pinv)  (< 0: NNLS better)")
    a1.set_ylabel("starts (both converge)")
    a1.legend(fontsize=7)
    if a2 is None:
        return
    a2.bar(["clipping (pinv)", "NNLS (qp)"], frac, color=["C0", "C1"])
    for i, f in enumerate(frac):
        a2.text(i, f, f"{f:.1%}", ha="center", va="bottom", fontsize=8)
    a2.set_ylabel("fraction of starts diverging")
    a2.set_ylim(0, max(0.05, 1.25 * max(frac)))


# --- (b) FL3 drift against the wpinv tilt weight ------------------------------------------

GAIN_SETS = {"(s+1)^3": [3.0, 3.0, 1.0], "(s+2)^3": [6.0, 12.0, 8.0]}


def drift_vs_tilt_weight(tilt_weights=None, gain_sets: dict[str, list[float]] | None = None,
                         duration: float = 100.0, quick: bool = False, out=None,
                         **engine) -> Study:
    """FL3 with ``wpinv``: the drift rate of the thrust split against the tilt weight.

    The simulated rate is ``split_rate`` (the slope of the split angle over the last 10 % of
    the run); beside it the drift theory's ``f(delta)`` at the run's final split.

    Parameters
    ----------
    tilt_weights : sequence of float, optional
        Weight on alpha' (default 9 values from 0.01 to 100; ``quick``: 5).
    gain_sets : dict, optional
        Name -> FL3 gains (default ``(s+1)^3`` and ``(s+2)^3``).
    duration : float
        Simulated time [s] (``quick``: 40).
    """
    if tilt_weights is None:
        tilt_weights = np.logspace(-2, 2, 5 if quick else 9)
    w = [float(x) for x in tilt_weights]
    gains = dict(gain_sets or GAIN_SETS)
    if quick:
        duration = min(duration, 40.0)
    spec = {"scenario": "fl3", "allocators": ["wpinv"], "duration": float(duration),
            "grid": {"controller.gains": list(gains.values()),
                     "allocator.weights": [[1.0, 1.0, x] for x in w]}}
    rows = _run(spec, out, **engine)
    shape = (len(gains), len(w))
    rate = rows["split_rate"].reshape(shape)
    split = rows["final_split"].reshape(shape)
    theory = np.array([[float(drift_rate("fl3", "wpinv", delta=float(split[i, j]),
                                         overrides={"allocator.weights": [1.0, 1.0, w[j]]}))
                        for j in range(len(w))] for i in range(len(gains))])
    names = list(gains)
    theta = float(load_scenario("fl3").get("vehicle.theta"))
    interior = np.abs(split) < 0.95 * theta   # the split has not reached the cone's edge
    a = np.abs(rate[0])
    k = int(np.flatnonzero(interior[0])[-1]) if interior[0].any() else 0
    trend = "grows" if a[k] > a[0] else "shrinks"
    edge = [w[j] for j in range(len(w)) if not interior[0, j]]
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.abs(theory - rate) / np.abs(rate)
    rel_max = float(np.nanmax(np.where(interior, rel, np.nan))) if interior.any() else math.nan
    gain_ratio = float(abs(split[1, 0]) / abs(split[0, 0])) if split[0, 0] else math.nan
    finding = (f"Under wpinv the FL3 split drift {trend} with the tilt weight: the rate at the "
               f"end of {duration:g} s is {a[0]:.2g} rad/s at w = {w[0]:g} and {a[k]:.2g} "
               f"rad/s at w = {w[k]:g} (gains {names[0]})"
               + (f", and from w = {edge[0]:g} the split reaches the cone's edge "
                  f"(|split| = theta, one propeller carrying all) within the run"
                  if edge else "")
               + f"; gains {names[1]} leave {gain_ratio:.2g} times the split at w = {w[0]:g}"
               f", and the drift theory's f(split) matches the simulated rate within "
               f"{rel_max:.0%} wherever the split is inside the cone.")
    data = {"tilt_weight": w, "gain_sets": gains, "split_rate": rate.tolist(),
            "final_split": split.tolist(), "theory_rate": theory.tolist(),
            "interior": interior.tolist(), "theta": theta}
    return Study("drift_vs_tilt_weight", f"FL3 + wpinv: drift rate against the tilt weight "
                 f"({duration:g} s)", {"duration": duration, "spec": spec}, data, finding,
                 _plot_drift)


def _plot_drift(st: Study, fig) -> None:
    d = st.data
    a1, a2 = fig.subplots(1, 2)
    w = d["tilt_weight"]
    for k, name in enumerate(d["gain_sets"]):
        ok = np.asarray(d["interior"][k])
        r = np.abs(np.asarray(d["split_rate"][k]))
        a1.loglog(np.asarray(w)[ok], r[ok], "o-", color=f"C{k}", label=f"simulated, {name}")
        a1.loglog(np.asarray(w)[ok], np.abs(np.asarray(d["theory_rate"][k]))[ok], "x:",
                  color=f"C{k}", label=f"theory f(split_end), {name}")
        a2.semilogx(w, d["final_split"][k], "o-", color=f"C{k}", label=name)
    a2.axhline(d["theta"], color="k", lw=0.8, ls=":")
    a2.axhline(-d["theta"], color="k", lw=0.8, ls=":")
    a1.set_xlabel("wpinv weight on alpha'")
    a1.set_ylabel("|split rate| at the end [rad/s] (split inside the cone)")
    a2.set_xlabel("wpinv weight on alpha'")
    a2.set_ylabel("split angle at the end [rad]")
    a1.legend(fontsize=7)
    a2.legend(fontsize=7)


# --- (c) model mismatch -------------------------------------------------------------------

def mismatch_study(mass_factors=None, kf_factors=None, duration: float = 100.0,
                   allocators=("pinv", "nullspace"), quick: bool = False, out=None,
                   **engine) -> Study:
    """``nullspace`` against ``pinv`` when the plant's mass and K_F differ from the model's.

    The plant's mass and K_F are the realism keys ``plant.mass`` and ``plant.k_f``.
    """
    if mass_factors is None:
        mass_factors = [0.8, 0.9, 1.0, 1.1, 1.2] if not quick else [0.8, 1.0, 1.2]
    if kf_factors is None:
        kf_factors = [0.8, 0.9, 1.0, 1.1, 1.2] if not quick else [0.8, 1.0, 1.2]
    if quick:
        duration = min(duration, 30.0)
    sc = load_scenario("fl3")
    m0, k0 = float(sc.get("vehicle.mass")), float(sc.get("vehicle.k_f"))
    spec = {"scenario": "fl3", "allocators": list(allocators), "duration": float(duration),
            "grid": {"plant.mass": [m0 * f for f in mass_factors],
                     "plant.k_f": [[k0 * f, k0 * f] for f in kf_factors]}}
    rows = _run(spec, out, **engine)
    shape = (len(mass_factors), len(kf_factors))
    data: dict[str, Any] = {"mass_factor": list(mass_factors), "kf_factor": list(kf_factors)}
    parts = []
    for name in allocators:
        sel = rows["allocator"] == name
        fe = rows["final_error"][sel].reshape(shape)
        fs = rows["final_split"][sel].reshape(shape)
        data[name] = {"final_error": fe.tolist(), "final_split": fs.tolist(),
                      "verdict": rows["verdict"][sel].reshape(shape).tolist()}
        tracks = int(np.sum(rows["verdict"][sel] == "tracks"))
        parts.append(f"{name} tracks in {tracks} of {fe.size} cells (worst final error "
                     f"{np.nanmax(fe):.2g} m)")
        if "split_rate" in rows:
            parts.append(_predicted_beside(data[name], name, rows["split_rate"][sel]
                                           .reshape(shape), fs, spec["grid"]))
    finding = (f"Under plant mass x {mass_factors[0]:g}-{mass_factors[-1]:g} and K_F x "
               f"{kf_factors[0]:g}-{kf_factors[-1]:g} of the model's ({duration:g} s): "
               + "; ".join(parts) + ".")
    return Study("mismatch", "FL3: pinv against nullspace under mass x K_F mismatch",
                 {"duration": duration, "spec": spec}, data, finding, _plot_mismatch)


def _predicted_beside(d: dict, name: str, rate, split, grid) -> str:
    """The slow-manifold prediction (tiltalloc.analysis.mismatch_drift) beside the simulated
    split rate of each cell, at the cell's final split; one sentence for the finding."""
    pred = np.full(rate.shape, np.nan)
    holds = np.zeros(rate.shape, dtype=bool)
    for i, m in enumerate(grid["plant.mass"]):
        for j, kf in enumerate(grid["plant.k_f"]):
            if not (math.isfinite(split[i, j]) and abs(split[i, j]) < 0.5):
                continue
            md = mismatch_drift("fl3", name, {"plant.mass": m, "plant.k_f": kf},
                                delta=float(split[i, j]), n_curve=0, matched=False)
            pred[i, j], holds[i, j] = md.rate, md.holds
    d.update(split_rate=rate.tolist(), predicted_rate=pred.tolist(),
             predicted_holds=holds.tolist())
    if np.all(holds):
        held = np.abs(rate) < 1e-6
        return (f"{name}: predicted to hold the split in every cell, the runs hold it "
                f"(|split rate| < 1e-6 rad/s) in {int(np.sum(held))}")
    ok = np.isfinite(pred) & (rate != 0)
    if not np.any(ok):
        return f"{name}: no predicted rate"
    err = np.abs(pred[ok] / rate[ok] - 1.0)
    return (f"{name}'s split rate at the end, predicted from the slow manifold at the run's "
            f"final split: within {100 * np.max(err):.2g} % of the simulated one (fit over the "
            f"last 10 % of the run) in {int(np.sum(ok))} cells, from "
            f"{np.nanmin(pred):.3g} to {np.nanmax(pred):.3g} rad/s")


def _plot_mismatch(st: Study, fig) -> None:
    d = st.data
    names = [k for k in d if k not in ("mass_factor", "kf_factor")]
    axes = fig.subplots(1, len(names), squeeze=False)[0]
    # the study is about the split's drift: colour by its rate (the final error is in the
    # finding); one colour scale for both panels, floored where a split is held exactly
    rate = all("split_rate" in d[n] for n in names)
    key, label, floor = (("split_rate", "log10 |split rate| [rad/s]", 1e-12) if rate else
                         ("final_error", "log10 final error [m]", 1e-300))
    maps = {n: np.log10(np.maximum(np.abs(np.asarray(d[n][key], dtype=float)), floor))
            for n in names}
    lo = min(float(np.nanmin(v)) for v in maps.values())
    hi = max(float(np.nanmax(v)) for v in maps.values())
    for ax, name in zip(axes, names, strict=True):
        fe = maps[name]
        im = ax.imshow(fe, origin="lower", aspect="auto", cmap="viridis", vmin=lo,
                       vmax=max(hi, lo + 1e-9))
        for i, row in enumerate(d[name]["verdict"]):
            for j, v in enumerate(row):
                # dark text on the map's light (yellow) end, white on its dark end
                r, g, b, _ = im.cmap(im.norm(fe[i, j]))
                dark = 0.299 * r + 0.587 * g + 0.114 * b > 0.5
                ax.text(j, i, v, ha="center", va="center", fontsize=5.5,
                        color="k" if dark else "w")
        ax.set_xticks(range(len(d["kf_factor"])), [f"{v:g}" for v in d["kf_factor"]])
        ax.set_yticks(range(len(d["mass_factor"])), [f"{v:g}" for v in d["mass_factor"]])
        ax.set_xlabel("plant K_F / model")
        ax.set_ylabel("plant mass / model")
        ax.set_title(name)
        fig.colorbar(im, ax=ax, label=label)


#: colour of the certified region over the error map: apart from viridis at both ends
_REGION = "#e377c2"


# --- (d) region of convergence ------------------------------------------------------------

def convergence_region(scenario: str = "gait", allocator: str = "pinv", extent: float = 50.0,
                       num: int = 21, duration: float = 30.0, tol: float = 1e-2,
                       ellipse=None, quick: bool = False, out=None, **engine) -> Study:
    """Empirical region of convergence over a grid of initial position errors.

    A start converges when its run ends with a position error below ``tol`` and a verdict
    other than ``diverges``.

    Parameters
    ----------
    scenario, allocator : str
    extent : float
        The grid spans initial position offsets ``[-extent, extent]`` m on each axis.
    num : int
        Points per axis (``quick``: 9).
    duration : float
        Simulated time [s] (``quick``: at most 20).
    tol : float
        Final error [m] under which a start counts as converged.
    ellipse : array (2, 2) or "certificate", optional
        A region ``{e : e' W^-1 e <= 1}`` of initial position offsets to draw over the grid;
        ``"certificate"`` draws the LMI region of the scenario's exact saturated model
        (:func:`tiltalloc.analysis.roa.roa_ellipsoid`, the gait loop's ``certified`` region): the
        grid starts (their velocity is the scenario's) that the ellipsoid contains, with
        the count of those that converge.  A loop with no exact model draws none and
        says so.
    """
    n = 9 if quick else int(num)
    if quick:
        duration = min(duration, 20.0)
    spec = {"scenario": scenario, "allocators": [allocator], "duration": float(duration),
            "grid": {"initial.position": [[x, y] for x in np.linspace(-extent, extent, n)
                                          for y in np.linspace(-extent, extent, n)]}}
    rows = _run(spec, out, **engine)
    fe = rows["final_error"].reshape(n, n)
    conv = (fe < tol) & (rows["verdict"].reshape(n, n) != "diverges")
    xs = np.linspace(-extent, extent, n)
    # the largest square |dx|, |dy| <= r whose grid points all converge
    r_ok, n_ok = 0.0, 0
    for r in sorted({abs(v) for v in xs}):
        inside = (np.abs(xs)[:, None] <= r + 1e-12) & (np.abs(xs)[None, :] <= r + 1e-12)
        if conv[inside].all():
            r_ok, n_ok = r, int(inside.sum())
        else:
            break
    W = None
    level = None
    cert_note = ""
    if isinstance(ellipse, str):
        level, cert_note = _certified_level(scenario, allocator, xs, extent)
    elif ellipse is not None:
        W = np.asarray(ellipse, dtype=float).tolist()
    finding = (f"{scenario} + {allocator}: {int(conv.sum())} of {conv.size} initial position "
               f"offsets on a {n} x {n} grid over ±{extent:g} m converge within {duration:g} s "
               f"(final error < {tol:g} m); the {n_ok} grid points with |dx|, |dy| <= "
               f"{r_ok:g} m all do (grid points only: the offsets between them were not "
               "run).")
    if level is not None:
        inside = np.asarray(level["value"]) <= 1.0
        cert_note += (f"; {int(inside.sum())} grid starts lie inside it and "
                      f"{int((inside & conv).sum())} of them converge")
        if (inside & ~conv).any():
            cert_note += " -- the region is refuted by this grid"
    if cert_note:
        finding += f" The certified region{cert_note}."
    data = {"x": xs.tolist(), "y": xs.tolist(), "converged": conv.tolist(),
            "final_error": fe.tolist(), "verdict": rows["verdict"].reshape(n, n).tolist(),
            "inner_square": r_ok, "inner_square_points": n_ok, "ellipse": W,
            "certified": level}
    return Study("convergence_region", f"{scenario} + {allocator}: empirical region of "
                 "convergence", {"duration": duration, "tol": tol, "spec": spec}, data,
                 finding, _plot_roc, (5.6, 4.6))


def _certified_level(scenario: str, allocator: str, xs: np.ndarray, extent: float
                     ) -> tuple[dict[str, Any] | None, str]:
    """``x' W^-1 x`` of the LMI region over the grid's plane of initial positions (the
    other coordinates at the scenario's initial values), on a fine grid for the contour."""
    sc = resolve_scenario(scenario, allocator)
    model, why = saturated_model(sc)
    if model is None or not model.exact:
        return None, (f" is not drawn: {why}" if model is None else
                      " is not drawn: this loop has no exact saturated model (its regions are "
                      "verified on the analysis pages, not certified)")
    ell = roa_ellipsoid(model)
    if ell.get("W") is None:
        return None, f" is not drawn: the LMI found none ({ell.get('status')})"
    Winv = np.linalg.inv(np.asarray(ell["W"], dtype=float))
    fam = Family.of(sc)
    loop = sc.loop
    s0 = sc.initial_state()
    ix = loop.index

    def value(px: float, py: float) -> float:
        s = s0.copy()
        s[ix["x"]], s[ix["y"]] = px, py
        x = from_world(loop, fam, s, 0.0)[:Winv.shape[0]]
        return float(x @ Winv @ x)

    fine = np.linspace(-extent, extent, 61)
    grid_v = [[value(a, b) for b in xs] for a in xs]
    fine_v = [[value(a, b) for b in fine] for a in fine]
    return ({"value": grid_v, "fine": fine.tolist(), "fine_value": fine_v},
            " (the LMI ellipsoid of the exact saturated model, sliced at the scenario's "
            "initial velocity) is the pink contour")


def _plot_roc(st: Study, fig) -> None:
    d = st.data
    ax = fig.subplots(1, 1)
    x, y = np.asarray(d["x"]), np.asarray(d["y"])
    fe = np.log10(np.maximum(np.asarray(d["final_error"], dtype=float), 1e-300))
    im = ax.pcolormesh(x, y, fe.T, shading="nearest", cmap="viridis")
    conv = np.asarray(d["converged"])
    X, Y = np.meshgrid(x, y, indexing="ij")
    ax.plot(X[~conv], Y[~conv], "x", color="C3", ms=4, label="does not converge")
    if d.get("ellipse") is not None:
        W = np.asarray(d["ellipse"], dtype=float)
        t = np.linspace(0, 2 * np.pi, 200)
        L = np.linalg.cholesky(W)
        e = L @ np.vstack([np.cos(t), np.sin(t)])
        ax.plot(e[0], e[1], "-", color=_REGION, lw=1.5, label="certified ellipse")
    lev = d.get("certified")
    if lev is not None:
        f = np.asarray(lev["fine"])
        ax.contour(f, f, np.asarray(lev["fine_value"]).T, levels=[1.0], colors=_REGION,
                   linewidths=1.5)
        ax.plot([], [], "-", color=_REGION, lw=1.5, label="certified region (LMI)")
    ax.set_aspect("equal")
    ax.set_xlabel("initial x offset [m]")
    ax.set_ylabel("initial y offset [m]")
    ax.legend(fontsize=7, loc="upper right")
    fig.colorbar(im, ax=ax, label="log10 final error [m]")
