"""``tiltalloc analyze``: the linear, saturation and drift analyses of one scenario.

Prints a readable summary and, with ``--json FILE``, writes everything as JSON with the keys
``floquet``, ``linear``, ``saturation`` and ``drift`` (the ``to_dict()`` of each result); a
3-D scenario gets the Floquet analysis alone (``floquet.period``, ``floquet.multipliers``,
``floquet.margins``).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from tiltalloc.alloc.errors import ConfigError, SimulationError
from tiltalloc.alloc.io import check_output_path, json_safe, write_text
from tiltalloc.alloc.scenario import load_scenario, resolve_scenario

from .drift import DriftAnalysis, drift_analysis
from .floquet_margins import floquet_with_margins
from .floquet_report import floquet_lines
from .frames import is_relative_equilibrium
from .invertibility import InvertibilityMap, invertibility_map
from .linear import LinearAnalysis, check_gains, linear_analysis
from .mismatch_drift import mismatch_drift, plant_mismatch
from .null_drift import null_drift
from .saturation import SaturationAnalysis, certificate_heading, saturation_analysis

__all__ = ["run_cli", "analyze", "format_summary", "section_lines", "linear_lines",
           "saturation_lines"]


def analyze(scenario, allocator: str | None = None, n_samples: int = 200, seed: int = 0,
            t_start: float = 100.0, t_end: float = 2000.0, gain_scan: bool = True,
            inv_map: dict[str, Any] | None = None,
            stage: Callable[[str], Any] | None = None) -> dict[str, Any]:
    """Run the analyses; return the result objects by name.  ``gain_scan=False``
    skips the Floquet margins' whole-input gain scan (most of the analysis's time).
    ``inv_map`` holds :func:`~.invertibility.invertibility_map`'s keyword arguments
    (``coordinates``, ``ranges``, ``points``, ``pinned``); the map is always drawn, by
    default over :func:`~.invertibility.default_coordinates`.
    ``stage(text)`` is called as each analysis starts (``tiltalloc analyze`` prints it on
    a terminal's stderr: an analysis of a Fourier path with motor lag takes minutes).

    A drift analysis whose simulation stops before ``t_start`` gives its
    :class:`~tiltalloc.alloc.errors.SimulationError` under ``"drift"`` instead of a result.
    """
    sc = resolve_scenario(scenario, allocator)
    # the map first: a bad --map is bad input, refused before the long analyses
    inv = invertibility_map(sc, **(inv_map or {}))
    say = stage or (lambda text: None)
    floquet_what = ("the Floquet analysis: the orbit, its margins"
                    + (", the whole-input gain scan (skip it: --no-gain-scan)" if gain_scan
                       else ""))
    if sc.loop.runner:  # the 3-D loop: its Floquet analysis (the others are planar)
        say(floquet_what)
        out3 = {"floquet": _floquet(sc, gain_scan), "invertibility": inv}
        say("the null-space drift: the slow flow against 30 simulated periods")
        out3["null_drift"] = _null_drift(sc)
        return out3
    check_gains(sc)
    say(floquet_what)
    out: dict[str, Any] = {"floquet": _floquet(sc, gain_scan), "invertibility": inv}
    if sc.loop.split_order:
        say("the null-space drift: the slow flow against 30 simulated periods")
        out["null_drift"] = _null_drift(sc)
    if is_relative_equilibrium(sc.reference):
        say("the linear analysis")
        out["linear"] = linear_analysis(sc)
        say(f"the saturation analysis ({n_samples} samples)")
        out["saturation"] = saturation_analysis(sc, n_samples=n_samples, seed=seed)
    else:  # the circle-only analyses say so, in one line each
        kind = sc.get("reference.kind")
        for k in ("linear", "saturation"):
            out[k] = NotApplicable(f"{k} analysis: does not apply to reference.kind={kind} "
                                   "(it linearises about the circle's relative equilibria)")
    scenario, allocator = sc, None
    say(f"the drift analysis (its check simulates {t_end:g} s)")
    try:
        out["drift"] = drift_analysis(scenario, allocator, t_start=t_start, t_end=t_end)
    except SimulationError as exc:
        out["drift"] = exc
    if plant_mismatch(sc) and is_relative_equilibrium(sc.reference):
        # the split's drift under the mismatch, at the simulated split at t_start
        dr = out["drift"]
        d0 = 0.0
        if not isinstance(dr, Exception) and dr.order == 1 and dr.simulated["delta"][0] is not None:
            d0 = float(dr.simulated["delta"][0])
        try:
            out["mismatch"] = mismatch_drift(sc, delta=d0)
        except (SimulationError, ValueError) as exc:
            out["mismatch"] = exc
    return out


def _floquet(sc, gain_scan: bool = True):
    """The Floquet analysis; bad input and a diverging loop raise (exit 2), a numerical
    failure is kept as the section's one line, as the drift analysis's is."""
    try:
        return floquet_with_margins(sc, whole_input=gain_scan)
    except ConfigError:
        raise
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
        return SimulationError(f"the Floquet analysis failed: {type(exc).__name__}: {exc}")


def _null_drift(sc):
    """The null-space drift predicted against simulated (:func:`.null_drift.null_drift`);
    a failure is the section's one line.  The scenario was checked before this runs, so a
    ConfigError here is the analysis's own limit (its refined step against the scenario's
    controller rate, a geometry it does not name), not the user's bad input."""
    try:
        return null_drift(sc)
    except ConfigError as exc:
        return SimulationError(f"the null-space drift was not computed: {exc}")
    except (SimulationError, ArithmeticError, np.linalg.LinAlgError) as exc:
        return SimulationError(f"the null-space drift failed: {type(exc).__name__}: {exc}")


