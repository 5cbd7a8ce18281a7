"""The scenario keys of the 3-D loop (design section 10), and the checks across keys.

The key table is plain data (field kind, range, unit, help, default) that
:mod:`tiltalloc.alloc.scenario` turns into its fields, as it does the planar table; the
``[[vehicle.rotor]]`` tables are checked by :func:`.geometry.geometry_from_section`.
"""

from __future__ import annotations

import math
from typing import Any

from ..allocators.general import MAX_N as MAX_INPUTS  # the inputs the allocators take
from ..errors import ConfigError
from .gait import check_section
from .geometry import MAX_ROTORS, geometry_from_section

__all__ = ["KEYS", "SECTION_LISTS", "check", "MAX_INPUTS"]

_POS = dict(lo=0.0, lo_open=True)
_ANY = -1  # a list of any length (checked against the geometry in check())

KEYS: dict[str, dict[str, Any]] = {
    "vehicle.mass": dict(kind="float", **_POS, unit="kg"),
    "vehicle.inertia": dict(kind="floats", length=3, **_POS, unit="kg m^2",
                            help="principal moments, body x y z"),
    "vehicle.k_f": dict(kind="float", **_POS, unit="N s^2",
                        help="thrust coefficient of the rotors that give none"),
    "vehicle.k_m": dict(kind="float", lo=0.0, unit="N m s^2",
                        help="drag-torque coefficient of the rotors that give none"),
    "reference.kind": dict(kind="str", choices=("fourier",)),
    "reference.period": dict(kind="float", **_POS, unit="s", default=2.0 * math.pi),
    "reference.centre": dict(kind="floats", length=3, unit="m", default=[0.0, 0.0, 0.0]),
    **{f"reference.{c}": dict(kind="floats", length=_ANY, unit="m", default=[0.0],
                              help=f"{c.replace('_', '(k Omega t) coefficients of ')}")
       for c in ("cos_x", "sin_x", "cos_y", "sin_y", "cos_z", "sin_z")},
    "reference.rotation": dict(kind="float", lo=-360.0, hi=360.0, unit="deg", default=0.0,
                               help="turns the path about the vertical through its start"),
    "attitude.kind": dict(kind="str", choices=("level", "fourier"), default="level",
                          help="level: R_d = I; fourier: rotation by phi(t) about axis"),
    "attitude.axis": dict(kind="floats", length=3, default=[0.0, 0.0, 1.0],
                          help="fixed axis of the attitude reference (normalised)"),
    "attitude.period": dict(kind="float", **_POS, unit="s", default=2.0 * math.pi),
    "attitude.cos": dict(kind="floats", length=_ANY, unit="rad", default=[0.0],
                         help="cos(k Omega t) coefficients of phi"),
    "attitude.sin": dict(kind="floats", length=_ANY, unit="rad", default=[0.0],
                         help="sin(k Omega t) coefficients of phi"),
    "controller.gains": dict(kind="floats", length=3, help="k1 k2 k3 of the position"),
    "controller.attitude_gains": dict(kind="floats", length=3,
                                      help="c1 c2 c3 of the attitude"),
    "controller.hold_gain": dict(kind="float", lo=0.0, unit="1/s", default=1.0,
                                 help="K_h of the preference u_p = -K_h (w - mean w, alpha)"),
    "controller.feedforward": dict(kind="str", choices=("exact", "shen"), default="exact",
                                   help="shen: drop the gyroscopic derivative from A's "
                                        "attitude rows, as Shen's simulator does"),
    "limits.omega_min": dict(kind="float", lo=0.0, unit="rad/s", default=0.0),
    "limits.omega_max": dict(kind="float", **_POS, allow_inf=True, unit="rad/s",
                             default=math.inf),
    "limits.rate_gain": dict(kind="float", **_POS, unit="1/s", default=10.0,
                             help="gamma of w' >= -gamma (w - omega_min^2)"),
    "limits.tilt_max": dict(kind="float", **_POS, allow_inf=True, unit="rad",
                            default=math.inf, help="bound on |alpha|"),
    "limits.tilt_rate": dict(kind="float", **_POS, allow_inf=True, unit="rad/s",
                             default=math.inf, help="bound on |alpha'|"),
    "initial.position": dict(kind="floats", length=3, unit="m", default=[0.0, 0.0, 0.0]),
    "initial.velocity": dict(kind="floats", length=3, unit="m/s", default=[0.0, 0.0, 0.0]),
    "sim.dt": dict(kind="float", lo=0.0, lo_open=True, hi=1.0, unit="s",
                   help="ode3 step; adaptive: the output interval"),
    "sim.duration": dict(kind="float", **_POS, unit="s"),
    "sim.every": dict(kind="int", lo=0, hi=1e18, default=0),
    "sim.method": dict(kind="str", choices=("ode3", "adaptive", "stiff"), default="adaptive",
                       help="fixed-step ode3, adaptive Dormand-Prince 5(4), or stiff (SciPy's "
                            "implicit Radau on the compiled field: slow, for loops too stiff "
                            "for the others)"),
    "sim.rtol": dict(kind="float", lo=1e-14, hi=1e-2, default=1e-9,
                     help="relative tolerance (adaptive)"),
    "sim.atol": dict(kind="float", lo=1e-16, hi=1.0, default=1e-9,
                     help="absolute tolerance, on the state scaled to hover (adaptive)"),
    # the built-in scenarios take < 100 steps in any output interval (their start's stiff
    # layer included): the budget stops a loop that would crawl (omni-hex + pinv: 1e5)
    "sim.max_steps": dict(kind="int", lo=1, hi=1e9, default=10_000,
                          help="adaptive steps allowed in one output interval (sim.dt); "
                               "past them the run stops, saying so"),
    "allocator.name": dict(kind="str", what="an allocator name (see allocators above)"),
    "allocator.epsilon": dict(kind="float", **_POS, default=1e-6),
    "allocator.weights": dict(kind="floats", length=_ANY, **_POS, default=[1.0],
                              help="W_u per input (w' then alpha'); one number: all"),
    "allocator.output_weights": dict(kind="floats", length=_ANY, **_POS, default=[1.0],
                                     help="W_v per output; one number: all six"),
    "allocator.use_preference": dict(kind="bool", default=False),
    "allocator.max_iter": dict(kind="int", lo=1, hi=1e6, default=100),
    "allocator.rank_tol": dict(kind="float", lo=1e-15, hi=1e-2, default=1e-10,
                               help="rank: singular values above rank_tol * sigma_max"),
    # the 3-D gait (issue 22; :mod:`.gait`): each null-space coordinate held at its start
    # value, or c(0) + sum_h cos[h] (cos(h W t) - 1) + sin[h] sin(h W t)
    "gait.period": dict(kind="float", **_POS, unit="s", default=2.0 * math.pi,
                        help="period of the gait's Fourier schedules"),
    "gait.gain": dict(kind="float", lo=0.0, unit="1/s", default=1.0,
                      help="K_g of the gait rows d = c_d' + K_g (c_d - C x)"),
    **{f"gait.{nm}_{c}": dict(kind="floats", length=_ANY, unit=u, default=[0.0],
                              help=f"{c}(k W t) coefficients of the {what} schedule "
                                   "(all 0: held at its start value)")
       for nm, u, what in (("alternating_tilt", "rad", "alternating tilt (a1-a2+a3-a4)/4"),
                           ("alternating_thrust", "rad^2/s^2",
                            "alternating thrust (w1-w2+w3-w4)/4"),
                           *((f"null{i}", "", f"null-space coordinate {i} (geometries "
                              "other than 4 tilting rotors)") for i in range(1, 11)))
       for c in ("cos", "sin")},
}


