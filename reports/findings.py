"""Findings: sentences generated from the measured numbers of the report's runs.

Every sentence is an f-string over :class:`tiltalloc.analysis.metrics.RunMetrics` values, and its
wording (drifts / holds, diverges / keeps tracking, ...) is chosen by comparing those
numbers with the thresholds of :mod:`tiltalloc.analysis.metrics`.  Nothing here is a typed-in
conclusion: with other numbers the same code says other things, and a sentence whose
runs failed is left out.
"""

from __future__ import annotations

import math
from typing import Any

from tiltalloc.alloc.scenario import load_scenario
from tiltalloc.analysis import metrics as M
from tiltalloc.analysis.verify import certificate_heading

__all__ = ["findings", "symbols"]

import re as _re

_WORDS = [("omega1^2 and omega2^2", "ω₁² and ω₂²"),
          ("|q1 - q2|/(q1 + q2)", "|ω₁² − ω₂²|/(ω₁² + ω₂²)"), ("omega^2", "ω²"),
          ("min omega", "min ω"), ("(omega stops at 0)", "(ω stops at 0)"),
          ("+-", "±"), ("delta'", "δ̇"), ("s^n", "sⁿ"), ("|.|", "|·|")]
_SUP = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


#: the analyses' plain-text names, in quoted reasons (whole words only)
_NAMES = [(r"\bomega_min\b", "ωₘᵢₙ"), (r"\bomega_max\b", "ωₘₐₓ"),
          (r"\bomega([12])\b", lambda m: "ω" + "₁₂"[int(m.group(1)) - 1]),
          (r"\bomega\b", "ω"), (r"\bpsi\b", "ψ"), (r"\bdelta\b", "δ"), (r"\btheta\b", "θ"),
          (r" >= ", " ≥ "), (r" <= ", " ≤ ")]


def symbols(s: str) -> str:
    """A sentence with real symbols: ω₁², ±θ, and 2.2×10⁻⁷ for the e-notation of %g."""
    for a, b in _WORDS:
        s = s.replace(a, b)
    for a, b in _NAMES:
        s = _re.sub(a, b, s)
    def power(m) -> str:
        exp = ("-" if m.group(2) == "-" else "") + m.group(3)
        return f"{m.group(1)}×10{exp.translate(_SUP)}"

    s = _re.sub(r"\^(-?\d+)", lambda m: m.group(1).translate(_SUP), s)  # (s+1)^3: (s+1)³
    return _re.sub(r"(\d(?:\.\d+)?)e([-+]?)0*(\d+)", power, s)


def _row(rows: list[M.RunMetrics], name: str) -> M.RunMetrics | None:
    for r in rows:
        if r.allocator == name and not r.error:
            return r
    return None


def _ratio(m: M.RunMetrics) -> float:
    s = m.final_q1 + m.final_q2
    return abs(m.final_q1 - m.final_q2) / s if s > 0 else math.nan


def _limit(m: M.RunMetrics) -> str:
    if m.first_limit_time is None:
        return "never reached a limit"
    return (f"reached a limit first at t = {m.first_limit_time:.4g} s and spent "
            f"{m.time_at_limit:.4g} s there")


def _held(m: M.RunMetrics) -> bool:
    return abs(m.final_split) <= M.DRIFT_ANGLE


def _fl3(rows: list[M.RunMetrics], T: float, theta: float) -> list[str]:
    out = []
    p = _row(rows, "pinv")
    if p is not None:
        drifted = not _held(p)
        out.append(
            f"FL3 with the paper's pinv over {T:g} s: the position error ends at "
            f"{p.final_error:.2g} m (RMS {p.rms_error:.2g} m after {p.tail_start:g} s), while "
            f"omega1^2 and omega2^2 end at {p.final_q1:.0f} and {p.final_q2:.0f} "
            f"(|q1 - q2|/(q1 + q2) = {_ratio(p):.3f}) and the split angle at "
            f"{p.final_split:+.3f} rad of the admissible +-{theta:.3f} rad: "
            + ("the inputs drifted while the tracking stayed exact (state drift)."
               if drifted else
               f"the split stayed within {M.DRIFT_ANGLE:g} rad, no drift at this duration.")
            + f" Verdict: {p.verdict}.")
    for name in ("nullspace", "gait"):
        m = _row(rows, name)
        if m is None:
            continue
        cmp = ""
        if p is not None and abs(p.final_split) > 0:
            cmp = f" against pinv's {p.final_split:+.3f} rad"
        out.append(
            f"FL3 with {name}: split angle {m.final_split:+.2g} rad{cmp} and omega^2 ending at "
            f"{m.final_q1:.0f} / {m.final_q2:.0f}, final error {m.final_error:.2g} m; it "
            + ("holds the split" if _held(m) else "does not hold the split")
            + f" ({m.fallbacks} fallback allocations). Verdict: {m.verdict}.")
    q = _row(rows, "qp")
    if q is not None:
        same = (p is not None and abs(q.final_split - p.final_split) < 0.02
                and q.time_at_limit < M.SATURATE_FRACTION * q.duration)
        out.append(
            f"FL3 with qp {_limit(q)}; its split ends at {q.final_split:+.3f} rad"
            + ((f", within 0.02 rad of pinv's {p.final_split:+.3f} rad: with its bounds "
                f"inactive for all but {q.time_at_limit:.3g} s, the bounded least-squares "
                "solution follows the minimum-norm one and drifts the same way") if same else
               (f", pinv's at {p.final_split:+.3f} rad" if p is not None else ""))
            + f". Verdict: {q.verdict}.")
    return out