def null_drift_lines(nd) -> list[str]:
    """The printed lines of the null-space drift (predicted against simulated rate)."""
    if isinstance(nd, Exception):
        return ["", "null-space drift", f"  {nd}"]
    if not nd.coordinates:
        return []
    return (["", "null-space drift (slow flow at the orbit the start reaches, against the "
                 "slope of periods 4-30 simulated)"]
            + [f"  {line}" for line in nd.lines()])


class NotApplicable(str):
    """An analysis that does not apply to the scenario, with the one-line reason."""

    def to_dict(self) -> dict[str, Any]:
        return {"applicable": False, "reason": str(self)}


def _c(z) -> str:
    z = complex(z)
    if abs(z.imag) < 2e-3 * max(1.0, abs(z)):  # a repeated root's numerical spread
        return f"{z.real:+.4g}"
    return f"{z.real:+.4g}{z.imag:+.4g}j"


def _g(x, fmt: str = ".4g") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "inf" if isinstance(x, float) and math.isinf(x) else "-"
    return format(x, fmt)


def format_summary(results: dict[str, Any]) -> str:
    """The human-readable summary ``tiltalloc analyze`` prints."""
    fl = floquet_lines(results["floquet"]) if "floquet" in results else []
    nd = results.get("null_drift")
    if nd is not None:
        fl += null_drift_lines(nd)
    inv = results.get("invertibility")
    if isinstance(inv, InvertibilityMap):
        fl += ["", "invertibility (where the allocation problem loses rank)"] + inv.lines()
    if "linear" not in results:  # the 3-D loop: the Floquet analysis alone
        return "\n".join(fl[1:])
    return "\n".join([_summary(results)] + fl)


def _summary(results: dict[str, Any]) -> str:
    lin, sat, dr = results["linear"], results["saturation"], results["drift"]
    if isinstance(lin, NotApplicable):
        out = [f"{dr.scenario} + {dr.allocator} (loop {dr.loop}, reference "
               f"{dr.reference_kind})" if not isinstance(dr, Exception) else "", "",
               "linear", f"  {lin}", "", "saturation", f"  {sat}"]
        return "\n".join(out + _drift_lines(dr) + _mismatch_lines(results.get("mismatch")))
    out = [f"{lin.scenario} + {lin.allocator} (loop {lin.loop}, order {lin.order}, "
           f"gains {', '.join(f'{g:g}' for g in lin.gains)})", "", "linear"]
    out += linear_lines(lin)
    out += ["", "saturation"] + saturation_lines(sat)
    return "\n".join(out + _drift_lines(dr) + _mismatch_lines(results.get("mismatch")))


def section_lines(result) -> list[str]:
    """The indented lines of one analysis result's section of the summary (a
    :class:`~.linear.LinearAnalysis`, :class:`~.saturation.SaturationAnalysis` or
    :class:`~.drift.DriftAnalysis`, the last without its table of numbers), without the
    section's heading; the report prints them."""
    if isinstance(result, LinearAnalysis):
        return linear_lines(result)
    if isinstance(result, SaturationAnalysis):
        return saturation_lines(result)
    if isinstance(result, DriftAnalysis):
        return _drift_lines(result, table=False)[2:]  # without the blank line and heading
    raise TypeError(f"no summary section for {type(result).__name__}")


