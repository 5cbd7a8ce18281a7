"""Running a scenario: :func:`simulate` and the Python-driven :class:`ClosedLoop`.

Built-in allocators run inside one compiled loop (numba, ``cache=True``); any other
:class:`~tiltalloc.alloc.allocators.Allocator` runs in the same algorithm driven from
Python (:meth:`ClosedLoop.run`), so a user's method plugs in unchanged, only slower.  A run
that becomes singular or non-finite stops, and the result keeps every row computed up to
that time and says when and why.
"""

from __future__ import annotations

import importlib
import math
import time
from typing import Any

import numpy as np
from tqdm import tqdm

from ..allocators import kernel as K
from ..allocators.base import AllocationProblem, Allocator, check_allocator_arg, make_allocator
from ..errors import ConfigError, shorten
from ..loops import dispatch as D
from ..loops import realism as RL
from ..loops.params import P_MEASURE, P_PERIOD, P_RECX, P_STEPX
from ..references import kernel as RK
from ..scenario import Scenario, load_scenario
from ..status import Status
from . import integrator as I
from .result import SimulationResult, run_outcome

__all__ = ["simulate", "ClosedLoop", "MAX_AUTO_ROWS", "MAX_STEPS", "MAX_ROWS", "MAX_BYTES",
           "check_size"]

MAX_AUTO_ROWS = 200_000
CHUNK_STEPS = 200_000
# Ceilings of one run (README "Limits"): past them a run is bad input, refused before it
# starts, with a message saying which option lowers it.
MAX_STEPS = 10**9
MAX_ROWS = 5 * 10**7
MAX_BYTES = 4 * 2**30