def _gait(rows: list[M.RunMetrics], T: float) -> list[str]:
    out = []
    for m in rows:
        if m.error:
            continue
        out.append(
            f"Gait plan with {m.allocator} over {T:g} s: final error {m.final_error:.2g} m, "
            f"omega^2 ending at {m.final_q1:.0f} / {m.final_q2:.0f} "
            f"(|q1 - q2|/(q1 + q2) = {_ratio(m):.3g}); a propeller {_limit(m)} "
            f"(min omega {m.min_omega:.3g} rad/s). Verdict: {m.verdict}.")
    return out


def _fl4(rows: list[M.RunMetrics], T: float) -> list[str]:
    out = []
    p = _row(rows, "pinv")
    c = _row(rows, "pinv, clamp")
    if p is not None:
        s = (f"FL4 with pinv over {T:g} s and clipped thrust: a propeller {_limit(p)}; "
             f"the error ends at {p.final_error:.3g} m (smallest after the transient "
             f"{p.min_tail_error:.2g} m, min omega {p.min_omega:.3g} rad/s)")
        if p.verdict == "diverges":
            s += (": the loop loses the circle once the propeller crosses zero, because under "
                  "clip the controller integrates and uses an ω below zero that the plant does "
                  "not turn at (a controller–plant mismatch), not because of the drift alone")
        s += f". Verdict: {p.verdict}."
        out.append(s)
    if c is not None:
        out.append(
            f"The same run with the clamped integrator (omega stops at 0): the error ends at "
            f"{c.final_error:.2g} m and a propeller {_limit(c)}. Verdict: {c.verdict}"
            + (f" (pinv with clipping: {p.verdict})." if p is not None else "."))
    rest = [m for m in rows if m.allocator not in ("pinv", "pinv, clamp") and not m.error]
    if rest:
        out.append(f"FL4 over {T:g} s, the other allocators: " + "; ".join(
            f"{m.allocator} {m.verdict} (final error {m.final_error:.2g} m, split "
            f"{m.final_split:+.2g} rad"
            + (f", stopped at t = {m.stop_time:.4g} s: {m.status}" if m.status != "ok"
               else "") + ")" for m in rest) + ".")
    return out


def _num(d: dict, key: str) -> float | None:
    v = d.get(key)
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
        return float(v)
    return None


