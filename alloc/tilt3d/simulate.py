"""Running a 3-D scenario: the compiled run in chunks, its stiffness check, its result.

:func:`tiltalloc.alloc.simulator.simulate` hands a scenario of the ``fl3d`` loop here (the
loop spec names this module as its ``runner``).  As in the planar simulator, a run that
stops keeps every row computed up to then and says when and why; Ctrl-C keeps them too.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..allocators import general as G
from ..allocators import kernel as AK
from ..allocators.base import Allocator
from ..errors import ConfigError
from ..simulator import integrator as I
from ..simulator.driver import _check_size, _progress, advance_in_chunks
from ..status import Status
from . import gait as GS
from . import integrate as IN
from . import loop as LP
from . import model as M
from . import realism as RE
from . import stiff as ST
from .geometry import Geometry, geometry_from_section
from .paths import pack_attitude, pack_path
from .result import Result3D

__all__ = ["simulate", "dispatchers", "ode3_stable", "stiffness_warning", "Run3D"]

CHUNK = 20_000
_WHY = {Status.SINGULAR: "the effectiveness J lost rank (sigma_min / sigma_max below "
                         "allocator.rank_tol)",
        Status.NONFINITE: "the state or the virtual command became non-finite",
        Status.INTERRUPTED: "interrupted by the user"}


class Run3D:
    """Everything the compiled run reads, from a scenario and an allocator."""

    def __init__(self, sc, alloc: Allocator):
        if alloc.kernel_id is None:
            raise ConfigError(f"allocator {alloc.name!r} has no compiled kernel; the 3-D loop "
                              "runs the built-in methods (pinv, wpinv, nullspace, qp, rpi, "
                              "gait)")
        d = sc.data
        self.scenario = sc
        self.geometry: Geometry = geometry_from_section(d["vehicle"])
        geo = self.geometry
        self.P = M.pack(geo, d["controller"], d["limits"])
        self.RP = pack_path(d["reference"])
        self.AT = pack_attitude(d["attitude"])
        self.n = geo.n_inputs
        self.method = int(alloc.kernel_id)
        opts = {**d["allocator"], **{k: v for k, v in alloc.options.items()
                                     if k in d["allocator"]}}
        self.AW, self.wu, self.wv = IN.allocator_vector(opts, self.n)
        self.need_pref = bool(self.method == AK.NULLSPACE or self.AW[IN.AW_PREF] != 0.0)
        self.s0 = M.hover_state(geo, d["initial"]["position"], d["initial"]["velocity"])
        if self.method == AK.GAIT:  # the gait's rows and schedules, after the loop's vector
            self.P = np.concatenate([self.P, GS.pack_gait(geo, d["gait"], self.s0)])
        self.columns = LP.columns(geo.n_rotors, geo.n_tilts)
        self.ctl = np.zeros(IN.N_CTL)
        self.ctl[IN.C_ADAPTIVE] = 1.0 if d["sim"]["method"] == "adaptive" else 0.0
        self.ctl[IN.C_RTOL], self.ctl[IN.C_ATOL] = d["sim"]["rtol"], d["sim"]["atol"]
        self.ctl[IN.C_MAX_STEPS] = d["sim"]["max_steps"]
        self.ctl[IN.C_H] = min(1e-6, d["sim"]["dt"])
        self.work = IN.workspace(len(self.s0), self.n)
        scale = self.work[-5]
        scale[:] = 1.0
        scale[M.S_W:M.S_W + geo.n_rotors] = max(self.P[M.Q_WHOVER], 1.0)
        # realism on: its own compiled run (off: the run below, untouched)
        self.real = RE.Realism(self, d) if RE.is_on(d) else None
        self.stiff = None
        if d["sim"]["method"] == "stiff":  # SciPy's Radau on the compiled field (.stiff)
            if self.real is not None:
                raise ConfigError("sim.method = stiff takes no realism keys (plant.*, motor.*, "
                                  "controller.rate/delay, noise.*, disturbance.*, fault.*); "
                                  "use sim.method = adaptive or ode3 with them")
            self.stiff = ST.StiffStepper(self, d["sim"]["rtol"], d["sim"]["atol"],
                                         d["sim"]["duration"])

    def start_state(self) -> np.ndarray:
        """The state a run starts from (the motor states appended when a lag is on)."""
        return (self.s0 if self.real is None else self.real.s0).copy()

    def advance(self, s, dt, step0, n_steps, every, out, row0, info) -> int:
        if self.stiff is not None:
            return self.stiff.advance(s, dt, step0, n_steps, every, out, row0, info)
        if self.real is not None:
            return self.real.advance(self, s, dt, step0, n_steps, every, out, row0, info)
        return IN.run(self.method, self.need_pref, self.P, self.RP, self.AT, self.AW,
                      self.wu, self.wv, s, dt, step0, n_steps, every, out, row0, info,
                      self.ctl, *self.work)

    def field(self, t: float, s: np.ndarray) -> tuple[np.ndarray, int]:
        """The closed loop's ds/dt at (t, s) and the allocation status."""
        w = self.work
        AW = self.AW.copy()
        AW[IN.AW_WARM] = 0.0
        ds = np.zeros(len(s))
        st = IN._stage(self.method, self.need_pref, float(t), np.ascontiguousarray(s, float),
                       self.P, self.RP, self.AT, AW, self.wu, self.wv, I.new_info(), False,
                       *w[:5], *w[5:12], np.zeros(self.n, dtype=np.int64), *w[13:21],
                       ds)
        return ds, int(st)


