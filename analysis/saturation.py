"""Stability under saturation: the composition of the tools, and the certificate's status.

:func:`saturation_analysis` builds the saturated model (:mod:`tiltalloc.analysis.satmodel`), runs
the describing function (:mod:`tiltalloc.analysis.describing`) and the circle criterion
(:mod:`tiltalloc.analysis.circle`) per channel, the LMI region of attraction
(:mod:`tiltalloc.analysis.roa`) and checks everything in the full nonlinear loop
(:mod:`tiltalloc.analysis.verify`), which also decides the certificate's status: ``certified``,
``verified``, ``refuted`` or ``none``, with its reason.

Two regions appear.  The *model's ellipsoid* is the LMI on the saturated model -- for the gait
loop under the static inversion the exact loop (a certificate), for FL3/FL4 the designed
chain, which leaves the split mode and the allocator out (the first landing called it a
region of attraction; it is reported with its verification, as a claim).  The *certificate*
is either that exact LMI or, for an asymptotically stable orbit, the sector-condition LMI
ellipsoid of the full linearised loop with the split mode and the dead-zone ``omega >=
omega_min`` (shrunk until every sampled start converges; the result compares it with the
Lyapunov ellipsoid inside the unsaturated set, shrunk the same way, and says when the sector
form certifies less).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np

from tiltalloc.alloc.io import json_safe
from tiltalloc.alloc.plotting import finish_layout
from tiltalloc.alloc.scenario import Scenario, resolve_scenario
from tiltalloc.alloc.simulator import ClosedLoop

from .circle import CircleCriterion, circle_criterion, frequency_response, largest_sector
from .describing import OneSidedSaturation, describing_function_analysis, nonlinearity
from .frames import Family, from_world, rotating_field
from .linear import check_gains
from .realloop import real_loop
from .roa import lyapunov_ellipsoid, roa_ellipsoid, sample_in_ellipsoid
from .satmodel import SaturatedModel, linearised_model, saturated_model
from .verify import (
    certificate_heading,
    converges,
    initial_overrides,
    lowest_speed,
    outside_scale,
    psi_coverage,
    realisable_fraction,
    verify_region,
)

__all__ = ["SaturatedModel", "saturated_model", "circle_criterion", "CircleCriterion",
           "largest_sector", "describing_function_analysis", "roa_ellipsoid",
           "SaturationAnalysis", "saturation_analysis", "OneSidedSaturation", "certificate",
           "N_CERTIFICATE", "certificate_heading"]

N_CERTIFICATE = 500  # samples of a certificate's verification (after any shrink)
SHRINK_STEP = 2.0 ** -0.5  # a verified region's shrink per refuted try (in length)


@dataclass
class SaturationAnalysis:
    """Describing function, circle criterion and certified region of attraction.

    Attributes
    ----------
    model_description : str
        What saturates and how it is modelled; ``exact`` whether the model is the loop.
    describing_function : list of dict
        Per channel: predicted limit cycles (amplitude in the channel's physical units,
        frequency) or none.
    circle : list of dict
        Per channel: the global sector ``[0, 1]`` result and the widest sector ``[k1, 1]`` for
        which the criterion holds, with the amplitude ``1/k1`` (physical units) it covers.
    certificate : dict
        ``status`` (certified / verified / preliminary / refuted / none), ``reason``, the
        region ``W`` and its verification: samples, boundary points, split coverage, shrink
        factor, and ``realisable`` (the share of the region whose starts need no negative
        thrust: what is verified is the ellipsoid ∩ {q > 0}).  A certificate verified on
        fewer samples than :data:`N_CERTIFICATE` is ``preliminary``; ``kind`` keeps what it
        would be (certified / verified).
    ellipsoid : dict
        The model's LMI ellipsoid: ``W`` (``x' W^-1 x <= 1``), semi-axes, solver status, LMI checks.
    verified_fraction : float
        Fraction of the ``n_samples`` initial errors inside the ellipsoid that converge in
        the full nonlinear loop.
    outside_scale : dict
        Largest multiple of the ellipsoid that still converges, along random directions:
        ``min``, ``median``, ``max``; per direction why the search ended (``limits``:
        ``diverged``, ``unrealisable`` or ``capped``) and the statistics of the directions
        that really diverged (``diverged_min``, ``diverged_median``).
    """

    scenario: str
    loop: str
    allocator: str
    applicable: bool
    reason: str
    exact: bool
    model_description: str
    state_names: tuple[str, ...]
    describing_function: list[dict[str, Any]]
    circle: list[dict[str, Any]]
    ellipsoid: dict[str, Any]
    n_samples: int
    n_converged: int
    n_rejected: int
    verified_fraction: float | None
    outside_scale: dict[str, Any]
    certificate: dict[str, Any] = field(default_factory=dict)
    samples: np.ndarray = field(default=None, repr=False)
    converged: np.ndarray = field(default=None, repr=False)
    model: SaturatedModel | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        ell = dict(self.ellipsoid)
        for k in ("W", "G", "semi_axes"):
            if ell.get(k) is not None:
                ell[k] = np.asarray(ell[k]).tolist()
        cert = {k: v for k, v in self.certificate.items() if k not in ("samples",
                                                                        "converged")}
        return json_safe({
            "status": cert.get("status", "none"), "reason": cert.get("reason", self.reason),
            "certificate": cert,
            "scenario": self.scenario, "loop": self.loop, "allocator": self.allocator,
            "applicable": self.applicable, "exact": self.exact,
            "model": self.model_description, "state_names": list(self.state_names),
            "describing_function": self.describing_function, "circle": self.circle,
            "ellipsoid": ell, "n_samples": self.n_samples, "n_converged": self.n_converged,
            "n_rejected": self.n_rejected, "verified_fraction": self.verified_fraction,
            "outside_scale": self.outside_scale,
        })

    def plot(self, fig=None):
        """Ellipsoid (position projection) with the samples, and each channel's Nyquist."""
        import matplotlib.pyplot as plt  # deferred: matplotlib, only when a figure is drawn

        if fig is None:
            fig = plt.figure(figsize=(10, 4))
        channels = self.model is not None and self.model.n_channels
        # without a saturated channel there is no loop to draw: one panel, not an empty one
        ax1, ax2 = fig.subplots(1, 2) if channels else (fig.subplots(1, 1), None)
        cert = self.certificate
        Wc = cert.get("W")
        if cert.get("status") not in ("certified", "verified", "preliminary") or Wc is None:
            ax1.text(0.5, 0.5, f"no certified region: {cert.get('reason') or self.reason}",
                     ha="center", va="center", wrap=True, fontsize=8,
                     transform=ax1.transAxes)
        else:
            W = np.asarray(Wc)
            Wp = W[:2, :2]  # projection of the region on the position error plane
            th = np.linspace(0, 2 * np.pi, 200)
            Lc = np.linalg.cholesky(Wp)
            e = Lc @ np.vstack([np.cos(th), np.sin(th)])
            ax1.plot(e[0], e[1], "k", label=f"{certificate_heading(cert).lower()} region")
            # where divergence was first seen, in the worst direction: for the exact LMI
            # the search beyond it (outside_scale), for a verified region the start that
            # refuted the largest ellipsoid tried before its shrink; never a median
            worst = (self.outside_scale or {}).get("worst_direction")
            first = cert.get("first_divergence")
            d = lab = None
            if cert.get("kind", cert["status"]) == "certified" and worst:
                d = np.asarray(worst["direction"])[:2] * worst["scale"]
                lab = f"first divergence, x{worst['scale']:.3g} (worst direction)"
            elif first:
                d = np.asarray(first["point"])[:2]
                lab = (f"first divergence (a start of the region x{first['scale']:.3g}; "
                       f"kept: x{cert['shrink']:.3g})")
            if d is not None:
                ax1.plot([0, d[0]], [0, d[1]], "r-", lw=1)
                ax1.plot(d[0], d[1], "rx", ms=6, label=lab)
            X, ok = cert.get("samples"), cert.get("converged")
            if X is not None and len(X):
                ok = np.asarray(ok, dtype=bool)
                ax1.plot(X[ok, 0], X[ok, 1], "g.", ms=2, label="converged starts")
                if np.any(~ok):
                    ax1.plot(X[~ok, 0], X[~ok, 1], "rx", ms=4, label="diverged")
            ax1.set_xlabel(r"$\xi_{p,x}$ [m]")
            ax1.set_ylabel(r"$\xi_{p,y}$ [m]")
            ax1.legend(fontsize=7)
        ax1.set_title(f"{self.scenario} + {self.allocator}: region of attraction")
        if channels:
            w = np.logspace(-3, 3, 2000)
            n_ch = self.model.n_channels
            for i, name in enumerate(self.model.channel_names):
                Hw = frequency_response(self.model.channel_loop(i), w)
                ax2.plot(Hw.real, Hw.imag, label=f"H {name}")
                ax2.plot(Hw.real, -Hw.imag, color=ax2.lines[-1].get_color(), lw=0.5)
                N = control.describing_function(nonlinearity(self.model, i),
                                                np.logspace(0, 4, 200)).real
                # every locus lies on the real axis; loci that coincide are drawn a little
                # above and below it so that each one stays visible (the legend says so)
                off = 0.0 if n_ch == 1 else 0.5 * (i - (n_ch - 1) / 2)
                ax2.plot(-1.0 / N, np.full_like(N, off), lw=2.5, alpha=0.8,
                         color=ax2.lines[-1].get_color(), solid_capstyle="butt",
                         label=f"-1/N(A) {name}" + (f" (real; drawn at Im = {off:+g})"
                                                   if off else ""))
            ax2.set_xlim(-12, 4)
            ax2.set_ylim(-8, 8)
            ax2.set_xlabel("Re H(jω) [-]")
            ax2.set_ylabel("Im H(jω) [-]")
            ax2.legend(fontsize=7)
            ax2.set_title("channel loops and the describing function locus")
        finish_layout(fig)
        return fig