def linear_lines(lin) -> list[str]:
    """The ``linear`` section of the summary."""
    out: list[str] = []
    p = lin.designed_poles
    pairs = sorted({(round(float(w), 3), round(float(z), 3))
                    for w, z in zip(lin.wn, lin.zeta, strict=True)})
    out.append(f"  designed poles     {', '.join(_c(z) for z in p)}   (wn/zeta "
               + ", ".join(f"{w:g}/{z:g}" for w, z in pairs) + ")")
    m = lin.margins
    gm_kind = "lower (gain-reduction)" if m["gain_margin"] < 1 else "upper"
    out.append(f"  design L(s)=k/s^n  {gm_kind} gain margin {_g(m['gain_margin'])} "
               f"(at {_g(m['phase_crossover'])} rad/s), phase margin "
               f"{_g(m['phase_margin_deg'], '.1f')} deg (at {_g(m['gain_crossover'])} rad/s), "
               f"Ms {_g(m['Ms'])}")
    st = lin.step
    out.append(f"  step of L/(1+L)    rise {_g(st['RiseTime'])} s, settling "
               f"{_g(st['SettlingTime'])} s, overshoot {_g(st['Overshoot'], '.1f')} %")
    out.append(f"  linearised loop    {len(lin.eigenvalues)} eigenvalues in the rotating frame; "
               f"designed +- i{lin.omega_ref:g} matched to {lin.cluster_error:.1e} "
               f"(cluster means; single ones {lin.pole_error:.1e} apart: the numerical "
               "splitting of a repeated, defective eigenvalue)")
    if len(lin.extra):
        out.append(f"  extra (split) mode {', '.join(_c(z) for z in lin.extra)}   "
                   f"(drift flow: {', '.join(_c(z) for z in lin.flow_modes)})")
        what = ("relative equilibrium" if lin.equilibrium_residual < 1e-9
                else "not an equilibrium: drifting")
        out.append(f"  at the orbit point drift rate {lin.flow_rate:+.4g}, "
                   f"|d xi/dt| = {lin.equilibrium_residual:.3g} ({what})")
    else:
        out.append("  extra (split) mode none: the loop has no null space")
    if lin.real is not None:
        cl = lin.closed_loop
        out.append(f"  real loop model    control.StateSpace, {cl.nstates} states; inputs "
                   f"{', '.join(cl.input_labels)}; outputs {', '.join(cl.output_labels)}")
        top = float(np.max(np.real(lin.eigenvalues)))
        if top > -1e-6:
            out.append(f"  note               the loop has a marginal mode (max Re {top:+.2g}: the "
                       "split); margins that read 1 or 0 deg are that mode's, not robustness")
        for a in lin.actuator_margins:
            if "note" in a:
                out.append(f"  at {a['input']:<15s} {a['note']}")
                continue
            win = [w for w in a.get("unstable_gains", []) if w[1] <= a["gain_margin_lower"]
                   and w[0] > 1e-6]
            again = (f" (unstable on {_g(win[-1][0], '.3g')}..{_g(win[-1][1], '.3g')}, stable "
                     "again below)" if win else "")
            out.append(f"  at {a['input']:<15s} deviation gain (du -> g du, u* kept) lower "
                       f"{_g(a['gain_margin_lower'])}"
                       f"{again} / upper {_g(a['gain_margin_upper'])}, phase margin "
                       f"{_g(a['phase_margin_deg'], '.1f')} deg, disk margin "
                       f"{_g(a['disk_margin'], '.3g')} (gain x{_g(a['disk_gain_margin'], '.3g')}"
                       f", phase {_g(a['disk_phase_margin_deg'], '.1f')} deg)")
        si, dm = lin.input_sensitivity, lin.input_disk_margin
        out.append(f"  plant input        peak sensitivity {si['peak']:.4g} at "
                   f"{si['frequency']:.3g} rad/s; MIMO disk margin {dm['disk_margin']:.3g} "
                   f"(gain x{_g(dm['disk_gain_margin'], '.3g')}, phase "
                   f"{dm['disk_phase_margin_deg']:.1f} deg, from the sensitivity)")
        rp = lin.realism
        if rp:
            k = rp["largest_stable_delay_samples"]
            ktxt = ("unstable without delay" if k == -1 else "beyond 400" if k is None
                    else f"{k} samples ({1000 * rp['largest_stable_delay_s']:.0f} ms)")
            out.append(f"  sampled (ZOH)      on the orbit: largest stable delay at "
                       f"{rp['rate_Hz']:g} Hz: {ktxt}; lowest stable rate, no delay: "
                       f"{_g(rp['lowest_stable_rate_Hz'], '.4g')} Hz (eigenvalues; from the "
                       "start: the floquet section)")
            tau = rp["motor_lag_boundary_s"]
            ttxt = ("stable for every tau up to 10 s" if tau == math.inf else
                    f"stable for tau < {tau:.4g} s")
            out.append(f"  motor lag          on the orbit: {ttxt} (first-order lag on "
                       f"{', '.join(rp['lagged_inputs'])}; eigenvalues)")
    return out


