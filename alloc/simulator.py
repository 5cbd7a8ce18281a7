"""Fixed-step Bogacki-Shampine (Simulink's ode3) simulation of a loop with an allocator.

Butcher tableau: c = (0, 1/2, 3/4), a21 = 1/2, a32 = 3/4, b = (2/9, 1/3, 4/9).  By default the
controller (problem + allocation) is evaluated at every stage, as Simulink does with
continuous blocks; ``sampled=True`` holds it over each step.

Built-in allocators run inside one compiled loop (numba, ``cache=True``); any other
:class:`~alloc.allocators.Allocator` runs in the same algorithm driven from Python, so a
user's method plugs in unchanged (only slower).  A run that becomes singular or non-finite
stops, and the result keeps every row computed up to that time and says when and why.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import loops as L
from ._jit import hot
from .allocators import kernel as K
from .allocators.base import AllocationProblem, Allocator, make_allocator
from .errors import ConfigError, SimulationError
from .loops import build_problem, plant, project
from .scenario import Scenario, load_scenario

__all__ = ["simulate", "SimulationResult", "COMMON_COLUMNS", "columns_for", "json_safe"]

COMMON_COLUMNS = ("t", "x", "y", "vx", "vy", "omega1", "omega2", "alpha", "x_ref", "y_ref",
                  "err")
MAX_AUTO_ROWS = 200_000
CHUNK_STEPS = 200_000

# info vector written by the kernels
I_NALLOC, I_NFALLBACK, I_FIRST_FALLBACK, I_NLIMITED, I_FIRST_LIMIT = 0, 1, 2, 3, 4
I_STOP, I_STOP_T, I_NBOUND, I_MIN_OMEGA = 5, 6, 7, 8
N_INFO = 9
STOP_NAMES = {0: "ok", K.SINGULAR: "singular", K.NONFINITE: "nonfinite"}


def columns_for(loop: L.Loop) -> tuple[str, ...]:
    extra = loop.input_names
    if loop.code == L.FL4:
        extra = extra + ("domega1", "domega2", "dalpha")
    return COMMON_COLUMNS + extra + ("split", "status")


# --- compiled pieces ----------------------------------------------------------------------

@hot
def _record(loop, t, s, u, status, P, ref, row):
    """Write one output row (see :func:`columns_for`); ref holds the reference at t."""
    row[0] = t
    row[1] = s[0]
    row[2] = s[1]
    row[3] = s[2]
    row[4] = s[3]
    if loop == L.GAIT:
        q1 = L.realised_q(u[0], P)
        q2 = L.realised_q(u[1], P)
        row[5] = math.sqrt(max(q1, 0.0))
        row[6] = math.sqrt(max(q2, 0.0))
        row[7] = P[L.P_OMEGA] * t / (1.0 - P[L.P_R])
        n_in = 2
    else:
        row[5] = s[4]
        row[6] = s[5]
        row[7] = s[6] if loop == L.FL3 else s[8]
        q1 = L._effective_q(s[4], P)
        q2 = L._effective_q(s[5], P)
        n_in = 3
    row[8] = ref[0, 0]
    row[9] = ref[0, 1]
    row[10] = math.hypot(ref[0, 0] - s[0], ref[0, 1] - s[1])
    for i in range(n_in):
        row[11 + i] = u[i]
    c = 11 + n_in
    if loop == L.FL4:
        row[c] = s[6]
        row[c + 1] = s[7]
        row[c + 2] = s[9]
        c += 3
    th = P[L.P_THETA]
    row[c] = math.atan2(math.sin(th) * (q1 - q2), math.cos(th) * (q1 + q2))
    row[c + 1] = status


@hot
def _at_limit(loop, s, u, status, P):
    if status == K.AT_BOUND:
        return True
    wmin = max(P[L.P_WMIN], 0.0)
    wmax = P[L.P_WMAX]
    for i in range(2):
        if loop == L.GAIT:
            if u[i] <= wmin * wmin * (1.0 + 1e-9) or u[i] >= wmax * wmax:
                return True
        else:
            w = s[4 + i]
            if w <= wmin + 1e-9 * (1.0 + wmin) or w >= wmax:
                return True
    return False


@hot
def _track_min_omega(loop, s, u, P, info):
    """Smallest propeller speed over every step (recorded rows may be decimated); for the
    gait loop the root of the omega^2 the plant realises (signed under ``none``)."""
    for i in range(2):
        if loop == L.GAIT:
            q = L.realised_q(u[i], P)
            w = math.copysign(math.sqrt(abs(q)), q)
        else:
            w = s[4 + i]
        if w < info[I_MIN_OMEGA]:
            info[I_MIN_OMEGA] = w


@hot
def _note_step(loop, t, s, u, st, P, info):
    """Per-step bookkeeping of both drivers: time at a limit and the smallest omega."""
    if _at_limit(loop, s, u, st, P):
        info[I_NLIMITED] += 1
        if info[I_FIRST_LIMIT] < 0.0:
            info[I_FIRST_LIMIT] = t
    _track_min_omega(loop, s, u, P, info)


@hot
def _count(status, t, info):
    info[I_NALLOC] += 1
    if status == K.FALLBACK:
        info[I_NFALLBACK] += 1
        if info[I_FIRST_FALLBACK] < 0.0:
            info[I_FIRST_FALLBACK] = t
    elif status == K.AT_BOUND:
        info[I_NBOUND] += 1


@hot
def _control(loop, method, t, s, P, AP, ref, B, nu, lo, hi, up, ws, iws, u):
    n = build_problem(loop, t, s, P, ref, B, nu, lo, hi, up)
    return K.allocate(method, n, B, nu, lo, hi, up, AP, ws, iws, u)


@hot
def _stage(loop, method, t, c, s, kin, sampled, P, AP, ref, B, nu, lo, hi, up, ws, iws, u, y,
           kout, info):
    """One inner ode3 stage: y = s + c kin, the controller at (t + c, y) unless sampled, and
    the plant's derivative into kout.  A stopping status is recorded in info."""
    for j in range(s.shape[0]):
        y[j] = s[j] + c * kin[j]
    st = K.OK
    if not sampled:
        st = _control(loop, method, t + c, y, P, AP, ref, B, nu, lo, hi, up, ws, iws, u)
        _count(st, t + c, info)
        if st >= K.SINGULAR:
            info[I_STOP] = st
            info[I_STOP_T] = t + c
            return st
    plant(loop, t + c, y, u, P, kout)
    return st