def saturation_analysis(scenario: str | Scenario, allocator: str | None = None,
                        n_samples: int = 200, seed: int = 0, *, n_directions: int = 16,
                        max_scale: float = 64.0, duration: float | None = None,
                        n_certificate: int = N_CERTIFICATE,
                        df_points: tuple[int, int] = (150, 1500)) -> SaturationAnalysis:
    """Describing function, circle criterion and a verified region of attraction.

    Parameters
    ----------
    scenario : str or Scenario
        ``"gait"`` (exact model), ``"fl3"``, ``"fl4"`` (approximate model) or a scenario.
    allocator : str, optional
        Registered allocator name; default the scenario's.
    n_samples : int
        Random initial errors inside the ellipsoid flown in the full nonlinear loop.
    seed : int
        Seed of the samples and directions.
    n_directions : int
        Directions along which the largest converging multiple of the ellipsoid is sought.
    max_scale : float
        Upper end of that search.
    duration : float, optional
        Length of each verification run [s]; default 40 / (pole magnitude) s.
    n_certificate : int
        Samples (boundary included) of the certificate's verification.
    df_points : (int, int)
        Amplitudes (1 to 1000 x the level) and frequencies (1e-3 to 1e3 rad/s) of the
        describing function's grid, log-spaced; an intersection is interpolated within
        a cell of it.

    Returns
    -------
    SaturationAnalysis
    """
    sc = resolve_scenario(scenario, allocator)
    check_gains(sc)
    fam = Family.of(sc)
    model, reason = saturated_model(sc)
    if model is None:
        return SaturationAnalysis(sc.name, sc.loop.name, sc.allocator_name, False, reason,
                                  False, "", (), [], [], {}, 0, 0, 0, None, {})
    dfa = describing_function_analysis(model, amplitudes=np.logspace(0.0, 3.0, df_points[0]),
                                       omega=np.logspace(-3.0, 3.0, df_points[1]))
    circ = []
    for i, name in enumerate(model.channel_names):
        H = model.channel_loop(i)
        g = circle_criterion(H, 0.0, 1.0)
        best = largest_sector(H, 1.0)
        circ.append({"channel": name, "global": g.to_dict(),
                     "best_sector": None if best is None else best.to_dict(),
                     "valid_amplitude": (None if best is None else
                                         (math.inf if best.k1 == 0 else
                                          float(model.scale[i]) / best.k1))})
    ell = roa_ellipsoid(model)
    if ell.get("W") is not None:
        # where the scenario's own start (the paper's) lies: inside the certificate iff <= 1
        x0 = from_world(sc.loop, fam, sc.initial_state(), 0.0)[:model.A.shape[0]]
        ell["initial_level"] = float(x0 @ np.linalg.solve(ell["W"], x0))
        # its starts that need a negative thrust are redrawn below: what is verified is the
        # ellipsoid ∩ {q > 0}, this share of it
        ell["realisable"] = realisable_fraction(sc, fam, ell["W"])
    poles = np.abs(np.linalg.eigvals(model.A_cl).real)
    T = duration if duration is not None else 40.0 / max(float(np.min(poles)), 1e-3)
    tol = 1e-3
    rng = np.random.default_rng(seed)
    samples = np.zeros((0, model.A.shape[0]))
    conv = np.zeros(0, dtype=bool)
    rejected = 0
    outside: dict[str, Any] = {}
    if ell.get("W") is not None:
        W = ell["W"]
        keep, ok = [], []
        while len(keep) < n_samples and rejected < 20 * n_samples:
            x = sample_in_ellipsoid(W, 1, rng)[0]
            ov = initial_overrides(sc, fam, x)
            if ov is None:
                rejected += 1
                continue
            keep.append(x)
            ok.append(converges(sc, ov, T, tol))
        samples = np.array(keep).reshape(-1, model.A.shape[0])
        conv = np.array(ok, dtype=bool)
        outside = outside_scale(sc, fam, W, rng, n_directions, max_scale, T, tol)
    n_ok = int(np.sum(conv))
    frac = n_ok / len(conv) if len(conv) else None
    if ell.get("W") is not None:
        ell["claim"] = ("refuted" if n_ok < len(conv) else "not refuted") + (
            "" if model.exact else ": the model leaves out the split mode and the allocator, "
            "so it certifies nothing of the loop that runs")
    cert = certificate(sc, model, ell, n_certificate, rng, T, tol)
    return SaturationAnalysis(sc.name, sc.loop.name, sc.allocator_name, True, "", model.exact,
                              model.description, model.state_names, dfa, circ, ell,
                              len(conv), n_ok, rejected, frac, outside, cert, samples, conv,
                              model)



