"""Verification in the full nonlinear loop, and the certificate statuses.

A region is only worth what the loop that runs does with it.  Starts are drawn over the whole
ellipsoid -- every coordinate, the split included, a share of them on its boundary -- and
flown in the compiled simulator; a start converges when the tracking error (and, where the
loop has one, the split) settles.  A start whose initial acceleration needs a negative thrust
(some q = omega^2 <= 0) is not an initial state of the loop: it is drawn again, so what is
verified is the ellipsoid ∩ {q > 0}; :func:`realisable_fraction` counts its share of the
ellipsoid and its volume.  Five statuses:

* ``certified``: an LMI on the exact model (the gait loop under the static inversion, whose
  error dynamics are exactly linear plus the plant's clip), and no sampled start diverged;
* ``verified``: the orbit is asymptotically stable with the split mode included; the LMI
  ellipsoid of the full linearised loop (the generalised sector condition on the dead-zone
  ``omega >= omega_min``, :func:`tiltalloc.analysis.satmodel.linearised_model`) is shrunk until
  every sampled start converges, and the shrink factor reported (the earlier construction, a
  Lyapunov ellipsoid kept inside the unsaturated set, is shrunk the same way for comparison
  and is the fallback when the sector LMI gives no region);
* ``preliminary``: certified or verified as above, but on fewer sampled starts than the
  definition's 500 (``saturation.N_CERTIFICATE``; the quick report's 150): printed
  ``preliminary (N samples)``, never CERTIFIED or VERIFIED;
* ``refuted``: a sampled start inside the claimed region diverged;
* ``none``: no certificate, with the reason (an orbit that is not asymptotically stable --
  FL3/FL4 + ``pinv``, the drift mode -- or no region survived the shrinking).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tiltalloc.alloc.scenario import Scenario
from tiltalloc.alloc.simulator import simulate

from .frames import Family, rot, to_world
from .roa import sample_in_ellipsoid

__all__ = ["initial_overrides", "converges", "lowest_speed", "sample_region", "verify_region",
           "psi_coverage", "outside_scale", "realisable", "realisable_fraction",
           "log_volume", "certificate_heading", "STATUSES", "BOUNDARY_FRACTION", "N_REALISABLE"]

STATUSES = ("certified", "verified", "preliminary", "refuted", "none")
BOUNDARY_FRACTION = 0.2  # share of the samples drawn on the ellipsoid's boundary
N_REALISABLE = 4000  # uniform draws counting the realisable share of a region (no flight)


def _padded(sc: Scenario, x: np.ndarray) -> np.ndarray:
    loop = sc.loop
    y = np.zeros(2 * loop.order + loop.split_order)
    y[:len(x)] = x
    return y


def realisable(sc: Scenario, fam: Family, x: np.ndarray) -> bool:
    """Whether the propellers can produce the initial acceleration of the rotating-frame
    coordinates x (every q = omega^2 > 0); always for a loop without a split (there the
    initial state holds no acceleration error)."""
    loop = sc.loop
    if not loop.split_order:
        return True
    y = _padded(sc, x)
    b = fam.beta(0.0)[0]
    a = fam.ref(0.0)[2] + rot(b) @ y[4:6]
    q = np.linalg.solve(fam.jm, rot(-(b - y[2 * loop.order])) @ a)
    return bool(np.all(q > 0))


def realisable_fraction(sc: Scenario, fam: Family, W: np.ndarray, n: int = N_REALISABLE,
                        seed: int = 0) -> dict[str, Any]:
    """Share of the ellipsoid ``x' W^-1 x <= 1`` whose starts are realisable (q > 0): what a
    verification that redraws the others verifies is the ellipsoid ∩ {q > 0}, of volume
    ``fraction`` x the ellipsoid's.  Counted over ``n`` uniform draws of a generator of its
    own (the verification's stream is left as it was), with the binomial standard error."""
    X = sample_in_ellipsoid(np.asarray(W, dtype=float), n, np.random.default_rng(seed))
    k = sum(realisable(sc, fam, x) for x in X)
    f = k / n
    return {"fraction": f, "n_draws": n, "n_realisable": int(k),
            "std_error": math.sqrt(max(f * (1.0 - f), 0.0) / n),
            "log_volume": log_volume(W) + (math.log(f) if f > 0 else -math.inf)}


def log_volume(W: np.ndarray) -> float:
    """log of the volume of ``x' W^-1 x <= 1``: the unit ball's times sqrt(det W)."""
    W = np.asarray(W, dtype=float)
    d = W.shape[0]
    ball = 0.5 * d * math.log(math.pi) - math.lgamma(0.5 * d + 1.0)
    return ball + 0.5 * float(np.linalg.slogdet(W)[1])


def initial_overrides(sc: Scenario, fam: Family, x: np.ndarray) -> dict[str, Any] | None:
    """Scenario initial values that realise the rotating-frame coordinates x at t = 0
    (missing trailing coordinates -- the split -- at the orbit's), or None if none can."""
    loop = sc.loop
    y = _padded(sc, x)
    # an acceleration the propellers cannot produce (q < 0) is not an initial state
    if not realisable(sc, fam, x):
        return None
    s0 = to_world(loop, fam, y, 0.0)
    return {f"initial.{k}": v for k, v in loop.initial_values(s0).items()}


def converges(sc: Scenario, ov: dict[str, Any], duration: float, tol: float,
              split: float | None = None, split_tol: float = 1e-2) -> bool:
    """Whether the full loop from ``ov`` ends with its error below ``tol`` (and, given
    ``split``, its split within ``split_tol`` of it)."""
    res = simulate(sc, duration=duration, every=50, overrides=ov)
    if not res.ok:
        return False
    err = res["err"]
    tail = err[res.t >= 0.8 * duration]
    ok = bool(np.all(np.isfinite(err)) and np.max(tail) < tol)
    if ok and split is not None:
        ok = bool(abs(res["split"][-1] - split) < split_tol)
    return ok


def lowest_speed(sc: Scenario, ov: dict[str, Any], duration: float) -> float | None:
    """The lowest propeller speed of the run from ``ov`` (what a divergence did), or None
    when the run stopped before giving one."""
    res = simulate(sc, duration=duration, every=50, overrides=ov)
    w = np.concatenate([np.asarray(res["omega1"]), np.asarray(res["omega2"])])
    w = w[np.isfinite(w)]
    return float(np.min(w)) if len(w) else None


def sample_region(W: np.ndarray, n: int, rng: np.random.Generator,
                  boundary_fraction: float = BOUNDARY_FRACTION) -> np.ndarray:
    """``n`` points of ``x' W^-1 x <= 1``: uniform inside, ``boundary_fraction`` of them on
    the boundary."""
    nb = int(round(boundary_fraction * n))
    inside = sample_in_ellipsoid(W, n - nb, rng)
    z = rng.standard_normal((nb, W.shape[0]))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    return np.vstack([inside, z @ np.linalg.cholesky(W).T])


def verify_region(sc: Scenario, fam: Family, W: np.ndarray, n: int, rng: np.random.Generator,
                  duration: float, tol: float = 1e-3, split: float | None = None,
                  stop_at_first: bool = False) -> dict[str, Any]:
    """Fly ``n`` realisable starts of the region (boundary included) in the full nonlinear
    loop; starts that need a negative thrust are drawn again (and counted)."""
    keep, ok, rejected = [], [], 0
    while len(keep) < n and rejected < 20 * n:
        for x in sample_region(W, n - len(keep), rng):
            ov = initial_overrides(sc, fam, x)
            if ov is None:
                rejected += 1
                continue
            keep.append(x)
            ok.append(converges(sc, ov, duration, tol, split))
            if stop_at_first and not ok[-1]:
                break
        if stop_at_first and ok and not ok[-1]:
            break
    X = np.array(keep).reshape(-1, W.shape[0])
    conv = np.array(ok, dtype=bool)
    level = np.einsum("ij,ij->i", X, np.linalg.solve(W, X.T).T) if len(X) else np.zeros(0)
    n_b = int(np.sum(np.abs(level - 1.0) < 1e-9))
    return {"samples": X, "converged": conv, "n_samples": int(len(conv)),
            "n_converged": int(np.sum(conv)), "n_boundary": n_b, "n_rejected": rejected,
            "refuted": bool(np.any(~conv))}


def psi_coverage(loop, W: np.ndarray, X: np.ndarray) -> dict[str, Any]:
    """How well the samples cover the split coordinate(s) (absent for a prescribed tilt)."""
    k = loop.split_order
    if k == 0 or W.shape[0] <= 2 * loop.order:
        return {"split_coordinates": 0, "note": "no split coordinate (the tilt is prescribed)"}
    i = 2 * loop.order
    semi = math.sqrt(W[i, i])
    psi = np.abs(X[:, i]) if len(X) else np.zeros(0)
    return {"split_coordinates": k, "psi_semi_axis": semi,
            "max_abs_psi": float(np.max(psi)) if len(psi) else 0.0,
            "fraction_beyond_tenth": float(np.mean(psi > 0.1 * semi)) if len(psi) else 0.0}


def outside_scale(sc: Scenario, fam: Family, W: np.ndarray, rng: np.random.Generator,
                  n_dir: int, max_scale: float, T: float, tol: float) -> dict[str, Any]:
    """Largest converging multiple of the ellipsoid along random boundary directions.

    Each direction ends for one of three reasons, kept in ``limits``: ``diverged`` (the
    full loop lost the orbit just beyond), ``unrealisable`` (beyond, the initial
    acceleration error needs a negative thrust: the search cannot go further, so the value
    is only a lower bound of the true region) or ``capped`` (converged up to ``max_scale``).
    The direction that diverged first is kept (``worst_direction``) for the figure.
    """
    Lc = np.linalg.cholesky(W)
    scales: list[float] = []
    limits: list[str] = []
    dirs: list[np.ndarray] = []
    for _ in range(n_dir):
        z = rng.standard_normal(W.shape[0])
        xb = Lc @ (z / np.linalg.norm(z))  # on the ellipsoid's boundary
        dirs.append(xb)

        def realisable(c: float, xb=xb) -> bool:
            return initial_overrides(sc, fam, c * xb) is not None

        def ok(c: float, xb=xb) -> bool:
            ov = initial_overrides(sc, fam, c * xb)
            return ov is not None and converges(sc, ov, T, tol)

        if ok(max_scale) and all(ok(c) for c in np.geomspace(1.0, max_scale, 7)[1:-1]):
            # a converging far point says nothing of those in between: a ladder checks them
            scales.append(max_scale)
            limits.append("capped")
            continue
        lo, hi = 1.0, max_scale
        if not ok(lo):
            scales.append(0.0)
            limits.append("diverged" if realisable(lo) else "unrealisable")
            continue
        while hi / lo > 1.02:
            mid = math.sqrt(lo * hi)
            if ok(mid):
                lo = mid
            else:
                hi = mid
        scales.append(lo)
        limits.append("diverged" if realisable(hi) else "unrealisable")
    a = np.array(scales)
    lim = np.array(limits)
    div = a[lim == "diverged"]
    worst = None
    if len(div):
        j = int(np.argmin(np.where(lim == "diverged", a, np.inf)))
        worst = {"scale": float(a[j]), "direction": dirs[j].tolist()}
    return {"min": float(a.min()), "median": float(np.median(a)), "max": float(a.max()),
            "n_directions": n_dir, "max_scale": max_scale,
            "n_diverged": int(len(div)), "n_unrealisable": int(np.sum(lim == "unrealisable")),
            "n_capped": int(np.sum(lim == "capped")),
            "diverged_min": float(div.min()) if len(div) else None,
            "diverged_median": float(np.median(div)) if len(div) else None,
            "worst_direction": worst,
            "scales": a.tolist(), "limits": limits}


def certificate_heading(cert: dict[str, Any]) -> str:
    """The certificate's status as printed, with what it rests on: ``preliminary (150
    samples)``; ``VERIFIED (500 samples; on the ellipsoid's part with q > 0, 56 % of it)``;
    ``NONE``."""
    st = str(cert.get("status", "none"))
    n = cert.get("n_samples")
    if st == "preliminary":
        return f"preliminary ({n} samples)"
    if st in ("certified", "verified") and n is not None:
        real = cert.get("realisable") or {}
        f = real.get("fraction")
        where = ("" if f is None or f >= 1 else
                 f"; on the ellipsoid's part with q > 0, {100 * f:.0f} % of it")
        return f"{st.upper()} ({n} samples{where})"
    return st.upper()
