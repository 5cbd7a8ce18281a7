"""The compiled fixed-step Bogacki-Shampine (Simulink's ode3) loop and its bookkeeping.

Butcher tableau: c = (0, 1/2, 3/4), a21 = 1/2, a32 = 3/4, b = (2/9, 1/3, 4/9).  By default the
controller (problem + allocation) is evaluated at every stage, as Simulink does with
continuous blocks; ``controller.rate`` runs it every few steps, zero-order held, and
``controller.sampled`` holds it over each step.  The realism features
(:mod:`tiltalloc.alloc.loops.realism`) keep their state in the vector ``X``.  The kernels
allocate nothing: every work array comes from :func:`workspace`.

**One kernel per loop.**  The loop body is written once (:func:`_run`, :func:`_record_row`,
:func:`_note_step`) against a global ``L``, the loop's module (:attr:`LoopSpec.module`), and
:func:`kernels` compiles a copy of it per loop with ``L`` bound to that module.  A run of
FL3 then compiles only FL3 (numba's inliner copies every inlined callee's IR, so one kernel
holding all loops compiled each one's problem, plant and recorder together: 26 s where a
loop alone takes 5-9 s), and the loops' kernels can be compiled in parallel processes.
Each copy has its own qualified name, so numba caches it in its own file.
"""

from __future__ import annotations

import math
import types
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._jit import hot, inlined
from ..allocators import kernel as K
from ..loops import dispatch as D
from ..loops import realism as RL
from ..loops.base import split_angle
from ..loops.params import P_MEASURE, P_PERIOD, P_RECX, P_STEPX
from ..references import kernel as RK
from ..status import Status

__all__ = ["kernels", "LoopKernels", "run_compiled", "record_final", "workspace", "new_info",
           "count_allocation", "COMMON_COLUMNS",
           "REALISM_COLUMNS", "I_STOP", "I_STOP_T"]

COMMON_COLUMNS = ("t", "x", "y", "vx", "vy", "omega1", "omega2", "alpha", "x_ref", "y_ref",
                  "err")
#: columns a run with a motor lag, rate cap or fault adds (before split and status): the
#: speeds the loop commands, and the fault state (0 none, 1 failed, 2 failed and detected)
REALISM_COLUMNS = ("omega1_cmd", "omega2_cmd", "fault")

# info vector written by the kernels
I_NALLOC, I_NFALLBACK, I_FIRST_FALLBACK, I_NLIMITED, I_FIRST_LIMIT = 0, 1, 2, 3, 4
I_STOP, I_STOP_T, I_NBOUND, I_MIN_OMEGA = 5, 6, 7, 8
N_INFO = 9

_OK, _AT_BOUND, _FALLBACK = int(Status.OK), int(Status.AT_BOUND), int(Status.FALLBACK)
_STOPPING, _NONFINITE = int(Status.SINGULAR), int(Status.NONFINITE)


def new_info() -> np.ndarray:
    info = np.zeros(N_INFO)
    info[I_FIRST_FALLBACK] = info[I_FIRST_LIMIT] = -1.0
    info[I_MIN_OMEGA] = np.inf
    return info


# -- the loop body, written once; :func:`kernels` binds ``L`` (and the helpers) per loop ------
#: the loop's module in a per-loop copy of the templates below (see :func:`_specialise`)
L: Any = None
_row: Any = None   # the loop's compiled _record_row, in a copy of _run
_note: Any = None  # the loop's compiled _note_step, in a copy of _run


def _record_row(t, s, u, status, P, X, RP, ref, row):
    """Write one output row (see ``LoopSpec.columns``); ref holds the reference at t."""
    row[0] = t
    row[1] = s[0]
    row[2] = s[1]
    row[3] = s[2]
    row[4] = s[3]
    q1, q2 = L.record(t, s, u, P, X, RP, ref, row)
    row[8] = ref[0, 0]
    row[9] = ref[0, 1]
    row[10] = math.hypot(ref[0, 0] - s[0], ref[0, 1] - s[1])
    n = row.shape[0]
    if P[P_RECX] != 0.0:  # commanded speeds and the fault state (REALISM_COLUMNS)
        w1c, w2c = L.speeds(s, u, P)
        row[n - 5] = w1c
        row[n - 4] = w2c
        row[n - 3] = X[RL.X_FAULT_ON] + X[RL.X_DETECTED]
        q1, q2 = RL.thrust_q(q1, q2, X, P)
    row[n - 2] = split_angle(q1, q2, P)
    row[n - 1] = status