def dispatchers() -> list:
    """The compiled functions a run needs (for :mod:`tiltalloc.alloc.simulator.warm`)."""
    return [IN.run, IN._stage, G.solve_single]




def ode3_stable(z: complex) -> bool:
    """Whether dt lambda = z lies in ode3's (any 3-stage 3rd-order RK's) stability region."""
    return abs(1 + z + z * z / 2 + z ** 3 / 6) <= 1.0 + 1e-12


def _fastest_modes(run: Run3D, s: np.ndarray) -> np.ndarray:
    """Eigenvalues of the closed loop's Jacobian at (0, s), by central differences scaled
    to each state's size."""
    ns = len(s)
    Jac = np.zeros((ns, ns))
    for j in range(ns):
        h = 1e-7 * max(abs(s[j]), 1.0)
        sp, sm = s.copy(), s.copy()
        sp[j] += h
        sm[j] -= h
        Jac[:, j] = (run.field(0.0, sp)[0] - run.field(0.0, sm)[0]) / (2 * h)
    return np.linalg.eigvals(Jac)


def stiffness_warning(run: Run3D, dt: float) -> str:
    """One line when fixed-step ode3 at dt is past the stability limit of the fastest mode
    at the start, else ''."""
    lam = _fastest_modes(run, run.s0.copy())
    # a mode the loop damps, which ode3 at this dt amplifies (the neutral null-space modes
    # and the differencing's rounding, |Re| tiny, are no stability limit)
    bad = [z for z in lam if z.real < -1e-6 * abs(z) and not ode3_stable(z * dt)]
    if not bad:
        return ""
    z = min(bad, key=lambda v: v.real)
    lim = 2.51 / abs(z)
    return (f"sim.dt = {dt:g} s is past ode3's stability limit for the fastest mode at the "
            f"start (lambda = {z.real:.3g} 1/s" + (f" +- {abs(z.imag):.2g}j" if z.imag else "")
            + f", dt lambda = {dt * z.real:.3g}; "
            f"stable above about -2.5): the run mis-integrates it; use sim.method=adaptive or "
            f"sim.dt <= {lim:.2g}")