@hot
def run_compiled(loop, method, P, AP, s, t0, dt, step0, n_steps, every, sampled, out, row0,
                 info, ws, iws, ref, B, nu, lo, hi, up, u, k1, k2, k3, y):
    """Advance ``s`` in place by up to ``n_steps`` ode3 steps; return rows written so far.

    The work arrays after ``iws`` come from :func:`workspace` (the kernel allocates nothing).
    """
    ns = s.shape[0]
    rows = row0
    h = dt
    for i in range(n_steps):
        k = step0 + i
        t = t0 + k * h
        st = _control(loop, method, t, s, P, AP, ref, B, nu, lo, hi, up, ws, iws, u)
        _count(st, t, info)
        if st >= K.SINGULAR or k % every == 0:
            _record(loop, t, s, u, st, P, ref, out[rows])
            rows += 1
        if st >= K.SINGULAR:
            info[I_STOP] = st
            info[I_STOP_T] = t
            return rows
        _note_step(loop, t, s, u, st, P, info)
        plant(loop, t, s, u, P, k1)
        st = _stage(loop, method, t, 0.5 * h, s, k1, sampled, P, AP, ref, B, nu, lo, hi, up, ws,
                    iws, u, y, k2, info)
        if st >= K.SINGULAR:
            return rows
        st = _stage(loop, method, t, 0.75 * h, s, k2, sampled, P, AP, ref, B, nu, lo, hi, up,
                    ws, iws, u, y, k3, info)
        if st >= K.SINGULAR:
            return rows
        finite = True
        for j in range(ns):
            y[j] = s[j] + h * (2.0 / 9.0 * k1[j] + 1.0 / 3.0 * k2[j] + 4.0 / 9.0 * k3[j])
            if not math.isfinite(y[j]):
                finite = False
        if not finite:
            info[I_STOP] = K.NONFINITE
            info[I_STOP_T] = t + h
            return rows
        for j in range(ns):
            s[j] = y[j]
        project(loop, s, P)
    return rows


@hot
def record_final(loop, method, P, AP, s, t, out_row, ws, iws, ref, B, nu, lo, hi, up, u, k1,
                 k2, k3, y):
    """Evaluate the controller once at the end time and write its row."""
    st = _control(loop, method, t, s, P, AP, ref, B, nu, lo, hi, up, ws, iws, u)
    _record(loop, t, s, u, st, P, ref, out_row)
    return st