class ClosedLoop:
    """The full nonlinear closed loop of a scenario with an allocator, driven from Python.

    It composes the loop's problem, the allocator and the plant exactly as the compiled
    simulator does, so analyses evaluate the real loop and nothing of the controller is
    rewritten elsewhere.

    Parameters
    ----------
    scenario : Scenario
    allocator : str or Allocator, optional
        Default the scenario's ``allocator.name``.
    """

    def __init__(self, scenario: Scenario, allocator: str | Allocator | None = None):
        self.scenario = scenario
        self.loop = scenario.loop
        self._L = D.loop_module(self.loop)  # the loop's compiled pieces
        self._kernels = I.kernels(self.loop)  # its recorder's, for the Python-driven run
        self.P = scenario.parameter_vector()
        self.X = RL.new_state(self.P)
        self.RP = scenario.reference_parameters()
        check_allocator_arg(allocator, optional=True)
        if allocator is None or isinstance(allocator, str):
            allocator = make_allocator(allocator or scenario.allocator_name,
                                       loop=self.loop.name, **scenario.allocator_options())
        elif not isinstance(allocator, Allocator):
            make_allocator(allocator)  # raises the TypeError naming what is accepted
        self.allocator = allocator
        self.allocator.reset()
        self.ref = np.zeros((5, 2))
        self._refp = np.zeros((5, 2))
        self.B = np.zeros((2, 3))
        self.nu = np.zeros(2)
        self.lo, self.hi, self.up, self.u = (np.zeros(3) for _ in range(4))
        n_state = len(scenario.initial_state())
        self._ds = np.zeros(n_state)
        self._m = np.zeros(n_state)
        self._sing_tol = float(K.default_parameters()[K.A_SING_TOL])
        self.problems: list[str] = []

    @property
    def n_input(self) -> int:
        return self.loop.n_input

    def problem(self, t: float, s: np.ndarray, measured: bool = False) -> AllocationProblem:
        """The allocation problem the loop poses at (t, s); with ``measured``, from the state
        as the controller measures it (realised speeds, the current noise draw)."""
        s = np.asarray(s, dtype=float)
        if measured and self.P[P_MEASURE] != 0.0:
            self._L.measure(s, self.X, self.P, self._m)
            s = self._m
        n = self._L.build(float(t), s, self.P, self.X, self.RP, self.ref, self.B, self.nu,
                          self.lo, self.hi, self.up, True)
        return AllocationProblem(self.B[:, :n].copy(), self.nu.copy(), self.lo[:n].copy(),
                                 self.hi[:n].copy(), self.up[:n].copy(), float(t))

    def step_control(self, t: float, s: np.ndarray) -> Status:
        """Allocate at (t, s) into ``self.u``; return the status (never integrate NaN).
        The controller sees the measured state.

        The checks every method shares come first (non-finite problem, singular
        effectiveness: the compiled kernels make the same ones); a result the method
        returns that cannot be used -- not an :class:`AllocationResult`, ``u`` of the wrong
        shape or not finite, a status outside :class:`Status`, or an exception -- is a
        ``FALLBACK`` to the pseudo-inverse clipped to the bounds, and :attr:`problems`
        keeps the first message, naming the method.
        """
        prob = self.problem(t, s, measured=True)
        n = prob.n
        if not (np.all(np.isfinite(prob.B)) and np.all(np.isfinite(prob.nu))):
            self.u[:n] = np.clip(0.0, prob.lo, prob.hi) if np.all(prob.lo <= prob.hi) else 0.0
            return Status.NONFINITE
        if K.effectiveness_singular(n, np.ascontiguousarray(prob.B), self._sing_tol):
            self.u[:n] = 0.0
            return Status.SINGULAR
        why = ""
        try:
            res = self.allocator.allocate(prob)
        except (KeyboardInterrupt, SystemExit):
            raise
        except Exception as exc:  # noqa: BLE001 - a method's failure is a fallback
            res, why = None, f"raised {type(exc).__name__}: {exc}"
        status = Status.FALLBACK
        if not why:
            u = getattr(res, "u", None)
            code = getattr(res, "status", None)
            if res is None or u is None or code is None:
                why = f"returned {shorten(res, 40)}, not an AllocationResult"
            else:
                try:
                    # real numbers only: float() of a complex u drops its imaginary part
                    # and of strings parses them, either way not what the method returned
                    raw = np.asarray(u)
                    u = np.asarray(u, dtype=float) if raw.dtype.kind in "fiu" else None
                except (TypeError, ValueError):
                    u = raw = None
                if u is None and raw is not None and raw.dtype.kind not in "fiu":
                    why = f"returned u of dtype {raw.dtype}, expected real numbers"
                elif u is None or u.shape != (n,):
                    why = (f"returned u of shape {getattr(u, 'shape', '?')}, expected "
                           f"({n},)")
                elif not np.all(np.isfinite(u)):
                    # never integrate NaN: a non-finite input stops the run, as a non-finite
                    # state does (the message still names the method)
                    status = Status.NONFINITE
                    why = "returned a u that is not finite"
                elif (isinstance(code, bool) or not isinstance(code, (int, np.integer))
                      or int(code) not in _RESULT_CODES):
                    why = (f"returned status {shorten(code, 20)}, expected one of "
                           + ", ".join(f"{int(c)} ({c.label})" for c in _RESULT_CODES))
                else:
                    status = Status(int(code))
        if why and status == Status.NONFINITE:
            if not self.problems:
                who = self.allocator.name or type(self.allocator).__name__
                self.problems.append(f"allocator {who!r} {why} at t = {t:.6g} s")
            self.u[:n] = 0.0
            return status
        if why:
            if not self.problems:
                who = self.allocator.name or type(self.allocator).__name__
                self.problems.append(f"allocator {who!r} {why} at t = {t:.6g} s: used the "
                                     "pseudo-inverse clipped to the bounds (status fallback)")
            u = np.clip(np.linalg.pinv(prob.B) @ prob.nu, prob.lo, prob.hi)
            if not np.all(np.isfinite(u)):
                u = np.zeros(n)
        self.u[:n] = u
        return status

    def sample(self, k: int, t: float, s: np.ndarray, info: np.ndarray) -> Status:
        """The controller's work at the start of step k: what the compiled
        ``integrator.sample_control`` does, with this allocator."""
        P, X = self.P, self.X
        period = int(P[P_PERIOD])
        if P[P_STEPX] != 0.0:
            w1c, w2c = self._L.speeds(s, self.u, P)
            sample = RL.begin_step(k, t, w1c, w2c, s, X, P)
        else:
            sample = period <= 1 or k % period == 0
        if period == 0:
            st = self.step_control(t, s)
            I.count_allocation(int(st), t, info)
            return st
        if not sample:
            return Status(int(X[RL.X_STATUS]))
        st = self.step_control(t, s)
        I.count_allocation(int(st), t, info)
        RL.deliver(k // period, X, P, self.u)
        X[RL.X_STATUS] = int(st)
        return st

    def control(self, t: float, s: np.ndarray) -> tuple[np.ndarray, Status]:
        """Allocated inputs and status at (t, s)."""
        st = self.step_control(t, s)
        return self.u[:self.n_input].copy(), st

    def derivative(self, t: float, s: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The plant's state derivative at (t, s) under the inputs u."""
        uu = np.zeros(3)
        uu[:len(u)] = u
        self._L.derivative(float(t), np.asarray(s, dtype=float), uu, self.P, self.X, self.RP,
                           self._refp, self._ds)
        return self._ds.copy()

    def field(self, t: float, s: np.ndarray) -> np.ndarray:
        """State derivative of the closed loop at (t, s), controller evaluated there."""
        s = np.asarray(s, dtype=float)
        self.step_control(float(t), s)
        self._L.derivative(float(t), s, self.u, self.P, self.X, self.RP, self._refp,
                           self._ds)
        return self._ds.copy()

    # -- the ode3 algorithm of the compiled loop, calling a Python allocator ---------------
    def run(self, s, t0, dt, step0, n_steps, every, out, row0, info) -> int:
        L, ks, P, X, RP, u = self._L, self._kernels, self.P, self.X, self.RP, self.u
        k1, k2, k3 = (np.zeros_like(s) for _ in range(3))
        rows = row0
        h = dt
        sampled = P[P_PERIOD] != 0.0
        for i in range(n_steps):
            k = step0 + i
            t = t0 + k * h
            st = self.sample(k, t, s, info)
            if st >= Status.SINGULAR or k % every == 0:
                if sampled:
                    RK.evaluate(RP, t, 2, self.ref)
                ks.record_row(t, s, u, int(st), P, X, RP, self.ref, out[rows])
                rows += 1
            if st >= Status.SINGULAR:
                info[I.I_STOP], info[I.I_STOP_T] = int(st), t
                return rows
            ks.note_step(t, s, u, int(st), P, info)
            L.derivative(t, s, u, P, X, RP, self._refp, k1)
            for c, kin, kout in ((0.5, k1, k2), (0.75, k2, k3)):
                y = s + c * h * kin
                if not sampled:
                    st = self.step_control(t + c * h, y)
                    I.count_allocation(int(st), t + c * h, info)
                    if st >= Status.SINGULAR:
                        info[I.I_STOP], info[I.I_STOP_T] = int(st), t + c * h
                        return rows
                L.derivative(t + c * h, y, u, P, X, RP, self._refp, kout)
            y = s + h * (2.0 / 9.0 * k1 + 1.0 / 3.0 * k2 + 4.0 / 9.0 * k3)
            if not np.all(np.isfinite(y)):
                info[I.I_STOP], info[I.I_STOP_T] = int(Status.NONFINITE), t + h
                return rows
            s[:] = y
            L.project(s, P)
        return rows

    def final(self, s, k, t, out_row) -> int:
        st = self.sample(k, t, s, I.new_info())
        if self.P[P_PERIOD] != 0.0:
            RK.evaluate(self.RP, t, 2, self.ref)
        self._kernels.record_row(t, s, self.u, int(st), self.P, self.X, self.RP, self.ref,
                                 out_row)
        return int(st)


def simulate(scenario: str | Scenario = "fl3", allocator: str | Allocator | None = None, *,
             duration: float | None = None, dt: float | None = None, every: int | None = None,
             sampled: bool | None = None, overrides: list[str] | dict | None = None,
             progress: bool = False, compiled: bool | None = None) -> SimulationResult:
    """Run one scenario with one allocator.

    Parameters
    ----------
    scenario : str or Scenario
        A built-in name (``tiltalloc scenarios``), a TOML path, or a loaded :class:`Scenario`.
    allocator : str or Allocator, optional
        Registered name or an instance; default the scenario's ``allocator.name``.
    duration, dt, every, sampled : optional
        Override ``sim.duration``, ``sim.dt``, ``sim.every`` and ``controller.sampled``.
    overrides : list of ``"KEY=VALUE"`` or dict, optional
        Any scenario key (see ``tiltalloc scenarios``).
    progress : bool
        Show a progress bar on stderr when the run takes more than two seconds.
    compiled : bool, optional
        Force (``True``) or refuse (``False``) the compiled loop; default: compiled when the
        allocator has a kernel.

    Returns
    -------
    SimulationResult
    """
    check_allocator_arg(allocator, optional=True)  # TypeError, not a silent default
    for name, val in (("duration", duration), ("dt", dt), ("every", every)):
        # numbers, not text ("10" is --set's business); every a whole number
        if val is not None and (isinstance(val, bool) or not isinstance(
                val, (int, np.integer) if name == "every" else (int, float, np.number))):
            raise TypeError(f"{name} = {shorten(val)}: expected "
                            + ("an integer" if name == "every" else "a number") + " or None")
    if overrides is not None and (isinstance(overrides, (str, bytes))
                                  or not isinstance(overrides, (dict, list, tuple))):
        raise TypeError(f"overrides = {shorten(overrides)}: expected a dict or a list of "
                        "\"KEY=VALUE\" strings (a string is not split)")
    sc = load_scenario(scenario, None)
    # the caller's overrides, then the arguments': applied (and validated) once
    sets: list[Any] = list(overrides.items() if isinstance(overrides, dict)
                           else overrides or ())
    for key, val in (("sim.duration", duration), ("sim.dt", dt), ("sim.every", every),
                     ("controller.sampled", sampled)):
        if val is not None:
            sets.append((key, val))
    if isinstance(allocator, str):
        sets.append(("allocator.name", allocator))
    if sets:
        sc = sc.with_overrides(sets)
    loop = sc.loop
    alloc = make_allocator(allocator if isinstance(allocator, Allocator) else sc.allocator_name,
                           loop=loop.name, **sc.allocator_options())
    if loop.runner:  # a loop family with a simulator of its own (the 3-D loop)
        if compiled is False:
            raise ConfigError(f"the {loop.name} loop runs compiled only")
        alloc.reset()
        return importlib.import_module(loop.runner).simulate(sc, alloc, progress=progress)
    use_kernel = alloc.kernel_id is not None if compiled is None else compiled
    if use_kernel and alloc.kernel_id is None:
        raise ConfigError(f"allocator {alloc.name!r} has no compiled kernel; run it with "
                          "compiled=False")
    alloc.reset()

    h = sc.get("sim.dt")
    P = sc.parameter_vector()
    X = RL.new_state(P)
    cols = loop.columns(I.COMMON_COLUMNS, I.REALISM_COLUMNS if P[P_RECX] != 0.0 else ())
    n_steps, ev = _check_size(sc.get("sim.duration"), h, sc.get("sim.every"), len(cols))
    n_rows = n_steps // ev + 2
    out = np.zeros((n_rows + 1, len(cols)))
    info = I.new_info()
    RP = sc.reference_parameters()
    s = sc.initial_state()
    if use_kernel:
        AP = alloc.parameters()
        ws = np.zeros(64)
        iws = np.zeros(K.N_IWORK, dtype=np.int64)
        method = int(alloc.kernel_id)
        need_pref = bool(K.uses_preference(method, AP))
        work = I.workspace(len(s))
        # load (or compile) the kernel outside the timed part
        I.run_compiled(loop.code, method, need_pref, P, X, RP, AP, s, 0.0, h, 0, 0, ev,
                       out, 0, info, ws, iws, *work)
    else:
        stepper = ClosedLoop(sc, alloc)
    def advance(done: int, m: int, rows: int) -> int:
        if use_kernel:
            return I.run_compiled(loop.code, method, need_pref, P, X, RP, AP, s, 0.0, h, done,
                                  m, ev, out, rows, info, ws, iws, *work)
        return stepper.run(s, 0.0, h, done, m, ev, out, rows, info)

    rows, wall = advance_in_chunks(advance, n_steps, CHUNK_STEPS if use_kernel else 2_000, h,
                                   info, _progress(n_steps, enabled=progress,
                                                   desc=f"{sc.name}+{alloc.name}"))
    stop = Status(int(info[I.I_STOP]))
    if stop == Status.OK:
        t_end = n_steps * h
        if rows == 0 or out[rows - 1, 0] < t_end - 0.5 * h:
            if use_kernel:
                rows = I.record_final(loop.code, method, need_pref, P, X, RP, AP, s, n_steps, h,
                                      rows, out, info, ws, iws, *work)
            else:
                stepper.final(s, n_steps, t_end, out[rows])
                rows += 1
        steps_done = n_steps
    else:
        steps_done = int(round(info[I.I_STOP_T] / h))

    # A stop on a non-finite state keeps the last finite state: rows whose derived columns
    # overflowed (omega^2 of a huge omega, ...) are dropped, so no file gets nan or inf.
    dropped = 0
    while rows > 0 and not np.all(np.isfinite(out[rows - 1])):
        rows -= 1
        dropped += 1
    if dropped and stop == Status.OK:
        stop = Status.NONFINITE
        info[I.I_STOP_T] = out[rows, 0]
    stop, stop_time, message = run_outcome(stop, float(info[I.I_STOP_T]), cols, out[:rows],
                                           dropped)
    if not use_kernel and stepper.problems:
        message = "; ".join(filter(None, [message, *stepper.problems]))
    counters = {
        "allocations": int(info[I.I_NALLOC]),
        "fallbacks": int(info[I.I_NFALLBACK]),
        "first_fallback_time": (None if info[I.I_FIRST_FALLBACK] < 0
                                else info[I.I_FIRST_FALLBACK]),
        "at_bound": int(info[I.I_NBOUND]),
        "time_at_limit": float(info[I.I_NLIMITED] * h),
        "first_limit_time": None if info[I.I_FIRST_LIMIT] < 0 else float(info[I.I_FIRST_LIMIT]),
        "min_omega": (float(info[I.I_MIN_OMEGA]) if math.isfinite(info[I.I_MIN_OMEGA])
                      else None),
    }
    return SimulationResult(sc, alloc.name or type(alloc).__name__, cols, out[:rows].copy(), h,
                            ev, n_steps, steps_done, wall, stop, stop_time, message, counters,
                            use_kernel)


_RESULT_CODES = (Status.OK, Status.AT_BOUND, Status.FALLBACK, Status.SINGULAR,
                 Status.NONFINITE)


def check_size(sc: Scenario) -> None:
    """Refuse a run of ``sc`` past :data:`MAX_STEPS`, :data:`MAX_ROWS` or :data:`MAX_BYTES`
    (:class:`ConfigError`): what :func:`simulate` checks, for the commands that plan several
    runs (compare, sweep) to check before any of them starts."""
    P = sc.parameter_vector()
    cols = sc.loop.columns(I.COMMON_COLUMNS, I.REALISM_COLUMNS if P[P_RECX] != 0.0 else ())
    _check_size(sc.get("sim.duration"), sc.get("sim.dt"), sc.get("sim.every"), len(cols))


def _check_size(duration: float, dt: float, every: int, n_cols: int) -> tuple[int, int]:
    """Steps and recording interval of a run, refused past :data:`MAX_STEPS`,
    :data:`MAX_ROWS` or :data:`MAX_BYTES` (bad input, before any work)."""
    steps = duration / dt
    if not steps < MAX_STEPS + 0.5:  # also inf and nan
        raise ConfigError(f"sim.duration / sim.dt = {duration:g} / {dt:g} = {steps:.3g} steps "
                          f"exceeds the ceiling of {MAX_STEPS:.0e} steps; lower sim.duration "
                          "(--duration) or raise sim.dt (--dt)")
    n_steps = max(1, int(round(steps)))
    ev = int(every) if every else max(1, math.ceil(n_steps / MAX_AUTO_ROWS))
    ev = min(ev, n_steps)  # every beyond the run records its first and last rows only
    n_rows = n_steps // ev + 2
    n_bytes = (n_rows + 1) * n_cols * 8
    if n_rows > MAX_ROWS or n_bytes > MAX_BYTES:
        least = max(math.ceil(n_steps / MAX_ROWS), math.ceil(n_steps * n_cols * 8 / MAX_BYTES))
        raise ConfigError(f"recording every {ev} step(s) of {n_steps} steps gives {n_rows} rows "
                          f"({n_bytes / 2**30:.3g} GiB), beyond the ceiling of {MAX_ROWS:.0e} "
                          f"rows or {MAX_BYTES // 2**30} GiB; raise sim.every (--every) to at "
                          f"least {least}, or give 0 for automatic")
    return n_steps, ev


def advance_in_chunks(advance, n_steps: int, chunk: int, h: float, info: np.ndarray, bar
                      ) -> tuple[int, float]:
    """Run ``advance(done, m, rows) -> rows`` over ``n_steps`` in chunks of ``chunk`` until
    the run ends or stops (``info[I_STOP]``), updating the progress ``bar`` (or None); a
    Ctrl-C stops it as ``INTERRUPTED`` with every row kept.  Returns (rows, wall time)."""
    rows = done = 0
    t0 = time.perf_counter()
    try:
        while done < n_steps and info[I.I_STOP] == 0:
            m = min(chunk, n_steps - done)
            rows = advance(done, m, rows)
            done += m
            if bar is not None:
                bar.update(m)
    except KeyboardInterrupt:
        info[I.I_STOP] = int(Status.INTERRUPTED)
        info[I.I_STOP_T] = done * h
    finally:
        if bar is not None:
            bar.close()
    return rows, time.perf_counter() - t0


def _progress(total: int, enabled: bool, desc: str):
    if not enabled:
        return None
    return tqdm(total=total, desc=desc, unit="step", unit_scale=True, delay=2.0, leave=False)