def saturation_lines(sat) -> list[str]:
    """The ``saturation`` section of the summary."""
    out: list[str] = []
    if not sat.applicable:
        out.append(f"  {sat.reason}")
    else:
        out.append(f"  model              {sat.model_description}")
        for d in sat.describing_function:
            lc = d["limit_cycles"]
            txt = ("none predicted" if not lc else "; ".join(
                f"A = {c['amplitude']:.4g} ({c['amplitude_normalised']:.3g} x level), "
                f"w = {c['frequency']:.4g} rad/s" for c in lc))
            out.append(f"  describing fn {d['channel']:>5s} {txt}")
        for c in sat.circle:
            b = c["best_sector"]
            if c["global"]["holds"]:
                txt = "holds globally, sector [0, 1]"
            elif b is None:
                txt = f"fails for every sector [k1, 1] ({c['global']['reason']})"
            else:
                txt = (f"global [0, 1] fails ({c['global']['reason']}); holds for the sector "
                       f"[{b['k1']:.3g}, 1]: local and for this channel alone (the others "
                       f"linear), while |v| <= {_g(c['valid_amplitude'])}")
            out.append(f"  circle crit. {c['channel']:>6s} {txt}")
        e = sat.ellipsoid
        if e.get("W") is not None:
            out.append(f"  model's ellipsoid  LMI {e['status']} ({e.get('solver')}), semi-axes "
                       f"{', '.join(f'{a:.3g}' for a in e['semi_axes'])}; "
                       f"|e_p| <= {e['max_position_error']:.3g} m, "
                       f"|e_v| <= {e['max_velocity_error']:.3g} m/s")
            real = e.get("realisable") or {}
            part = ("" if real.get("fraction", 1.0) >= 1 else
                    f" (its part with q > 0: realisable fraction {real['fraction']:.3g}, "
                    f"{real['n_realisable']}/{real['n_draws']} uniform draws; "
                    f"{sat.n_rejected} starts redrawn)")
            out.append(f"  its verification   {sat.n_converged}/{sat.n_samples} initial errors "
                       f"inside{part} converge in the full loop "
                       f"({100 * sat.verified_fraction:.1f} %): {e.get('claim', '')}")
            o = sat.outside_scale
            where = "inside" if e["initial_level"] <= 1 else "outside"
            out.append(f"  beyond it          along {o['n_directions']} directions convergence "
                       f"still seen up to x{o['min']:.3g} / x{o['median']:.3g} / x{o['max']:.3g} "
                       "(min / median / max) the ellipsoid;")
            div = (f"{o['n_diverged']} directions diverged beyond x{o['diverged_min']:.3g} "
                   f"(min) / x{o['diverged_median']:.3g} (median)" if o["n_diverged"]
                   else "no direction diverged")
            out.append(f"                     {div}, "
                       f"{o['n_unrealisable']} ended where the start needs a negative thrust, "
                       f"{o['n_capped']} converged up to x{o['max_scale']:g}")
            out.append(f"  scenario start     at level {e['initial_level']:.3g} of the ellipsoid "
                       f"({where})")
        else:
            out.append(f"  model's ellipsoid  {e.get('status')}")
        c = sat.certificate
        out.append(f"  certificate        {certificate_heading(c)}: {c.get('reason')}")
        cov = c.get("coverage")
        if cov:
            out.append("  split coverage     " + (cov["note"] if "note" in cov else
                       f"max |psi| sampled {cov['max_abs_psi']:.3g} of semi-axis "
                       f"{cov['psi_semi_axis']:.3g} rad; "
                       f"{100 * cov['fraction_beyond_tenth']:.0f} % of the samples beyond a "
                       "tenth of it"))
    return out