def workspace(n_state: int) -> tuple[np.ndarray, ...]:
    """Work arrays of the compiled loop: ref, B, nu, lo, hi, u_pref, u, k1, k2, k3, y."""
    return (np.zeros((5, 2)), np.zeros((2, 3)), np.zeros(2), np.zeros(3), np.zeros(3),
            np.zeros(3), np.zeros(3), np.zeros(n_state), np.zeros(n_state),
            np.zeros(n_state), np.zeros(n_state))


# --- the Python-driven loop (any Allocator) -----------------------------------------------

class _PythonStepper:
    """The same ode3 algorithm as :func:`run_compiled`, calling a Python allocator."""

    def __init__(self, loop: int, allocator: Allocator, P: np.ndarray):
        self.loop, self.alloc, self.P = loop, allocator, P
        self.ref = np.zeros((5, 2))
        self.B = np.zeros((2, 3))
        self.nu, self.lo, self.hi, self.up = (np.zeros(2), np.zeros(3), np.zeros(3),
                                              np.zeros(3))
        self.u = np.zeros(3)

    def control(self, t: float, s: np.ndarray) -> int:
        n = build_problem(self.loop, t, s, self.P, self.ref, self.B, self.nu, self.lo,
                          self.hi, self.up)
        prob = AllocationProblem(self.B[:, :n].copy(), self.nu.copy(), self.lo[:n].copy(),
                                 self.hi[:n].copy(), self.up[:n].copy(), t)
        res = self.alloc.allocate(prob)
        u = np.asarray(res.u, dtype=float)
        status = int(res.status)
        if u.shape != (n,) or not np.all(np.isfinite(u)):
            # a user's method returned something unusable: never integrate NaN
            status = K.NONFINITE
            u = np.zeros(n)
        self.u[:n] = u
        return status

    def run(self, s, t0, dt, step0, n_steps, every, sampled, out, row0, info) -> int:
        loop, P, u = self.loop, self.P, self.u
        k1, k2, k3 = (np.zeros_like(s) for _ in range(3))
        rows = row0
        h = dt
        for i in range(n_steps):
            k = step0 + i
            t = t0 + k * h
            st = self.control(t, s)
            _count(st, t, info)
            if st >= K.SINGULAR or k % every == 0:
                _record(loop, t, s, u, st, P, self.ref, out[rows])
                rows += 1
            if st >= K.SINGULAR:
                info[I_STOP], info[I_STOP_T] = st, t
                return rows
            _note_step(loop, t, s, u, st, P, info)
            plant(loop, t, s, u, P, k1)
            for c, kin, kout in ((0.5, k1, k2), (0.75, k2, k3)):
                y = s + c * h * kin
                if not sampled:
                    st = self.control(t + c * h, y)
                    _count(st, t + c * h, info)
                    if st >= K.SINGULAR:
                        info[I_STOP], info[I_STOP_T] = st, t + c * h
                        return rows
                plant(loop, t + c * h, y, u, P, kout)
            y = s + h * (2.0 / 9.0 * k1 + 1.0 / 3.0 * k2 + 4.0 / 9.0 * k3)
            if not np.all(np.isfinite(y)):
                info[I_STOP], info[I_STOP_T] = K.NONFINITE, t + h
                return rows
            s[:] = y
            project(loop, s, P)
        return rows

    def final(self, s, t, out_row) -> int:
        st = self.control(t, s)
        _record(self.loop, t, s, self.u, st, self.P, self.ref, out_row)
        return st


# --- result -------------------------------------------------------------------------------

