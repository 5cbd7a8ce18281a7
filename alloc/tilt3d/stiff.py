"""``sim.method = "stiff"``: the 3-D closed loop integrated by SciPy's Radau IIA (order 5,
implicit), for loops too stiff to step explicitly.

The explicit integrators (ode3, the adaptive Dormand-Prince pair) need a step below the
stability limit of the loop's fastest mode.  Some allocators make that mode very fast: on
``omni-hex``, ``pinv``'s minimum norm in raw units (w' in rad^2/s^3 next to alpha' in rad/s)
turns the alternating tilt into a stable mode of rate ~ -1e10 a 1/s at a lateral tilt a, so
the adaptive step collapses within milliseconds (``sim.min_step`` stops it).  An implicit
method has no such limit: its step follows the accuracy of the slow motion.

It steps the compiled closed-loop field (:meth:`.simulate.Run3D.field`: the same controller,
allocator and plant as the compiled runs) from Python, one persistent
:class:`scipy.integrate.Radau` over the whole run, and records the rows at the output times
from its dense output, with the compiled :func:`.loop.record`.  It is an ``advance`` of
:class:`.simulate.Run3D` (the same contract as the compiled run), so chunks, progress,
interrupts and stops are the driver's.  The quaternion is kept unit at every evaluation
(the field sees the rotation it stands for).  Realism keys are refused with it (they have a
compiled run of their own).  Cost: a Python call per field evaluation, ~100 times the
adaptive run's CPU per simulated second on the tilt-rotor circle; it is for the loops the
others cannot integrate.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..simulator import integrator as I
from ..status import Status
from . import integrate as IN
from . import loop as LP
from . import model as M

__all__ = ["StiffStepper"]

_STOPPING = int(Status.SINGULAR)


def _unit(s: np.ndarray) -> np.ndarray:
    q = s[M.S_Q:M.S_Q + 4]
    n = float(np.sqrt(q @ q))
    if n > 0.0 and np.isfinite(n):
        s = s.copy()
        s[M.S_Q:M.S_Q + 4] = q / n
    return s


class StiffStepper:
    """The ``advance`` of a :class:`.simulate.Run3D` with ``sim.method = "stiff"``."""

    def __init__(self, run: Any, rtol: float, atol: float, t_end: float):
        self.run = run
        self.rtol = rtol
        self.atol = atol * run.work[-5]  # atol on the state scaled to hover, as the others
        self.t_end = t_end
        self.solver = None
        self.evaluations = 0
        self.failure = ""  # why Radau gave up, for the run's message
        self.bad = 0  # the last stopping status the field met inside the solver

    def _f(self, t: float, y: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        ds, st = self.run.field(t, _unit(y))
        if st >= _STOPPING:  # singular or non-finite: let the solver see it fail
            self.bad = st
            ds[:] = np.nan
        return ds

    def _row(self, t: float, s: np.ndarray, out: np.ndarray, row: int) -> int:
        """Record the row at (t, s); its allocation status."""
        run = self.run
        _, st = run.field(t, s)
        w = run.work
        LP.record(t, s, w[10], st, run.P, run.RP, run.AT, w[0], w[1], w[2], out[row])
        return st

    def advance(self, s, dt, step0, n_steps, every, out, row0, info) -> int:
        rows = row0
        if n_steps < 0:  # the run's last row
            self._row(step0 * dt, s, out, rows)
            return rows + 1
        for k in range(step0, step0 + n_steps):
            t = k * dt
            if k % every == 0:
                st = self._row(t, s, out, rows)
                rows += 1
                if st >= _STOPPING:
                    info[I.I_STOP], info[I.I_STOP_T] = st, t
                    return rows
            if self.solver is None:
                from scipy.integrate import Radau  # deferred: scipy.integrate, only here

                self.solver = Radau(self._f, t, s.copy(), self.t_end + dt, rtol=self.rtol,
                                    atol=self.atol)
            sol = self.solver
            target = t + dt
            while sol.t < target and sol.status == "running":
                msg = sol.step()
                if sol.status == "failed" or not np.all(np.isfinite(sol.y)):
                    info[I.I_STOP] = self.bad or int(Status.NONFINITE)
                    info[I.I_STOP_T] = sol.t
                    self.failure = f"Radau gave up at t = {sol.t:.6g} s ({msg or 'non-finite'})"
                    return rows
                self.run.ctl[IN.C_ACCEPTED] += 1
            y = sol.dense_output()(target) if sol.t > target else sol.y
            s[:] = _unit(np.asarray(y, float))
        return rows