# --- realism (alloc/tilt3d/realism.py; the planar keys where they mean the same): all off ----
_NONNEG = dict(lo=0.0)
KEYS.update({
    "plant.mass": dict(kind="float", **_POS, unit="kg", default=None,
                       help="the plant's mass (left out: vehicle.mass)"),
    "plant.inertia": dict(kind="floats", length=3, **_POS, unit="kg m^2", default=None,
                          help="the plant's principal moments (left out: vehicle.inertia)"),
    "plant.k_f": dict(kind="floats", length=_ANY, **_POS, unit="N s^2", default=None,
                      help="the plant's thrust coefficient: a list of one (every rotor) "
                           "or one per rotor (left out: the controller's)"),
    "motor.time_constant": dict(kind="float", **_NONNEG, unit="s", default=0.0,
                                help="first-order lag from commanded to realised omega "
                                     "(0 = ideal motors)"),
    "motor.max_rate": dict(kind="float", **_POS, allow_inf=True, unit="rad/s^2",
                           default=math.inf, help="cap on |omega'| in the plant (inf = none)"),
    "fault.time": dict(kind="float", **_NONNEG, allow_inf=True, unit="s", default=math.inf,
                       help="time of the rotor fault (inf = none)"),
    "fault.propeller": dict(kind="int", lo=1, hi=MAX_ROTORS, default=1,
                            help="the failing rotor (1..rotors)"),
    "fault.kind": dict(kind="str", choices=("loss", "stuck"), default="loss",
                       help="loss: thrust (and so tilt effect) x effectiveness; stuck: w "
                            "and tilt held"),
    "fault.effectiveness": dict(kind="float", lo=0.0, hi=1.0, default=0.0,
                                help="thrust fraction left after a loss"),
    "fault.detection_delay": dict(kind="float", **_NONNEG, allow_inf=True, unit="s",
                                  default=0.0, help="when the controller learns of the "
                                                    "fault, after it (inf = never)"),
    "controller.rate": dict(kind="float", **_NONNEG, unit="Hz", default=0.0,
                            help="sampled controller with zero-order hold (0 = continuous); "
                                 "1/rate a whole multiple of sim.dt"),
    "controller.delay": dict(kind="int", **_NONNEG, hi=10_000, unit="samples", default=0,
                             help="delay of the controller's output (needs a rate)"),
    "noise.position": dict(kind="float", **_NONNEG, unit="m", default=0.0,
                           help="std of the measured position's noise (each axis)"),
    "noise.velocity": dict(kind="float", **_NONNEG, unit="m/s", default=0.0,
                           help="std of the measured velocity's noise (each axis)"),
    "noise.omega": dict(kind="float", **_NONNEG, unit="rad/s", default=0.0,
                        help="std of the measured rotor speeds' noise"),
    "noise.tilt": dict(kind="float", **_NONNEG, unit="rad", default=0.0,
                       help="std of the measured tilts' noise"),
    "noise.seed": dict(kind="int", lo=0, hi=2.0 ** 53, default=0,
                       help="seed of the noise (same seed, same run bit for bit)"),
    "disturbance.force": dict(kind="floats", length=3, unit="N", default=[0.0, 0.0, 0.0],
                              help="constant force on the plant, world frame"),
    "disturbance.torque": dict(kind="floats", length=3, unit="N m", default=[0.0, 0.0, 0.0],
                               help="constant torque on the plant, body frame"),
})