def simulate(sc, alloc: Allocator, progress: bool = False) -> Result3D:
    """Run a 3-D scenario with a built-in allocator (see :func:`tiltalloc.simulate`)."""
    run = Run3D(sc, alloc)
    sim = sc.data["sim"]
    h = sim["dt"]
    n_steps, ev = _check_size(sim["duration"], h, sim["every"], len(run.columns))
    notes = []
    if sim["method"] == "ode3":
        notes.append(stiffness_warning(run, h))
    out = np.zeros((n_steps // ev + 3, len(run.columns)))
    info = I.new_info()
    s = run.start_state()
    run.advance(s.copy(), h, 0, 0, ev, out, 0, info)  # compile (or load) outside the timing
    rows, wall = advance_in_chunks(
        lambda done, m, rows: run.advance(s, h, done, m, ev, out, rows, info), n_steps,
        CHUNK if sim["method"] == "ode3" else max(1, CHUNK // 20), h, info,
        _progress(n_steps, enabled=progress, desc=f"{sc.name}+{alloc.name}"))
    stop = Status(int(info[I.I_STOP]))
    if stop == Status.OK:
        if rows == 0 or out[rows - 1, 0] < n_steps * h - 0.5 * h:
            rows = run.advance(s, h, n_steps, -1, 1, out, rows, info)
        steps_done = n_steps
    else:
        steps_done = int(math.floor(info[I.I_STOP_T] / h + 1e-9))
    dropped = 0
    while rows > 0 and not np.all(np.isfinite(out[rows - 1])):
        rows -= 1
        dropped += 1
    stop_time, message = None, ""
    if stop != Status.OK:
        stop_time = float(info[I.I_STOP_T])
        why = _WHY[stop]
        if stop == Status.SINGULAR and run.method == AK.GAIT:
            C, names = GS.gait_rows(run.geometry)
            c = C @ s[M.S_W:M.S_W + run.n]
            why = ("the pinned system [J; C] of the gait lost rank (sigma_min / sigma_max "
                   "below allocator.rank_tol) at the state "
                   + ", ".join(f"{nm} = {v:.6g}" for nm, v in zip(names, c, strict=True))
                   + ", omega = " + ", ".join(f"{math.copysign(math.sqrt(abs(v)), v):.6g}"
                                              for v in s[M.S_W:M.S_W + run.geometry.n_rotors])
                   + " rad/s (the whole state: result.final_state)")
        if run.ctl[IN.C_TINY] == 2.0:
            why = (f"the adaptive integrator took more than {run.ctl[IN.C_MAX_STEPS]:.0f} "
                   f"steps in one output interval of {run.scenario.get('sim.dt'):g} s "
                   "(sim.max_steps: too stiff to integrate explicitly here; use sim.method = "
                   "stiff, another allocator or lower gains)")
        elif run.ctl[IN.C_TINY]:
            why = ("the adaptive step fell below 1e-14 s (too stiff to integrate explicitly "
                   "here: lower the gains, or check the geometry and its limits)")
        if run.stiff is not None and run.stiff.failure:
            why = f"{why} ({run.stiff.failure})"
        message = (f"run stopped at t = {stop_time:.4g} s: {why}; kept {rows} rows up "
                   "to there" + (f" ({dropped} row(s) with non-finite values left out)"
                                 if dropped else ""))
    message = "; ".join(filter(None, [message, *notes]))
    counters: dict[str, Any] = {
        "allocations": int(info[I.I_NALLOC]),
        "fallbacks": int(info[I.I_NFALLBACK]),
        "first_fallback_time": (None if info[I.I_FIRST_FALLBACK] < 0
                                else float(info[I.I_FIRST_FALLBACK])),
        "at_bound": int(info[I.I_NBOUND]),
        "time_at_limit": float(info[I.I_NLIMITED] * h),
        "first_limit_time": (None if info[I.I_FIRST_LIMIT] < 0
                             else float(info[I.I_FIRST_LIMIT])),
        "min_omega": (float(info[I.I_MIN_OMEGA]) if math.isfinite(info[I.I_MIN_OMEGA])
                      else None),
        "method": sim["method"],
        "accepted_steps": int(run.ctl[IN.C_ACCEPTED]),
        "rejected_steps": int(run.ctl[IN.C_REJECTED]),
    }
    return Result3D(sc, alloc.name or type(alloc).__name__, run.columns, out[:rows].copy(), h,
                    ev, n_steps, steps_done, wall, stop, stop_time, message, counters, True,
                    final_state=s.copy(), geometry=run.geometry)