def _note_step(t, s, u, st, P, info):
    """Per-step bookkeeping of both drivers: time at a limit and the smallest omega."""
    if st == _AT_BOUND or L.at_limit(s, u, P):
        info[I_NLIMITED] += 1
        if info[I_FIRST_LIMIT] < 0.0:
            info[I_FIRST_LIMIT] = t
    w1, w2 = L.speeds(s, u, P)
    m = min(w1, w2)
    if m < info[I_MIN_OMEGA]:
        info[I_MIN_OMEGA] = m


@inlined
def count_allocation(status, t, info):
    info[I_NALLOC] += 1
    if status == _FALLBACK:
        info[I_NFALLBACK] += 1
        if info[I_FIRST_FALLBACK] < 0.0:
            info[I_FIRST_FALLBACK] = t
    elif status == _AT_BOUND:
        info[I_NBOUND] += 1


def _run(method, need_pref, P, X, RP, AP, s, t0, dt, step0, n_steps, every, out, row0,
         info, ws, iws, ref, B, nu, lo, hi, up, u, k1, k2, k3, y):
    """Advance ``s`` in place by up to ``n_steps`` ode3 steps; return rows written so far.

    ``n_steps = -1`` instead evaluates the controller once at ``t0 + step0 dt`` and writes
    its row (the end of a run): one compiled function serves both, so it is compiled once.
    The three stages share one body (the controller and plant appear once in the code).

    The controller runs at every stage (``P_PERIOD`` 0) or at every ``P_PERIOD``-th step,
    its output then held (``controller.sampled`` is a period of one step) and passed
    through the delay line; X is the realism state (:mod:`..loops.realism`).
    """
    ns = s.shape[0]
    rows = row0
    h = dt
    period = int(P[P_PERIOD])
    sampled = period != 0
    plain = not sampled and P[P_STEPX] == 0.0  # the paper's continuous controller
    end_row = n_steps < 0
    for i in range(1 if end_row else n_steps):
        k = step0 + i
        t = t0 + k * h
        for stage in range(3):
            if stage == 0:
                c = 0.0
                kin = k1  # unused at stage 0
                kout = k1
                for j in range(ns):
                    y[j] = s[j]
            elif stage == 1:
                c = 0.5 * h
                kin = k1
                kout = k2
            else:
                c = 0.75 * h
                kin = k2
                kout = k3
            if stage > 0:
                for j in range(ns):
                    y[j] = s[j] + c * kin[j]
            if stage == 0 or not sampled:
                go = True
                if stage == 0 and not plain:  # faults, the noise draw, is this a sample?
                    if P[P_STEPX] != 0.0:
                        w1c, w2c = L.speeds(y, u, P)
                        go = RL.begin_step(k, t, w1c, w2c, y, X, P)
                    else:
                        go = period <= 1 or k % period == 0
                if go:
                    # The controller: the problem from the measured state, then the
                    # allocator.  Written here, not as an inlined helper, and with one
                    # problem call: numba's inliner deep-copies an inlined callee's IR
                    # (blocks x variables) at every level, and this subtree -- the loop's
                    # problem and every allocator -- is the kernel's largest.
                    seen = y
                    if P[P_MEASURE] != 0.0:
                        seen = X[RL.X_M:RL.X_M + ns]
                        L.measure(y, X, P, seen)
                    n = L.build(t + c, seen, P, X, RP, ref, B, nu, lo, hi, up, need_pref)
                    if K.effectiveness_singular(n, B, AP[K.A_SING_TOL]) and K._finite2(nu):
                        # zero effectiveness stops the run for every method alike (an
                        # allocator asked on its own may still return its regularised
                        # answer, u = 0)
                        for j in range(n):
                            u[j] = 0.0
                        st = _STOPPING
                    else:
                        st = K.allocate(method, n, B, nu, lo, hi, up, AP, ws, iws, u)
                    if not end_row:  # the end-of-run row is no allocation of the run
                        count_allocation(st, t + c, info)
                    if sampled:  # through the delay line, held until the next sample
                        RL.deliver(k // period, X, P, u)
                        X[RL.X_STATUS] = st
                else:
                    st = int(X[RL.X_STATUS])
                if stage == 0 and (end_row or st >= _STOPPING or k % every == 0):
                    if sampled:
                        RK.evaluate(RP, t, 2, ref)  # a held step built no problem: ref is stale
                    _row(t, s, u, st, P, X, RP, ref, out[rows])
                    rows += 1
                if end_row:
                    return rows
                if st >= _STOPPING:
                    info[I_STOP] = st
                    info[I_STOP_T] = t + c
                    return rows
                if stage == 0:
                    _note(t, s, u, st, P, info)
            L.derivative(t + c, y, u, P, X, RP, ref, kout)  # ref: the memo of phi
        finite = True
        for j in range(ns):
            y[j] = s[j] + h * (2.0 / 9.0 * k1[j] + 1.0 / 3.0 * k2[j] + 4.0 / 9.0 * k3[j])
            if not math.isfinite(y[j]):
                finite = False
        if not finite:
            info[I_STOP] = _NONFINITE
            info[I_STOP_T] = t + h
            return rows
        for j in range(ns):
            s[j] = y[j]
        L.project(s, P)
    return rows


@dataclass(frozen=True)
class LoopKernels:
    """One loop's compiled pieces: the ode3 loop and the recorder's per-step helpers
    (numba dispatchers, callable from Python too)."""

    run: Any
    record_row: Any
    note_step: Any


_KERNELS: dict[int, LoopKernels] = {}


def _specialise(fn, suffix: str, **bound: Any):
    """A copy of the template ``fn`` whose globals bind ``bound`` (the loop's module ``L``,
    its helpers), named ``<fn>_<suffix>`` so that numba caches each copy in its own file
    (the cache index is keyed on the qualified name and the bytecode, not the globals)."""
    g = dict(fn.__globals__)
    g.update(bound)
    f = types.FunctionType(fn.__code__, g, f"{fn.__name__}_{suffix}", fn.__defaults__,
                           fn.__closure__)
    f.__qualname__ = f"{fn.__qualname__}_{suffix}"
    f.__doc__ = fn.__doc__
    return f


def kernels(loop) -> LoopKernels:
    """The compiled pieces of one loop (a :class:`LoopSpec` or its code), made on first use;
    numba compiles (or loads from its cache) each one at its first call."""
    k = _KERNELS.get(int(getattr(loop, "code", loop)))
    if k is None:
        spec = D.spec(loop)
        mod = D.loop_module(spec)
        row = inlined(_specialise(_record_row, spec.name, L=mod))
        note = inlined(_specialise(_note_step, spec.name, L=mod))
        run = hot(_specialise(_run, spec.name, L=mod, _row=row, _note=note))
        k = _KERNELS[spec.code] = LoopKernels(run, row, note)
    return k


def run_compiled(loop, method, *args):
    """Advance a run of ``loop`` (code or spec) by :func:`_run` (its arguments after the
    loop's); return the rows written so far."""
    return kernels(loop).run(method, *args)


def record_final(loop, method, need_pref, P, X, RP, AP, s, k, dt, out_row_index, out, info,
                 ws, iws, *work):
    """Evaluate the controller once at the end, step k (time k dt), and write its row (a
    sampled controller keeps its held output unless k is a sample); returns rows."""
    return kernels(loop).run(method, need_pref, P, X, RP, AP, s, 0.0, dt, k, -1, 1, out,
                             out_row_index, info, ws, iws, *work)


def workspace(n_state: int) -> tuple[np.ndarray, ...]:
    """Work arrays of the compiled loop: ref, B, nu, lo, hi, u_pref, u, k1, k2, k3, y.

    ``ref`` carries the memo rows of :mod:`..references.kernel` (NaN: nothing memoised)."""
    ref = np.zeros((RK.REF_ROWS, 2))
    ref[RK.MEMO:] = np.nan
    return (ref, np.zeros((2, 3)), np.zeros(2), np.zeros(3),
            np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(n_state), np.zeros(n_state),
            np.zeros(n_state), np.zeros(n_state))