#: keys holding a list of tables rather than a value
SECTION_LISTS = {"vehicle": ("rotor",)}


def check(data: dict[str, Any]) -> None:
    """The checks that involve more than one key (after each key's own)."""
    geo = geometry_from_section(data["vehicle"])
    if geo.n_inputs > MAX_INPUTS:
        raise ConfigError(f"the rotor geometry has {geo.n_inputs} inputs ({geo.n_rotors} "
                          f"rotors, {geo.n_tilts} tilting): the allocators take at most "
                          f"{MAX_INPUTS} (a rotor's w', and alpha' for each one that tilts)")
    geo.check_full_rank()
    geo.hover()
    n = geo.n_inputs
    a = data["allocator"]
    for key, want in (("weights", n), ("output_weights", 6)):
        v = a[key]
        if len(v) == 1:
            a[key] = v * want
        elif len(v) != want:
            raise ConfigError(f"allocator.{key} has {len(v)} numbers: expected 1 or {want} "
                              f"(the {'inputs' if key == 'weights' else 'outputs'} of this "
                              "vehicle; rotor tables of your own keep the base's weights, so "
                              "give allocator.weights for them)")
    r = data["reference"]
    lens = {len(r[c]) for c in ("cos_x", "sin_x", "cos_y", "sin_y", "cos_z", "sin_z")}
    if len(lens - {1}) > 1:
        raise ConfigError("reference coefficient lists must have equal length (or one "
                          "number, 0 for none)")
    at = data["attitude"]
    if len({len(at["cos"]), len(at["sin"])} - {1}) > 1:
        raise ConfigError("attitude.cos and attitude.sin must have equal length")
    if not any(at["axis"]):
        raise ConfigError("attitude.axis must be a nonzero direction")
    check_section(geo, data["gait"])
    lim = data["limits"]
    if lim["omega_max"] <= lim["omega_min"]:
        raise ConfigError(f"limits.omega_max={lim['omega_max']:g} must exceed "
                          f"limits.omega_min={lim['omega_min']:g}")
    _check_start(geo.hover(), lim)
    _check_realism(data, geo)


def _check_start(w_hover, lim: dict[str, Any]) -> None:
    """The run starts at hover (w = omega^2 of :meth:`.geometry.Geometry.hover`, zero
    tilt): a hover speed outside the limits is bad input, as the planar initial.omega is
    (closed bounds; the tilt 0 is inside any limits.tilt_max > 0)."""
    lo, hi = float(lim["omega_min"]), float(lim["omega_max"])
    omega = [math.sqrt(max(float(w), 0.0)) for w in w_hover]
    for i, w in enumerate(omega, 1):
        if not lo <= w <= hi:
            side = (f"above limits.omega_max={hi:g}" if w > hi
                    else f"below limits.omega_min={lo:g}")
            raise ConfigError(f"the start (hover) needs omega{i} = {w:.6g} rad/s, {side}; "
                              f"expected limits that contain the hover speeds "
                              f"({', '.join(f'{x:.6g}' for x in omega)} rad/s)")


def _check_realism(data: dict[str, Any], geo) -> None:
    """The realism keys' checks that involve the geometry or other keys."""
    kf = data["plant"]["k_f"]
    if kf is not None and len(kf) not in (1, geo.n_rotors):
        raise ConfigError(f"plant.k_f has {len(kf)} numbers: expected 1 or {geo.n_rotors} "
                          "(one per rotor)")
    p = data["fault"]["propeller"]
    if p > geo.n_rotors:
        raise ConfigError(f"fault.propeller={p} is not valid: expected a rotor 1.."
                          f"{geo.n_rotors}")
    c, dt = data["controller"], data["sim"]["dt"]
    if c["rate"] > 0:
        n = 1.0 / (c["rate"] * dt)
        if abs(n - round(n)) > 1e-9 * max(n, 1.0) or round(n) < 1:
            raise ConfigError(f"controller.rate={c['rate']:g} is not valid: its period "
                              f"1/rate = {1.0 / c['rate']:g} s must be a whole multiple of "
                              f"sim.dt = {dt:g} s")
    if c["delay"] > 0 and not c["rate"] > 0:
        raise ConfigError(f"controller.delay={c['delay']} needs a sampled controller: set "
                          "controller.rate (Hz) too")