def certificate(sc: Scenario, model: SaturatedModel, ell: dict[str, Any], n: int,
                rng: np.random.Generator, T: float, tol: float = 1e-3,
                max_shrinks: int = 16) -> dict[str, Any]:
    """The certificate's status for the loop that runs (:mod:`tiltalloc.analysis.verify`)."""
    fam = Family.of(sc)
    if model.exact and ell.get("W") is not None:
        W = np.asarray(ell["W"])
        v = verify_region(sc, fam, W, n, rng, T, tol)
        real = realisable_fraction(sc, fam, W)
        reason = ("the LMI on the exact model (error dynamics exactly linear plus the "
                  f"plant's clip); {v['n_converged']}/{v['n_samples']} sampled starts "
                  f"({v['n_boundary']} on the boundary) converge in the full loop"
                  + _realisable_note(v, real))
        return {**_status("certified", v), "reason": reason, "W": W, "shrink": 1.0,
                "realisable": real,
                "coverage": psi_coverage(sc.loop, W, v["samples"]), **_counts(v)}
    rl = real_loop(sc)
    loop = sc.loop
    y0 = from_world(loop, fam, fam.state(loop, 0.0), 0.0)
    cl = _closed_loop(sc)
    resid = float(np.linalg.norm(rotating_field(cl, fam, y0, 0.0)))
    eig = np.linalg.eigvals(rl.A)
    top = float(np.max(eig.real))
    if resid > 1e-8:
        why = ("the split drifts (the drift mode, see the drift analysis)" if loop.split_order
               else f"{sc.allocator_name} solves B u = nu only up to its regularisation, so "
               "the loop settles at an offset from it; no region was computed about that")
        return {"status": "none", "reason": "the orbit is not an equilibrium of the loop "
                f"(|dy/dt| = {resid:.3g} there): {why}", "max_real_eigenvalue": top}
    if top >= -1e-6:
        return {"status": "none", "reason": "the orbit is not asymptotically stable: the "
                f"full linearised loop has an eigenvalue with real part {top:.3g} (the split "
                "mode)", "max_real_eigenvalue": top}
    # the certificate the issue asks for: the generalised sector condition on the full
    # linearised loop, the saturation the dead-zone omega_i >= omega_min of the linearised
    # speeds; beside it, for comparison, the earlier construction: a Lyapunov ellipsoid kept
    # inside the unsaturated set |omega_i - omega_i*| <= omega_i* - omega_min
    lm = linearised_model(sc, rl)
    sector = _checked(roa_ellipsoid(lm))
    rows = np.vstack([lm.K] + ([lm.E] if lm.E is not None else []))
    radii = np.array([1.0, 1.0] + ([lm.r] if lm.E is not None else []))
    lyap = _checked(lyapunov_ellipsoid(rl.A, rows, radii))
    Tv = min(max(T, 40.0 / max(-top, 1e-3)), 200.0)
    split = 0.0 if loop.split_order else None
    runs = {}
    for name, e in (("sector", sector), ("lyapunov", lyap)):
        runs[name] = (None if e.get("W") is None else
                      _shrink(sc, fam, np.asarray(e["W"]), n, rng, Tv, tol, split, max_shrinks))
    comparison = {name: _region_size(sc, fam, e, runs[name])
                  for name, e in (("sector", sector), ("lyapunov", lyap))}
    kept, note = "sector", ""
    if runs["sector"] is None:
        why = (f"the sector LMI gave no region ({sector.get('status')}"
               f"{'; ' + sector['check'] if sector.get('check') else ''})"
               if sector.get("W") is None or sector.get("check") else
               "no shrink of the sector LMI's ellipsoid kept every sampled start converging")
        kept, note = "lyapunov", f"; {why}, so the earlier Lyapunov construction is kept"
    elif runs["lyapunov"] is not None:
        # both verified: keep the larger region, measured where it is verified (the
        # ellipsoid ∩ {q > 0}), not the sector one by default
        cs, cl = comparison["sector"], comparison["lyapunov"]
        ratio = math.exp(cs["log_volume_realisable"] - cl["log_volume_realisable"])
        kept = "sector" if ratio >= 1 else "lyapunov"
        other = "lyapunov" if kept == "sector" else "sector"
        ps, pl = (comparison[k]["position_semi_axes"] for k in (kept, other))
        big = max(ratio, 1.0 / ratio)
        note = (f"; both constructions verified, the larger kept: on its part with q > 0 "
                f"its volume is x{big:.3g} the "
                + ("earlier Lyapunov ellipsoid's inside the unsaturated set"
                   if kept == "sector" else "sector-condition LMI ellipsoid's")
                + f" (that one shrunk x{comparison[other]['shrink']:.3g}; position semi-axes "
                f"{ps[0]:.3g}, {ps[1]:.3g} m against {pl[0]:.3g}, {pl[1]:.3g} m)")
    if runs[kept] is None:
        return {"status": "none", "reason": "a sampled start diverged at every shrink down "
                f"to x{SHRINK_STEP ** (max_shrinks - 1):.3g} of both the sector LMI's and the "
                "Lyapunov ellipsoid of the linearised loop", "max_real_eigenvalue": top,
                "comparison": comparison, "model": lm.description}
    W, shrink, v, first = runs[kept]
    if first and first.get("lowest_speed") is not None:
        wmin = max(float(sc.get("limits.omega_min")), 0.0)
        low = first["lowest_speed"]
        note += (f"; the first start that diverged (level {first['level']:.3g} of the region "
                 f"x{first['scale']:.3g}) took a propeller to omega = {low:.4g} rad/s"
                 + (f", below omega_min = {wmin:g} (plant.saturation = "
                    f"{sc.get('plant.saturation')})" if low < wmin - 1e-9 else
                    ", onto omega_min" if low <= wmin + 1e-6 * (1.0 + wmin) else ""))
    e = sector if kept == "sector" else lyap
    what = ("the sector-condition LMI ellipsoid of the full linearised loop (dead-zone omega >= "
            "omega_min, split mode included)" if kept == "sector" else
            "the Lyapunov ellipsoid of the full linearised loop inside omega >= omega_min")
    real = comparison[kept]["realisable"]
    return {**_status("verified", v),
            "reason": ("the orbit is asymptotically stable with the split mode "
                       f"(slowest eigenvalue {top:.3g}); {what}, shrunk x{shrink:.3g} until all "
                       f"{v['n_samples']} sampled starts ({v['n_boundary']} on the boundary; "
                       f"{v['n_rejected']} that need a negative thrust redrawn) converge in "
                       f"the full loop" + _realisable_note(v, real) + note),
            "W": W, "shrink": shrink, "construction": kept, "model": lm.description,
            "realisable": real,
            "lmi": {k: e.get(k) for k in ("status", "solver", "lmi1_max_eig", "lmi2_min_eig",
                                          "log_det")},
            "comparison": comparison, "first_divergence": first, "duration": Tv,
            "max_real_eigenvalue": top,
            "coverage": psi_coverage(loop, W, v["samples"]), **_counts(v)}


