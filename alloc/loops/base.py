"""What every loop spec declares, the parameter vector the kernels read, and shared pieces.

A :class:`LoopSpec` is static data plus two small methods: its state layout (named
indices), its inputs and the CSV columns it adds, how its initial state comes from the
scenario's ``[initial]`` table, and which scenario keys it reads.  Its compiled functions
live beside it in the loop's module (:attr:`LoopSpec.module`).

The kernels take the scenario as a flat vector ``P`` whose layout and packing are in
:mod:`tiltalloc.alloc.loops.params` (each loop's ``pack(scenario)``, :meth:`LoopSpec.pack`),
and the reference as its own vector ``RP`` (:mod:`tiltalloc.alloc.references.kernel`).
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._jit import inlined
from ..errors import ConfigError
from ..references import kernel as RK
from .params import P_CTH, P_KF, P_MASS, P_SAT, P_STH, P_WMAX, P_WMIN, SAT_CLIP

__all__ = ["LoopSpec", "LOOPS", "register_loop", "get_loop", "MOTOR_STATES"]

#: names of the two states a motor lag (``motor.time_constant > 0``) appends to a loop's state
MOTOR_STATES = ("omega1", "omega2")

@dataclass(frozen=True)
class LoopSpec:
    """Static description of one loop.

    Attributes
    ----------
    name, code : str, int
        The scenario's ``loop`` value and the integer that identifies it in parameter vectors
        and result files.
    order : int
        Relative degree of the position (3, 2 or 4): the number of gains.
    state_names, input_names : tuple of str
        Layout of the state vector and of the allocator's input vector.
    extra_columns : tuple of str
        CSV columns the loop adds after its inputs (before ``split`` and ``status``).
    initial_keys : tuple of str
        The ``[initial]`` keys that make up the state, in state order.
    reference_order : int
        Highest derivative of the reference the loop reads (its ``nu`` and preference).
    tilt_scheduled : bool
        True when the tilt is prescribed (the gait plan) rather than a state.
    split_order : int
        How the family of relative equilibria is laid out (read by the analyses): the state
        holds ``omega1, omega2`` and ``alpha`` with their first ``split_order - 1``
        derivatives (``domega1, domega2, dalpha``), and the input ``d^split_order alpha``
        (:attr:`tilt_input`); the split then obeys a flow of that order.  0: no family (the
        tilt is prescribed).
    module : str
        The module holding the loop's compiled pieces (``build``, ``derivative``,
        ``record``, ``measure``, ``speeds``, ``at_limit``, ``project``); the simulator
        compiles its kernel for the loop against them.  A loop module passes ``__name__``.
    keys : str
        A loop family with scenario keys of its own (the 3-D loop): the module holding its
        key table ``KEYS`` and its cross-key ``check(data)``; empty for the planar table.
    runner : str
        A loop family with a simulator of its own: the module whose
        ``simulate(scenario, allocator, progress)`` runs it; empty for the planar simulator.
    """

    name: str
    code: int
    order: int
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    extra_columns: tuple[str, ...]
    initial_keys: tuple[str, ...]
    reference_order: int
    tilt_scheduled: bool
    description: str
    split_order: int = 0
    module: str = ""
    keys: str = ""
    runner: str = ""
    index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "index", {n: i for i, n in enumerate(self.state_names)})

    @property
    def n_state(self) -> int:
        return len(self.state_names)

    @property
    def n_input(self) -> int:
        return len(self.input_names)

    @property
    def n_gains(self) -> int:
        return self.order

    @property
    def tilt_input(self) -> int | None:
        """Index of the input that sets ``d^split_order alpha`` (None without a family)."""
        if self.split_order == 0:
            return None
        return self.input_names.index("d" * self.split_order + "alpha")

    def family_names(self) -> tuple[list[str], list[str]]:
        """State names of the speed chain and of the tilt chain, lowest derivative first:
        ``(["omega", "domega"], ["alpha", "dalpha"])`` cut to :attr:`split_order` levels
        (the speed names without their propeller number)."""
        k = self.split_order
        return (["d" * i + "omega" for i in range(k)], ["d" * i + "alpha" for i in range(k)])

    def pack(self, scenario: Any) -> np.ndarray:
        """The kernels' parameter vector ``P`` of ``scenario`` (the loop module's ``pack``;
        the layout: :mod:`tiltalloc.alloc.loops.params`)."""
        return importlib.import_module(self.module).pack(scenario)

    def initial_values(self, s: np.ndarray) -> dict[str, Any]:
        """The ``[initial]`` table whose :meth:`initial_state` is ``s`` (its inverse)."""
        s = np.asarray(s, dtype=float)
        out: dict[str, Any] = {}
        i = 0
        for key in self.initial_keys:
            n = _INITIAL_SIZES.get(key, 1)
            out[key] = [float(v) for v in s[i:i + n]] if n > 1 else float(s[i])
            i += n
        return out

    def has(self, name: str) -> bool:
        """Whether ``name`` is a state of this loop (e.g. ``"alpha"``, ``"domega1"``)."""
        return name in self.index

    def state_layout(self, motor: bool = False) -> tuple[str, ...]:
        """The named state layout, with the motor states when a motor lag is on.

        With ``motor``, the loop's own propeller speeds become the *commanded* ones
        (``omega1_cmd``, ``omega2_cmd``: the integral of the loop's input) and the speeds the
        propellers really turn at are appended as ``omega1``, ``omega2`` -- the names of the
        CSV columns they are recorded in.
        """
        if not motor:
            return self.state_names
        own = tuple(f"{n}_cmd" if n in MOTOR_STATES else n for n in self.state_names)
        return own + MOTOR_STATES

    def initial_state(self, initial: dict[str, Any], motor: bool = False) -> np.ndarray:
        """The state vector from the scenario's ``[initial]`` table (motors start at
        ``initial.omega``, settled on their command)."""
        vals: list[float] = []
        for key in self.initial_keys:
            v = initial[key]
            vals.extend(v if isinstance(v, (list, tuple)) else [v])
        if motor:
            vals.extend(initial["omega"])
        return np.array(vals, dtype=float)

    def columns(self, common: tuple[str, ...], realism: tuple[str, ...] = ()
                ) -> tuple[str, ...]:
        """The CSV columns: the common ones, the inputs, the loop's extras, the realism
        columns (commanded speeds and fault state, when a motor or fault is on), split,
        status."""
        return common + self.input_names + self.extra_columns + realism + ("split", "status")


# entries per ``[initial]`` key (the rest are scalars)
_INITIAL_SIZES = {"position": 2, "velocity": 2, "omega": 2, "domega": 2}

LOOPS: dict[str, LoopSpec] = {}


def register_loop(spec: LoopSpec) -> LoopSpec:
    if not spec.module:
        raise ValueError(f"loop {spec.name!r} names no module for its compiled pieces")
    if spec.name in LOOPS or any(s.code == spec.code for s in LOOPS.values()):
        raise ValueError(f"loop {spec.name!r} (code {spec.code}) is registered already")
    LOOPS[spec.name] = spec
    return spec


def get_loop(name: str) -> LoopSpec:
    try:
        return LOOPS[name]
    except (KeyError, TypeError):
        raise ConfigError(f"unknown loop {name!r}; accepted: {', '.join(LOOPS)}") from None


# --- compiled pieces shared by the loops ----------------------------------------------------

@inlined
def thrust_columns(cphi, sphi, P):
    """(1/m) R(phi) J_theta e_i: the acceleration per unit q_i, along phi +- theta."""
    k = P[P_KF] / P[P_MASS]
    ct = P[P_CTH]
    st = P[P_STH]
    return (k * (cphi * ct - sphi * st), k * (sphi * ct + cphi * st),
            k * (cphi * ct + sphi * st), k * (sphi * ct - cphi * st))


@inlined
def effective_q(w, P):
    """Squared speed the propeller really produces under the plant's saturation model."""
    if P[P_SAT] == SAT_CLIP:
        w = min(max(w, 0.0), P[P_WMAX])
    return w * w