def _drift_lines(dr, table: bool = True) -> list[str]:
    """The drift section; without ``table`` the predicted-against-simulated rows are left
    out (the report typesets them from the result's numbers)."""
    out: list[str] = []
    if isinstance(dr, Exception):
        return ["", "drift", f"  {dr}"]
    slow = ("" if dr.reference_kind == "circle" else
            f", slow flow = period average over {dr.period:.4g} s")
    out += ["", f"drift (from t = {dr.t_start:g} s{slow})"]
    ref = dr.reference or {}
    if ref:
        out.append(f"  compared with      sim = {ref['method']} at dt = {ref['dt']:g} s (the "
                   f"scenario's sim.dt = {ref['run_dt']:g} s / {ref['refine']:g}, converged); "
                   f"run err: the scenario's own dt = {ref['run_dt']:g} s run against it; "
                   "rel err: the prediction against it")
    if table:
        out.append("  t [s]     q1 pred     q1 sim      q2 pred     q2 sim      run err   "
                   "rel err")
    for i, t in enumerate(dr.times if table else ()):
        errs = [v for v in (dr.rel_error["q1"][i], dr.rel_error["q2"][i]) if v is not None]
        runs = [dr.run_error[k][i] for k in ("q1", "q2")
                if dr.run_error.get(k) and dr.run_error[k][i] is not None]
        pr, sm = dr.predicted, dr.simulated
        out.append(f"  {t:7g}  {_g(pr['q1'][i], '10.2f')}  {_g(sm['q1'][i], '10.2f')}  "
                   f"{_g(pr['q2'][i], '10.2f')}  {_g(sm['q2'][i], '10.2f')}  "
                   f"{_g(max(runs) if runs else None, '.2e')}  "
                   f"{_g(max(errs) if errs else None, '.2e')}")
    if dr.order == 0:
        out.append("  drift rate         none: the tilt is prescribed, no family to drift on")
    else:
        what = "delta'" if dr.order == 1 else "delta' (a second-order flow)"
        out.append(f"  drift rate at start {what} = {dr.rate_at_start:+.4g} rad/s; "
                   f"{'drifts' if dr.drifts else 'no drift'}")
    es = dr.end_state
    out.append(f"  end state          {es['kind']}: delta = {es['delta']:+.4g} rad, "
               f"q = ({es['q1']:.6g}, {es['q2']:.6g})"
               + (f" at t = {es['time']:.5g} s" if "time" in es else ""))
    lim = getattr(dr, "limits", None) or {}
    if lim.get("end_outside") or lim.get("first_outside"):
        out.append(f"  outside the limits predicted: {lim.get('end_outside') or 'end state inside'}"
                   " at the end state"
                   + (f"; first at t = {lim['first_outside_time']:.5g} s "
                      f"({lim['first_outside']})" if lim.get("first_outside") else "")
                   + ": the loop meets a limit there instead (the drift flow knows none)")
    if dr.weights:
        out.append("  wpinv tilt weight  " + ", ".join(
            f"{w:g}: {r:.3g}" for w, r in zip(dr.weights["tilt_weight"], dr.weights["rate"],
                                                 strict=True)))
    return out


def _mismatch_lines(mm) -> list[str]:
    """One line for the rate, one for the hold verdict (``plant.*`` set)."""
    if mm is None:
        return []
    if isinstance(mm, Exception):
        return [f"  plant mismatch     {mm}"]
    keys = ", ".join(f"{k}={v}" for k, v in mm.mismatch.items())
    if not mm.applicable:
        return [f"  plant mismatch     {keys}: {mm.reason}"]
    out = []
    if mm.holds:
        out.append(f"  plant mismatch     {keys}: {mm.allocator} {mm.reason}, position error "
                   f"{mm.equilibrium['position_error']:.3g} m")
    elif not math.isfinite(mm.rate):
        out.append(f"  plant mismatch     {keys}: {mm.rate_note}")
        out.append(f"  mismatch hold      {mm.allocator} {mm.reason}")
    else:
        unit = "rad/s" if mm.order == 1 else "rad/s^2"
        ratio = mm.rate_ratio
        out.append(f"  plant mismatch     {keys}: split rate at delta = {mm.delta:+.4g} is "
                   f"{mm.rate:+.4g} {unit}, {abs(ratio - 1) * 100:.2f} % {mm.change} than "
                   f"matched ({mm.rate_matched:+.4g})"
                   + (" (exact: scalar mismatch)" if mm.exact else ""))
        out.append(f"  mismatch hold      {mm.allocator} {mm.reason}")
    return out