def _checked(e: dict[str, Any], tol: float = 1e-7) -> dict[str, Any]:
    """The ellipsoid if its LMIs hold on the returned numbers (whatever the solver's status
    says), else the same dict with ``W = None`` and why (``check``)."""
    if e.get("W") is None:
        return e
    bad = []
    if not e.get("lmi1_max_eig", 1.0) < 0:
        bad.append(f"decrease LMI max eigenvalue {e.get('lmi1_max_eig'):.3g} >= 0")
    if e.get("lmi2_min_eig", 0.0) < -tol:
        bad.append(f"sector-region LMI min eigenvalue {e['lmi2_min_eig']:.3g} < 0")
    if bad:
        return {**e, "W_rejected": e["W"], "W": None, "check": "; ".join(bad)}
    return e


def _shrink(sc: Scenario, fam: Family, W0: np.ndarray, n: int, rng: np.random.Generator,
            T: float, tol: float, split: float | None, max_shrinks: int):
    """Shrink ``W0`` by steps of 1/sqrt(2) (in length) until every one of ``n`` sampled
    starts converges:
    ``(W, shrink, verification, first divergence)`` or ``None``.  The first divergence
    (the diverged start at the largest scale tried) is what the figure draws."""
    shrink, first = 1.0, None
    for _ in range(max_shrinks):
        W = shrink ** 2 * W0
        v = verify_region(sc, fam, W, n, rng, T, tol, split, stop_at_first=True)
        if not v["refuted"]:
            return W, shrink, v, first
        if first is None:
            x = v["samples"][~v["converged"]][0]
            first = {"scale": shrink, "point": x.tolist(),
                     "level": float(x @ np.linalg.solve(W, x)),
                     "lowest_speed": lowest_speed(sc, initial_overrides(sc, fam, x), T)}
        shrink *= SHRINK_STEP
    return None