@inlined
def split_angle(q1, q2, P):
    """Angle of the net thrust from the mid line: tan d = tan theta (q1 - q2) / (q1 + q2)."""
    return math.atan2(P[P_STH] * (q1 - q2), P[P_CTH] * (q1 + q2))


@inlined
def speed_at_limit(w, P):
    """A propeller speed on (or past) omega_min or omega_max."""
    wmin = max(P[P_WMIN], 0.0)
    return w <= wmin + 1e-9 * (1.0 + wmin) or w >= P[P_WMAX]


@inlined
def flush_denormals(s):
    """Flush sub-1e-150 values to zero: a state decaying onto a bound (qp's rate bound
    approaches omega_min exponentially) would otherwise sink into denormal numbers, which
    slow every operation on them by two orders of magnitude."""
    for j in range(s.shape[0]):
        if abs(s[j]) < 1e-150:
            s[j] = 0.0


@inlined
def wrap_angle(x):
    return x - 2.0 * math.pi * math.floor(x / (2.0 * math.pi) + 0.5)


@inlined
def remember_mid_line(ref, phi, cphi, sphi):
    """Keep (phi, cos, sin) in the memo rows of ``ref`` (references.kernel.MEMO) for the
    plant derivative at the same state; a plain (5, 2) ``ref`` keeps nothing."""
    if ref.shape[0] > RK.MEMO:
        ref[RK.MEMO, 0] = phi
        ref[RK.MEMO, 1] = cphi
        ref[RK.MEMO + 1, 0] = sphi


@inlined
def planar_motion(phi, q1, q2, s, P, ref, ds):
    """ds[0:4] of the plant: the velocity, and the acceleration of the squared speeds q at
    mid line phi (cos/sin from the problem's memo when it was built at this phi)."""
    if ref.shape[0] > RK.MEMO and ref[RK.MEMO, 0] == phi:
        cphi = ref[RK.MEMO, 1]
        sphi = ref[RK.MEMO + 1, 0]
    else:
        cphi = math.cos(phi)
        sphi = math.sin(phi)
    c1x, c1y, c2x, c2y = thrust_columns(cphi, sphi, P)
    ds[0] = s[2]
    ds[1] = s[3]
    ds[2] = c1x * q1 + c2x * q2
    ds[3] = c1y * q1 + c2y * q2