def _map_options(args) -> dict[str, Any]:
    """--map, --map-at, --map-points as :func:`invertibility_map`'s keywords."""
    opts: dict[str, Any] = {}
    if getattr(args, "map", None):
        opts["coordinates"] = args.map
    if getattr(args, "map_points", None) is not None:
        opts["points"] = args.map_points
    pins = {}
    for item in filter(None, (getattr(args, "map_at", None) or "").split(",")):
        k, eq, v = item.partition("=")
        try:
            val = float(v)
        except ValueError:
            val = None
        if not eq or val is None:
            raise ConfigError(f"--map-at: {item.strip()!r} is not NAME=VALUE (a number)")
        pins[k.strip()] = val
    if pins:
        opts["pinned"] = pins
    return opts


def _merge_null_drift(doc: dict[str, Any], nd) -> None:
    """``drift.coordinates``, ``drift.predicted_rate``, ``drift.simulated_rate`` (fixed
    names; the rest of the null-space drift under ``drift.null_space``), also beside
    ``floquet.drift.per_period``."""
    part = ({"null_space": {"error": str(nd)}} if isinstance(nd, Exception) else
            {k: v for k, v in nd.to_dict().items()
             if k in ("coordinates", "predicted_rate", "simulated_rate")}
            | {"null_space": nd.to_dict()})
    dr = doc.get("drift")
    if not isinstance(dr, dict) or "error" in dr:
        dr = doc["drift"] = {} if not isinstance(dr, dict) else dr
    dr.update(part)
    fd = doc.get("floquet", {}).get("drift") if isinstance(doc.get("floquet"), dict) else None
    if isinstance(fd, dict):
        fd.update({k: v for k, v in part.items() if k != "null_space"})


def _stage_printer() -> Callable[[str], None] | None:
    """On a terminal, one line on stderr as each analysis starts, with the time so far (a
    Fourier path with motor lag takes minutes, and said nothing for all of them); nothing
    into a file or a pipe, as the progress bars of compare and sweep."""
    if not (sys.stderr is not None and sys.stderr.isatty()):
        return None
    t0 = time.monotonic()

    def stage(text: str) -> None:
        print(f"analyze: {text} ... ({time.monotonic() - t0:.0f} s so far)", file=sys.stderr,
              flush=True)

    return stage


def run_cli(args) -> int:
    """Entry point of ``tiltalloc analyze`` (``args``: scenario, allocator, sets, json)."""
    path = getattr(args, "json", None)
    if path:
        check_output_path(path)
    quiet = getattr(args, "quiet", False)
    sc = load_scenario(args.scenario, list(getattr(args, "sets", []) or []))
    sc = resolve_scenario(sc, getattr(args, "allocator", None))
    results = analyze(sc, gain_scan=not getattr(args, "no_gain_scan", False),
                      inv_map=_map_options(args), stage=None if quiet else _stage_printer())
    if not quiet:
        print(format_summary(results))
    failed = isinstance(results.get("drift"), Exception)
    if path:
        mm = results.pop("mismatch", None)
        nd = results.pop("null_drift", None)
        doc = {"scenario": sc.name, "allocator": sc.allocator_name,
               "overrides": sc.overrides,
               **{k: ({"error": str(v)} if isinstance(v, Exception) else v.to_dict())
                  for k, v in results.items()}}
        if mm is not None:  # under the drift section
            doc["drift"]["mismatch"] = ({"error": str(mm)} if isinstance(mm, Exception)
                                        else mm.to_dict())
        if nd is not None:
            _merge_null_drift(doc, nd)
        write_text(path, json.dumps(json_safe(doc), indent=1, allow_nan=False) + "\n")
        if not quiet:
            print(f"\nwrote {path}")
    if failed:
        print(f"tiltalloc: the drift analysis failed: {results['drift']}", file=sys.stderr)
    return 1 if failed else 0