def _analysis_sentences(analyses: dict[str, Any]) -> list[str]:
    ok = [t for t, d in analyses.items() if d is not None]
    bad = [t for t, d in analyses.items() if d is None]
    out = [f"Analysis pages: {len(ok)} of {len(analyses)} analyses ran"
           + (f"; failed (see their pages): {'; '.join(bad)}" if bad else "") + "."]
    for title, d in analyses.items():
        if not isinstance(d, dict):
            continue
        who = f"{d.get('scenario', '?')} + {d.get('allocator', '?')}"
        pole, flow = _num(d, "cluster_error"), _num(d, "flow_rate")
        rel, rate = _num(d, "max_rel_error"), _num(d, "rate_at_start")
        if pole is not None:
            real = d.get("real_loop") if isinstance(d.get("real_loop"), dict) else {}
            ms = _num(real, "input_sensitivity_peak")
            out.append(f"Linear analysis of {who}: the linearised loop's error poles match the "
                       f"designed ones to {pole:.2g} (cluster means: a repeated, defective "
                       "eigenvalue splits numerically)"
                       + (f"; the drift rate f(δ) at the orbit point is {flow:.2g} rad/s "
                          "(a rate, not an eigenvalue)" if flow is not None else "")
                       + (f"; real loop: peak sensitivity {ms:.3g} at the plant input"
                          if ms is not None else "") + ".")
        elif rel is not None:
            drifts = d.get("drifts")
            ref = d.get("reference") if isinstance(d.get("reference"), dict) else {}
            against = (f"a converged simulation's (ode3 at dt = {ref['dt']:g} s, a "
                       f"{ref['refine']:g}th of the scenario's step)" if ref.get("dt")
                       else "the simulated ones")
            out.append(f"Drift analysis of {who} over {d.get('t_start', 0):g}-"
                       f"{d.get('t_end', 0):g} s: the predicted omega^2 stay within "
                       f"{100 * rel:.2g} % of {against}"
                       + (f", drift rate at the start {rate:.2g}" if rate is not None else "")
                       + ({True: "; the theory says the split drifts",
                           False: "; the theory says the split holds"}.get(drifts, ""))
                       + ".")
        elif _num(d, "n_samples") is not None and _num(d, "n_converged") is not None:
            if d.get("applicable") is False:
                out.append(f"Saturation analysis of {who}: not applicable ({d.get('reason')}).")
                continue
            n, c = int(d["n_samples"]), int(d["n_converged"])
            cert = d.get("certificate") if isinstance(d.get("certificate"), dict) else {}
            head = certificate_heading({"status": d.get("status", "none"), **cert})
            real = (d.get("ellipsoid") or {}).get("realisable") or {}
            part = (f" (drawn in its part with q > 0, {100 * real['fraction']:.0f} % of it)"
                    if real.get("fraction") is not None and real["fraction"] < 1 else "")
            out.append(f"Saturation analysis of {who}: certificate {head}"
                       f" — {d.get('reason', '')}; {c} of {n} sampled starts of the model's "
                       f"ellipsoid{part} converged in the full loop.")
        else:
            nums = {k: _num(d, k) for k in d}
            keys = [k for k, v in nums.items() if v is not None][:5]
            if keys:
                out.append(f"{title}: " + ", ".join(f"{k} = {nums[k]:.4g}" for k in keys)
                           + ".")
    return out


def findings(rows_by_experiment: dict[str, list[M.RunMetrics]],
             analyses: dict[str, Any] | None = None,
             experiments: dict[str, Any] | None = None) -> list[str]:
    """The report's findings, one sentence (or two) per experiment.

    Parameters
    ----------
    rows_by_experiment : dict
        Experiment key (``fl3-10``, ``fl3-long``, ``gait-10``, ``fl4-10``, ``fl4-long``) to
        its table rows.
    analyses : dict, optional
        Analysis page title to its ``to_dict()`` (``None`` when it failed).
    experiments : dict, optional
        Experiment key to :class:`tiltalloc.reports.report.Experiment` (for durations).

    Returns
    -------
    list of str
    """
    experiments = experiments or {}

    def dur(key: str) -> float:
        e = experiments.get(key)
        if e is not None:
            return float(e.duration)
        rows = rows_by_experiment.get(key) or []
        return rows[0].duration if rows else math.nan

    theta = math.pi / 6
    try:
        theta = load_scenario("fl3").vehicle.theta
    except Exception:  # noqa: BLE001
        pass
    out: list[str] = []
    if "fl3-10" in rows_by_experiment:
        p = _row(rows_by_experiment["fl3-10"], "pinv")
        if p is not None:
            out.append(
                f"FL3 with pinv over {dur('fl3-10'):g} s: error {p.final_error:.2g} m at the "
                f"end, omega^2 at {p.final_q1:.0f} / {p.final_q2:.0f} (split "
                f"{p.final_split:+.3f} rad, moving at {p.split_rate:+.2g} rad/s). "
                f"Verdict: {p.verdict}.")
    if "fl3-long" in rows_by_experiment:
        out += _fl3(rows_by_experiment["fl3-long"], dur("fl3-long"), theta)
    if "gait-10" in rows_by_experiment:
        out += _gait(rows_by_experiment["gait-10"], dur("gait-10"))
    if "fl4-long" in rows_by_experiment:
        out += _fl4(rows_by_experiment["fl4-long"], dur("fl4-long"))
    allrows = [r for rows in rows_by_experiment.values() for r in rows]
    counts = {v: sum(r.verdict == v for r in allrows) for v in (*M.VERDICTS, "failed")}
    out.append(f"Across the {len(allrows)} runs: " + ", ".join(
        f"{n} {v}" for v, n in counts.items() if n) + ".")
    if analyses is not None:
        out += _analysis_sentences(analyses)
    return [symbols(s) for s in out]
