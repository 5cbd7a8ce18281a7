"""``tiltalloc analyze``: the linear, saturation and drift analyses of one scenario.

Prints a readable summary and, with ``--json FILE``, writes everything as JSON with the keys
``linear``, ``saturation`` and ``drift`` (the ``to_dict()`` of each result).
"""

from __future__ import annotations

import json
import math
import sys
from typing import Any

from tiltalloc.alloc.errors import SimulationError
from tiltalloc.alloc.io import check_output_path, json_safe, write_text
from tiltalloc.alloc.scenario import load_scenario

from .drift import drift_analysis, resolve_scenario
from .linear import linear_analysis
from .saturation import saturation_analysis

__all__ = ["run_cli", "analyze", "format_summary"]


def analyze(scenario, allocator: str | None = None, n_samples: int = 200, seed: int = 0,
            t_start: float = 100.0, t_end: float = 2000.0) -> dict[str, Any]:
    """Run the three analyses; return the result objects by name.

    A drift analysis whose simulation stops before ``t_start`` gives its
    :class:`~alloc.errors.SimulationError` under ``"drift"`` instead of a result.
    """
    out: dict[str, Any] = {
        "linear": linear_analysis(scenario, allocator),
        "saturation": saturation_analysis(scenario, allocator, n_samples=n_samples,
                                          seed=seed)}
    try:
        out["drift"] = drift_analysis(scenario, allocator, t_start=t_start, t_end=t_end)
    except SimulationError as exc:
        out["drift"] = exc
    return out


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
    lin, sat, dr = results["linear"], results["saturation"], results["drift"]
    out = [f"{lin.scenario} + {lin.allocator} (loop {lin.loop}, order {lin.order}, "
           f"gains {', '.join(f'{g:g}' for g in lin.gains)})", "", "linear"]
    p = lin.designed_poles
    pairs = sorted({(round(float(w), 3), round(float(z), 3))
                    for w, z in zip(lin.wn, lin.zeta, strict=True)})
    out.append(f"  designed poles     {', '.join(_c(z) for z in p)}   (wn/zeta "
               + ", ".join(f"{w:g}/{z:g}" for w, z in pairs) + ")")
    m = lin.margins
    out.append(f"  loop L(s)          gain margin {_g(m['gain_margin'])} "
               f"(at {_g(m['phase_crossover'])} rad/s), phase margin "
               f"{_g(m['phase_margin_deg'], '.1f')} deg (at {_g(m['gain_crossover'])} rad/s), "
               f"Ms {_g(m['Ms'])}")
    st = lin.step
    out.append(f"  step of L/(1+L)    rise {_g(st['RiseTime'])} s, settling "
               f"{_g(st['SettlingTime'])} s, overshoot {_g(st['Overshoot'], '.1f')} %")
    out.append(f"  linearised loop    {len(lin.eigenvalues)} eigenvalues in the rotating frame; "
               f"designed +- i{lin.omega_ref:g} matched to {lin.cluster_error:.1e} "
               f"(cluster means), {lin.pole_error:.1e} (each)")
    if len(lin.extra):
        out.append(f"  extra (split) mode {', '.join(_c(z) for z in lin.extra)}   "
                   f"(drift flow: {', '.join(_c(z) for z in lin.flow_modes)})")
        what = ("relative equilibrium" if lin.equilibrium_residual < 1e-9
                else "not an equilibrium: drifting")
        out.append(f"  at the orbit point drift rate {lin.flow_rate:+.4g}, "
                   f"|d xi/dt| = {lin.equilibrium_residual:.3g} ({what})")
    else:
        out.append("  extra (split) mode none: the loop has no null space")
    out += ["", "saturation"]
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
                txt = (f"global [0, 1] fails ({c['global']['reason']}); holds on "
                       f"[{b['k1']:.3g}, 1], i.e. up to |v| = {_g(c['valid_amplitude'])}")
            out.append(f"  circle crit. {c['channel']:>6s} {txt}")
        e = sat.ellipsoid
        if e.get("W") is not None:
            out.append(f"  ROA ellipsoid      LMI {e['status']} ({e.get('solver')}), semi-axes "
                       f"{', '.join(f'{a:.3g}' for a in e['semi_axes'])}; "
                       f"|e_p| <= {e['max_position_error']:.3g} m, "
                       f"|e_v| <= {e['max_velocity_error']:.3g} m/s")
            out.append(f"  verification       {sat.n_converged}/{sat.n_samples} initial errors "
                       f"inside converge in the full loop ({100 * sat.verified_fraction:.1f} %)")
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
            out.append(f"  ROA ellipsoid      {e.get('status')}")
    if isinstance(dr, Exception):
        out += ["", "drift", f"  {dr}"]
        return "\n".join(out)
    out += ["", f"drift (from t = {dr.t_start:g} s)"]
    out.append("  t [s]     q1 pred     q1 sim      q2 pred     q2 sim      rel err")
    for i, t in enumerate(dr.times):
        errs = [v for v in (dr.rel_error["q1"][i], dr.rel_error["q2"][i]) if v is not None]
        pr, sm = dr.predicted, dr.simulated
        out.append(f"  {t:7g}  {_g(pr['q1'][i], '10.2f')}  {_g(sm['q1'][i], '10.2f')}  "
                   f"{_g(pr['q2'][i], '10.2f')}  {_g(sm['q2'][i], '10.2f')}  "
                   f"{_g(max(errs) if errs else None, '.2e')}")
    unit = "rad/s" if dr.order == 1 else "rad/s (delta')"
    out.append(f"  drift rate at start {dr.rate_at_start:+.4g} {unit}; "
               f"{'drifts' if dr.drifts else 'no drift'}")
    es = dr.end_state
    out.append(f"  end state          {es['kind']}: delta = {es['delta']:+.4g} rad, "
               f"q = ({es['q1']:.6g}, {es['q2']:.6g})"
               + (f" at t = {es['time']:.5g} s" if "time" in es else ""))
    if dr.weights:
        out.append("  wpinv tilt weight  " + ", ".join(
            f"{w:g}: {r:.3g}" for w, r in zip(dr.weights["tilt_weight"], dr.weights["rate"],
                                                 strict=True)))
    return "\n".join(out)


def run_cli(args) -> int:
    """Entry point of ``tiltalloc analyze`` (``args``: scenario, allocator, sets, json)."""
    path = getattr(args, "json", None)
    if path:
        check_output_path(path)
    quiet = getattr(args, "quiet", False)
    sc = load_scenario(args.scenario, list(getattr(args, "sets", []) or []))
    sc = resolve_scenario(sc, getattr(args, "allocator", None))
    results = analyze(sc)
    if not quiet:
        print(format_summary(results))
    failed = isinstance(results["drift"], Exception)
    if path:
        doc = {"scenario": sc.name, "allocator": sc.allocator_name,
               "overrides": sc.overrides,
               **{k: ({"error": str(v)} if isinstance(v, Exception) else v.to_dict())
                  for k, v in results.items()}}
        write_text(path, json.dumps(json_safe(doc), indent=1, allow_nan=False) + "\n")
        if not quiet:
            print(f"\nwrote {path}")
    if failed:
        print(f"tiltalloc: the drift analysis failed: {results['drift']}", file=sys.stderr)
    return 1 if failed else 0