def _status(kind: str, v: dict[str, Any]) -> dict[str, Any]:
    """``status`` of a verification of ``kind`` (certified / verified): ``refuted`` if a
    start diverged, ``preliminary`` on fewer samples than the definition's
    :data:`N_CERTIFICATE`, else ``kind``."""
    status = ("refuted" if v["refuted"] else
              "preliminary" if v["n_samples"] < N_CERTIFICATE else kind)
    return {"status": status, "kind": kind, "n_required": N_CERTIFICATE}


def _realisable_note(v: dict[str, Any], real: dict[str, Any]) -> str:
    """What the verification covered: the ellipsoid ∩ {q > 0} (its share, counted)."""
    if real["fraction"] >= 1:
        return "; every start of the region is realisable (q > 0)"
    return (f"; what is verified is the ellipsoid's part with q > 0 (a start that needs a "
            f"negative thrust cannot be flown): realisable fraction {real['fraction']:.3g} "
            f"({real['n_realisable']}/{real['n_draws']} uniform draws), log volume on that "
            f"set {real['log_volume']:.4g}")


def _region_size(sc: Scenario, fam: Family, e: dict[str, Any], run) -> dict[str, Any]:
    """Size of an ellipsoid before and after its shrink (log det W, position semi-axes; the
    share of the shrunk one with q > 0 and the log volume of that part)."""
    if e.get("W") is None:
        return {"lmi_status": e.get("status"), "check": e.get("check"), "certified": False}
    W0 = np.asarray(e["W"])
    out = {"lmi_status": e.get("status"), "lmi_log_det": float(np.linalg.slogdet(W0)[1]),
           "lmi_position_semi_axes": np.sqrt(np.linalg.eigvalsh(W0[:2, :2])).tolist(),
           "certified": run is not None}
    if run is not None:
        W, shrink, v, _ = run
        real = realisable_fraction(sc, fam, W)
        out.update(shrink=shrink, log_det=float(np.linalg.slogdet(W)[1]),
                   position_semi_axes=np.sqrt(np.linalg.eigvalsh(W[:2, :2])).tolist(),
                   n_samples=v["n_samples"], n_rejected=v["n_rejected"],
                   realisable=real, log_volume_realisable=real["log_volume"])
    return out


def _counts(v: dict[str, Any]) -> dict[str, Any]:
    return {k: v[k] for k in ("n_samples", "n_converged", "n_boundary", "n_rejected",
                              "samples", "converged")}


def _closed_loop(sc: Scenario):
    return ClosedLoop(sc)