@dataclass
class SimulationResult:
    """Time series of one run and what happened in it.

    ``data`` holds one row per recorded step with the columns ``columns`` (design section 9
    order, then the loop's inputs, ``split`` -- the angle of the net thrust from the mid
    line -- and the allocation ``status`` code).  ``status`` is ``"ok"``, ``"singular"`` or
    ``"nonfinite"``; on a stop, ``stop_time`` and ``message`` say when and why, and ``data``
    keeps every row up to that time.
    """

    scenario: Scenario
    allocator: str
    columns: tuple[str, ...]
    data: np.ndarray
    dt: float
    every: int
    n_steps: int
    steps_done: int
    wall_time: float
    status: str = "ok"
    stop_time: float | None = None
    message: str = ""
    counters: dict[str, Any] = field(default_factory=dict)
    compiled: bool = True

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[:, self.columns.index(name)]
        except ValueError:
            raise KeyError(f"no column {name!r}; columns: {', '.join(self.columns)}") from None

    @property
    def t(self) -> np.ndarray:
        return self["t"]

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def steps_per_second(self) -> float:
        return self.steps_done / self.wall_time if self.wall_time > 0 else math.inf

    @property
    def q1(self) -> np.ndarray:
        return self["omega1"] ** 2

    @property
    def q2(self) -> np.ndarray:
        return self["omega2"] ** 2

    def raise_for_status(self) -> SimulationResult:
        if not self.ok:
            raise SimulationError(self.message, self)
        return self

    def summary(self) -> dict[str, Any]:
        """The headline numbers of the run (what ``tiltalloc simulate`` prints)."""
        last = self.data[-1]
        col = {c: last[i] for i, c in enumerate(self.columns)}
        q1, q2 = col["omega1"] ** 2, col["omega2"] ** 2
        c = self.counters
        return {
            "scenario": self.scenario.name,
            "loop": self.scenario.loop.name,
            "allocator": self.allocator,
            "status": self.status,
            "stop_time": self.stop_time,
            "message": self.message,
            "t_end": float(col["t"]),
            "final_error": float(col["err"]),
            "max_error": float(np.max(self["err"])),
            "final_q1": float(q1),
            "final_q2": float(q2),
            "final_split_ratio": float(abs(q1 - q2) / (q1 + q2)) if q1 + q2 > 0 else 0.0,
            "final_split_angle": float(col["split"]),
            "min_omega": (c["min_omega"] if c.get("min_omega") is not None
                          else float(min(np.min(self["omega1"]), np.min(self["omega2"])))),
            "time_at_limit": c.get("time_at_limit", 0.0),
            "first_limit_time": c.get("first_limit_time"),
            "allocations": c.get("allocations", 0),
            "fallbacks": c.get("fallbacks", 0),
            "first_fallback_time": c.get("first_fallback_time"),
            "at_bound": c.get("at_bound", 0),
            "steps": self.steps_done,
            "wall_time": self.wall_time,
            "steps_per_second": self.steps_per_second,
            "compiled": self.compiled,
        }

    def to_csv(self, path: str | Path) -> Path:
        path = Path(path)
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(self.columns)
            for row in self.data:
                w.writerow([repr(float(v)) if i else f"{v:.10g}" for i, v in enumerate(row)])
        return path

    def to_json(self, path: str | Path | None = None, series: bool = True) -> dict[str, Any]:
        out = {"summary": self.summary(), "parameters": self.scenario.flat(),
               "overrides": self.scenario.overrides, "columns": list(self.columns)}
        if series:
            out["data"] = {c: self.data[:, i].tolist() for i, c in enumerate(self.columns)}
        out = json_safe(out)
        if path is not None:
            Path(path).write_text(json.dumps(out, indent=1, allow_nan=False))
        return out

    def plot(self, fig=None):
        """Trajectory, error, omega^2 and thrust direction (the paper's Fig. 7-10)."""
        from .plotting import plot_result

        return plot_result(self, fig=fig)


