"""The analysis pages' text: prose and tables written for the page, from the result objects.

``tiltalloc analyze`` prints a terminal summary (:mod:`tiltalloc.analysis.cli`); a page of
the report has to read on its own, so this module says the same numbers in sentences, with
the margins per input as a table.  Each function returns Typst markup; it runs in the
report's worker beside the analysis (:func:`.pages.run_analysis`).
"""

from __future__ import annotations

import math
from typing import Any

from tiltalloc.analysis.drift import DriftAnalysis
from tiltalloc.analysis.linear import LinearAnalysis
from tiltalloc.analysis.saturation import SaturationAnalysis

from . import typeset as T
from .findings import symbols

__all__ = ["analysis_markup", "linear_markup", "saturation_markup", "drift_markup",
           "number", "complex_text"]


def _t(s: Any) -> str:
    """A string of an analysis in print: its plain-text maths as symbols, then literal."""
    return T.text(symbols(str(s)))


def number(x: Any, digits: int = 3) -> str:
    """A number in print: ``digits`` significant digits, a true minus, ∞ for inf, – for
    none."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    x = float(x)
    if math.isinf(x):
        return "∞" if x > 0 else "−∞"
    if x != 0 and (abs(x) < 1e-3 or abs(x) >= 1e5):
        return T.fmt_sci(digits)(x)
    return f"{x:.{digits}g}".replace("-", "\u2212")


def complex_text(z: complex, digits: int = 3) -> str:
    """``−1 ± 2i`` style: a pole of a conjugate pair once, a real one as a number."""
    z = complex(z)
    if abs(z.imag) < 2e-3 * max(1.0, abs(z)):
        return number(z.real, digits)
    return f"{number(z.real, digits)} ± {number(abs(z.imag), digits)}i"


def _poles(zs) -> str:
    seen: list[str] = []
    for z in zs:
        s = complex_text(z)
        if s not in seen:
            seen.append(s)
    return ", ".join(seen)


def linear_markup(lin: LinearAnalysis) -> str:
    """The linear analysis: the design, the loop linearised on the orbit, the margins at
    each plant input (a table), sampling and motor lag."""
    m, st = lin.margins, lin.step
    pairs = sorted({(round(float(w), 3), round(float(z), 3))
                    for w, z in zip(lin.wn, lin.zeta, strict=True)})
    kind = "lower (gain-reduction)" if m["gain_margin"] < 1 else "upper"
    out = [
        f"The designed error dynamics have their poles at {_poles(lin.designed_poles)} rad/s "
        f"(natural frequency / damping {', '.join(f'{w:g} / {z:g}' for w, z in pairs)}). "
        f"Seen as one loop L(s) = k/sⁿ at the virtual input, the design has a {kind} gain "
        f"margin of {number(m['gain_margin'])} (at {number(m['phase_crossover'])} rad/s), a "
        f"phase margin of {number(m['phase_margin_deg'])}° (at {number(m['gain_crossover'])} "
        f"rad/s) and a peak sensitivity M#sub[s] = {number(m['Ms'])}; its closed-loop step "
        f"rises in {number(st['RiseTime'])} s, settles in {number(st['SettlingTime'])} s and "
        f"overshoots by {number(st['Overshoot'])} %."]
    s = (f"Linearised on the orbit, in the frame rotating with the reference, the real loop "
         f"has {len(lin.eigenvalues)} eigenvalues; the designed poles shifted by ± "
         f"{lin.omega_ref:g}i rad/s are found among them to {number(lin.cluster_error, 2)} "
         f"(cluster means; single eigenvalues {number(lin.pole_error, 2)} apart, the "
         "numerical splitting of a repeated, defective eigenvalue).")
    if len(lin.extra):
        eq = lin.equilibrium_residual < 1e-9
        s += (f" One mode more, the split's, sits at {_poles(lin.extra)} rad/s (the drift "
              f"flow's own: {_poles(lin.flow_modes)} rad/s), and the orbit point "
              + ("is a relative equilibrium" if eq else
                 f"is not an equilibrium (|dξ/dt| = {number(lin.equilibrium_residual)}): it "
                 "drifts")
              + f", at the rate {number(lin.flow_rate, 4)} rad/s.")
    else:
        s += " The loop has no null space, so no split mode."
    out.append(s)
    if lin.real is None:
        return "".join(T.paragraph(p, raw=True) for p in out)
    top = float(max(z.real for z in lin.eigenvalues))
    if top > -1e-6:
        out.append(f"The split mode is marginal (largest real part {number(top, 2)}): margins "
                   "that read 1 or 0° below are that mode's, not a lack of robustness.")
    rows, notes = [], []
    for a in lin.actuator_margins:
        if "note" in a:
            notes.append(f"{a['input']}: {a['note']}")
            continue
        rows.append({"name": a["input"], "gl": a["gain_margin_lower"],
                     "gu": a["gain_margin_upper"], "pm": a["phase_margin_deg"],
                     "dm": a["disk_margin"], "dg": a["disk_gain_margin"],
                     "dp": a["disk_phase_margin_deg"]})
    fmt = number
    cols = [T.Column("gain margin, lower", "", "gl", fmt, "loop broken at one input"),
            T.Column("upper", "", "gu", fmt, "loop broken at one input"),
            T.Column("phase margin", "°", "pm", fmt, "loop broken at one input"),
            T.Column("disk margin", "", "dm", fmt, "disk margin"),
            T.Column("as gain", "×", "dg", fmt, "disk margin"),
            T.Column("as phase", "°", "dp", fmt, "disk margin")]
    table = ""
    if rows:
        table, _ = T.table(cols, rows, first="input", font_size="7.5pt", caption=(
            "Margins of the real loop linearised on the orbit, broken at one plant input at a "
            "time (the others closed)."))
    si, dm = lin.input_sensitivity, lin.input_disk_margin
    tail = (f"With every input perturbed at once, the peak sensitivity at the plant input is "
            f"{si['peak']:.4g} at {number(si['frequency'])} rad/s, so the MIMO disk margin is "
            f"{number(dm['disk_margin'])} (a simultaneous gain change of "
            f"×{number(dm['disk_gain_margin'])} or phase change of "
            f"{number(dm['disk_phase_margin_deg'])}°).")
    rp = lin.realism
    if rp:
        k = rp["largest_stable_delay_samples"]
        delay = ("is unstable even without delay" if k == -1 else
                 "stays stable beyond 400 samples of delay" if k is None else
                 f"stays stable up to a delay of {k} samples "
                 f"({1000 * rp['largest_stable_delay_s']:.0f} ms)")
        tau = rp["motor_lag_boundary_s"]
        lag = ("stable for every time constant up to 10 s" if tau == math.inf else
               f"stable for a time constant τ \\< {tau:.4g} s")
        tail += (f" Sampled with a zero-order hold at {rp['rate_Hz']:g} Hz, the loop {delay}; "
                 f"without delay it needs at least {number(rp['lowest_stable_rate_Hz'], 4)} "
                 f"Hz. With a first-order motor lag on {', '.join(rp['lagged_inputs'])} it is "
                 f"{lag}.")
    return ("".join(T.paragraph(p, raw=True) for p in out) + "\n" + table
            + (T.paragraph(_t("; ".join(notes)), raw=True) if notes else "")
            + T.paragraph(tail, raw=True))


def saturation_markup(sat: SaturationAnalysis) -> str:
    """The saturation analysis: the model, the describing function and the circle criterion
    per channel, the region and how it was checked, and the certificate."""
    if not sat.applicable:
        return T.paragraph(_t(f"Not applicable here: {sat.reason}."), raw=True)
    out = [f"The loop is modelled as {_t(sat.model_description)}."]
    for d in sat.describing_function:
        lc = d["limit_cycles"]
        out.append(f"Channel {_t(d['channel'])}: the describing function predicts "
                   + ("no limit cycle" if not lc else "a limit cycle of "
                      + "; ".join(f"amplitude {number(c['amplitude'], 4)} "
                                  f"({number(c['amplitude_normalised'])} × the saturation "
                                  f"level) at {number(c['frequency'], 4)} rad/s" for c in lc))
                   + ".")
    for c in sat.circle:
        b = c["best_sector"]
        if c["global"]["holds"]:
            txt = "the circle criterion holds globally, for the sector [0, 1]"
        elif b is None:
            txt = (f"the circle criterion fails for every sector [k₁, 1] "
                   f"({_t(c['global']['reason'])})")
        else:
            txt = (f"the circle criterion fails globally ({_t(c['global']['reason'])}) but "
                   f"holds for the sector [{number(b['k1'])}, 1]: locally, for this channel "
                   f"alone (the others linear), while |v| ≤ {number(c['valid_amplitude'])}")
        out.append(f"Channel {_t(c['channel'])}: {txt}.")
    e = sat.ellipsoid
    if e.get("W") is not None:
        o = sat.outside_scale
        where = "inside" if e["initial_level"] <= 1 else "outside"
        out.append(
            f"The model's ellipsoid (LMI {_t(e['status'])}, {_t(e.get('solver'))}) has "
            f"semi-axes {', '.join(number(a) for a in e['semi_axes'])}: position errors up "
            f"to {number(e['max_position_error'])} m and velocity errors up to "
            f"{number(e['max_velocity_error'])} m/s. Of {sat.n_samples} initial errors "
            f"sampled inside it, {sat.n_converged} converge in the full loop "
            f"({100 * sat.verified_fraction:.1f} %): {_t(e.get('claim', ''))}. Along "
            f"{o['n_directions']} directions beyond it, convergence is still seen up to "
            f"{number(o['min'])} / {number(o['median'])} / {number(o['max'])} times the "
            "ellipsoid (least / median / most); "
            + (f"{o['n_diverged']} directions diverged beyond {number(o['diverged_min'])} "
               f"times (median {number(o['diverged_median'])})" if o["n_diverged"]
               else "no direction diverged")
            + f", {o['n_unrealisable']} ended where the start needs a negative thrust and "
            f"{o['n_capped']} converged up to {o['max_scale']:g} times. The scenario's own "
            f"start lies {where} it, at level {number(e['initial_level'])}.")
    else:
        out.append(f"No ellipsoid from the model: {_t(e.get('status'))}.")
    c = sat.certificate
    cert = (f"Certificate: *{_t(str(c.get('status', 'none')).upper())}*, "
            f"{_t(c.get('reason'))}.")
    cov = c.get("coverage")
    if cov:
        cert += " " + _t(cov["note"] if "note" in cov else (
            f"The samples reach a split of {number(cov['max_abs_psi'])} rad of the region's "
            f"semi-axis {number(cov['psi_semi_axis'])} rad; "
            f"{100 * cov['fraction_beyond_tenth']:.0f} % of them lie beyond a tenth of it."))
    out.append(cert)
    return "".join(T.paragraph(p, raw=True) for p in out)


def drift_markup(dr: DriftAnalysis) -> str:
    """The drift analysis: the rate at the start, where the flow ends, the tilt weights."""
    out = []
    if dr.order == 0:
        out.append("The tilt is prescribed: there is no family of relative equilibria to "
                   "drift along, so no drift rate.")
    else:
        what = "δ̇" if dr.order == 1 else "δ̈ (a second-order flow)"
        out.append(f"From t = {dr.t_start:g} s the reduced flow gives the drift rate {what} = "
                   f"{number(dr.rate_at_start, 4)} rad/s at the simulated split: "
                   + ("the split drifts." if dr.drifts else "no drift."))
    es = dr.end_state
    out.append(f"The flow ends in a {_t(es['kind'])}: δ = {number(es['delta'], 4)} rad, "
               f"ω₁² = {number(es['q1'], 6)} and ω₂² = {number(es['q2'], 6)} rad²/s²"
               + (f" at t = {number(es['time'], 5)} s" if "time" in es else "") + ".")
    if dr.reference_kind != "circle":
        out.append(f"On this path the slow flow is the period average over "
                   f"{number(dr.period, 4)} s.")
    if dr.weights:
        out.append("With wpinv, the drift rate against the tilt weight: " + ", ".join(
            f"{w:g}: {number(r)} rad/s" for w, r in zip(dr.weights["tilt_weight"],
                                                       dr.weights["rate"], strict=True))
            + ".")
    return T.paragraph(" ".join(out), raw=True)


def analysis_markup(result) -> str:
    """The page text of one analysis result ("" for a type without one, e.g. a study,
    whose finding is its text)."""
    if isinstance(result, LinearAnalysis):
        return linear_markup(result)
    if isinstance(result, SaturationAnalysis):
        return saturation_markup(result)
    if isinstance(result, DriftAnalysis):
        return drift_markup(result)
    return ""