def json_safe(x):
    """Plain JSON types throughout; infinite parameters become the strings "inf"/"-inf"
    (a limit that is not set), NaN becomes None -- JSON has neither."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return [json_safe(v) for v in x.tolist()]
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return x


# --- driver -------------------------------------------------------------------------------

def simulate(scenario: str | Scenario = "fl3", allocator: str | Allocator | None = None, *,
             duration: float | None = None, dt: float | None = None, every: int | None = None,
             sampled: bool | None = None, overrides: list[str] | dict | None = None,
             progress: bool = False, compiled: bool | None = None) -> SimulationResult:
    """Run one scenario with one allocator.

    Parameters
    ----------
    scenario : str or Scenario
        ``"fl3"``, ``"gait"``, ``"fl4"``, a TOML path, or a loaded :class:`Scenario`.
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
    sc = load_scenario(scenario, None)
    sets: dict[str, Any] = {}
    if overrides:
        sc = sc.with_overrides(overrides)
    for key, val in (("sim.duration", duration), ("sim.dt", dt), ("sim.every", every),
                     ("controller.sampled", sampled)):
        if val is not None:
            sets[key] = val
    if isinstance(allocator, str):
        sets["allocator.name"] = allocator
    if sets:
        sc = sc.with_overrides(sets)
    loop = sc.loop
    alloc = make_allocator(allocator if isinstance(allocator, Allocator) else sc.allocator_name,
                           loop=loop.name, **sc.allocator_options())
    use_kernel = alloc.kernel_id is not None if compiled is None else compiled
    if use_kernel and alloc.kernel_id is None:
        raise ConfigError(f"allocator {alloc.name!r} has no compiled kernel; run it with "
                          "compiled=False")
    alloc.reset()

    h = sc.get("sim.dt")
    n_steps = max(1, int(round(sc.get("sim.duration") / h)))
    ev = sc.get("sim.every") or max(1, math.ceil(n_steps / MAX_AUTO_ROWS))
    n_rows = n_steps // ev + 2
    cols = columns_for(loop)
    out = np.zeros((n_rows + 1, len(cols)))
    info = np.zeros(N_INFO)
    info[I_FIRST_FALLBACK] = info[I_FIRST_LIMIT] = -1.0
    info[I_MIN_OMEGA] = np.inf
    P = sc.parameter_vector()
    s = sc.initial_state()
    sampled_flag = bool(sc.get("controller.sampled"))
    if use_kernel:
        AP = alloc.parameters()
        ws = np.zeros(64)
        iws = np.zeros(K.N_IWORK, dtype=np.int64)
        method = int(alloc.kernel_id)
        work = workspace(len(s))
    else:
        stepper = _PythonStepper(loop.code, alloc, P)

    if use_kernel:  # load (or compile) the kernel outside the timed part
        run_compiled(loop.code, method, P, AP, s, 0.0, h, 0, 0, ev, sampled_flag, out, 0, info,
                     ws, iws, *work)
    bar = _progress(n_steps, enabled=progress, desc=f"{sc.name}+{alloc.name}")
    rows = 0
    done = 0
    t0 = time.perf_counter()
    chunk = CHUNK_STEPS if use_kernel else 2_000
    try:
        while done < n_steps and info[I_STOP] == 0:
            m = min(chunk, n_steps - done)
            if use_kernel:
                rows = run_compiled(loop.code, method, P, AP, s, 0.0, h, done, m, ev,
                                    sampled_flag, out, rows, info, ws, iws, *work)
            else:
                rows = stepper.run(s, 0.0, h, done, m, ev, sampled_flag, out, rows, info)
            done += m
            if bar is not None:
                bar.update(m)
    except KeyboardInterrupt:
        info[I_STOP] = -1
        info[I_STOP_T] = (done) * h
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    stop = int(info[I_STOP])
    if stop == 0:
        t_end = n_steps * h
        if rows == 0 or out[rows - 1, 0] < t_end - 0.5 * h:
            if use_kernel:
                record_final(loop.code, method, P, AP, s, t_end, out[rows], ws, iws, *work)
            else:
                stepper.final(s, t_end, out[rows])
            rows += 1
        steps_done = n_steps
    else:
        steps_done = int(round(info[I_STOP_T] / h))

    status, stop_time, message = "ok", None, ""
    if stop != 0:
        stop_time = float(info[I_STOP_T])
        status = STOP_NAMES.get(stop, "interrupted")
        why = {
            "singular": "the effectiveness B became singular (B B^T not invertible: both "
                        "propellers near zero speed?)",
            "nonfinite": "the state or the virtual command became non-finite",
            "interrupted": "interrupted by the user",
        }[status]
        message = f"run stopped at t = {stop_time:.4g} s: {why}; kept {rows} rows up to there"
    counters = {
        "allocations": int(info[I_NALLOC]),
        "fallbacks": int(info[I_NFALLBACK]),
        "first_fallback_time": None if info[I_FIRST_FALLBACK] < 0 else info[I_FIRST_FALLBACK],
        "at_bound": int(info[I_NBOUND]),
        "time_at_limit": float(info[I_NLIMITED] * h),
        "first_limit_time": None if info[I_FIRST_LIMIT] < 0 else float(info[I_FIRST_LIMIT]),
        "min_omega": float(info[I_MIN_OMEGA]) if math.isfinite(info[I_MIN_OMEGA]) else None,
    }
    return SimulationResult(sc, alloc.name or type(alloc).__name__, cols, out[:rows].copy(), h,
                            ev, n_steps, steps_done, wall, status, stop_time, message, counters,
                            use_kernel)


def _progress(total: int, enabled: bool, desc: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", unit_scale=True, delay=2.0, leave=False)
