"""Invertibility maps: where a loop's allocation problem loses rank (issue 24, item 3).

Over a grid of two state coordinates (the rest of the state at the scenario's start, or at
values the caller pins), the map evaluates the loop's own decoupling matrix -- the planar
loops' ``B`` from :meth:`~tiltalloc.alloc.simulator.ClosedLoop.problem`, the 3-D loop's ``J``
from :func:`tiltalloc.alloc.tilt3d.model.affine_terms`, and for a ``gait`` the square pinned
system ``[J; C]`` its solve inverts -- and gives at each point:

- ``sigma_min`` and ``sigma_max`` of the *scaled* matrix: each input's column divided by its
  norm at the scenario's start state.  The 3-D thrust columns are ~1e-5 of the tilt columns in
  raw units; scaled, both count alike.  The scaling is one fixed diagonal for the whole map, so
  it moves no zero: the singular set is the raw matrix's.
- ``rank``: singular values above ``rank_tol * sigma_max`` (the loop's own tolerance: the 3-D
  ``allocator.rank_tol``, the planar pinv's ``det(G) <= tol tr(G)^2`` as a ratio sqrt(tol)).
- the **singular set**: grid points below full rank, and as curves, the zero contour of the
  normalised determinant (``det / prod |column|``, in [-1, 1]) when the problem is square
  once the columns that vanish on the whole map are dropped; a problem that is not square
  loses rank only where all its m x m minors vanish at once, generically at points: those are
  listed, not contoured.

Analytic cases the tests check (derivations in ``docs/theory/invertibility.md``): the planar
FL3 ``B`` is singular exactly where both propeller speeds are zero; the tilt-rotor's ``J``
keeps full rank while at most one rotor has zero thrust, because a rotor's thrust and tilt
columns span a plane that does not turn with its tilt (so neither the tilts nor the attitude
change its rank); it loses rank only where two rotors' tilt columns vanish (w = 0) and their
thrust columns meet a tilt condition, and always with three.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import contourpy  # matplotlib's own contouring
import numpy as np

from tiltalloc.alloc.allocators import kernel as K
from tiltalloc.alloc.errors import ConfigError
from tiltalloc.alloc.scenario import Scenario, resolve_scenario
from tiltalloc.alloc.simulator import ClosedLoop
from tiltalloc.alloc.tilt3d import gait as GS
from tiltalloc.alloc.tilt3d import loop as LP
from tiltalloc.alloc.tilt3d import model as M
from tiltalloc.alloc.tilt3d.geometry import geometry_from_section

__all__ = ["InvertibilityMap", "invertibility_map", "map_coordinates", "default_coordinates",
           "parse_map_spec", "GRID_MAX"]

#: grid points per axis accepted (the map evaluates the matrix at every point)
GRID_MAX = 401
_ANGLES_3D = ("roll", "pitch", "yaw")


@dataclass
class InvertibilityMap:
    """The rank and scaled singular values of a loop's allocation problem over a grid.

    ``sigma_min``, ``sigma_max``, ``rank`` and ``det`` are indexed ``[j, i]``: row j of the
    second coordinate ``y[j]``, column i of the first ``x[i]`` (matplotlib's order).
    """

    scenario: str
    allocator: str
    loop: str
    matrix: str
    coordinates: tuple[str, str]
    units: tuple[str, str]
    x: np.ndarray
    y: np.ndarray
    sigma_min: np.ndarray
    sigma_max: np.ndarray
    rank: np.ndarray
    full_rank: int
    rank_tol: float
    det: np.ndarray | None
    contours: list[np.ndarray]
    contour_of: str
    pinned: dict[str, float] = field(default_factory=dict)
    dropped: tuple[str, ...] = ()

    @property
    def singular_points(self) -> np.ndarray:
        """(k, 2) grid points where the rank is below full."""
        j, i = np.nonzero(self.rank < self.full_rank)
        return np.column_stack([self.x[i], self.y[j]])

    def lines(self) -> list[str]:
        """The summary lines ``analyze`` prints."""
        a, b = self.coordinates
        n_sing = int(np.sum(self.rank < self.full_rank))
        ratio = self.sigma_min / np.where(self.sigma_max > 0, self.sigma_max, 1.0)
        at = "".join(f", {k} = {v:g}" for k, v in self.pinned.items())
        out = [f"  map over {a} [{self.units[0]}] x {b} [{self.units[1]}], "
               f"{len(self.x)} x {len(self.y)} points, {self.matrix}, the rest of the state "
               f"at the start{at}",
               f"  scaled sigma_min  {np.min(self.sigma_min):.4g} .. "
               f"{np.max(self.sigma_min):.4g} (sigma_min / sigma_max "
               f"{np.min(ratio):.3g} .. {np.max(ratio):.3g})"]
        if n_sing:
            pts = self.singular_points
            out.append(f"  singular          {n_sing} grid points below rank "
                       f"{self.full_rank} (rank_tol {self.rank_tol:.0e}), e.g. {a} = "
                       f"{pts[0, 0]:.4g}, {b} = {pts[0, 1]:.4g}")
        else:
            out.append(f"  singular          no grid point below rank {self.full_rank} "
                       f"(rank_tol {self.rank_tol:.0e})")
        n_pts = sum(len(c) for c in self.contours)
        out.append(f"  singular curves   {len(self.contours)} ({self.contour_of}; "
                   f"{n_pts} points)" if self.contours else
                   f"  singular curves   none ({self.contour_of})")
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "allocator": self.allocator, "loop": self.loop,
                "matrix": self.matrix, "coordinates": list(self.coordinates),
                "units": list(self.units), "pinned": dict(self.pinned),
                "dropped_columns": list(self.dropped),
                "grid": {self.coordinates[0]: self.x.tolist(),
                         self.coordinates[1]: self.y.tolist()},
                "sigma_min": self.sigma_min.tolist(), "sigma_max": self.sigma_max.tolist(),
                "rank": self.rank.tolist(), "full_rank": self.full_rank,
                "rank_tol": self.rank_tol,
                "det": None if self.det is None else self.det.tolist(),
                "contour_of": self.contour_of,
                "contours": [c.tolist() for c in self.contours],
                "singular_points": self.singular_points.tolist(),
                "scaling": "each input's column divided by its norm at the scenario's start"}

    def plot(self, ax=None):
        """log10 sigma_min / sigma_max as colour, the singular curves and points on top."""
        import matplotlib.pyplot as plt  # deferred: matplotlib

        if ax is None:
            _, ax = plt.subplots(figsize=(5.5, 4.2), layout="constrained")
        ratio = self.sigma_min / np.where(self.sigma_max > 0, self.sigma_max, 1.0)
        z = np.log10(np.maximum(ratio, 1e-16))
        mesh = ax.pcolormesh(self.x, self.y, z, shading="nearest", cmap="viridis")
        ax.figure.colorbar(mesh, ax=ax, label="log10 σ_min / σ_max (scaled)")
        for k, c in enumerate(self.contours):
            ax.plot(c[:, 0], c[:, 1], color="tab:red", lw=1.5,
                    label="singular set" if k == 0 else None)
        pts = self.singular_points
        if len(pts) and not self.contours:
            ax.plot(pts[:, 0], pts[:, 1], "x", color="tab:red", ms=6, label="rank < full")
        ax.set_xlabel(f"{self.coordinates[0]} [{self.units[0]}]")
        ax.set_ylabel(f"{self.coordinates[1]} [{self.units[1]}]")
        ax.set_title(f"{self.scenario} + {self.allocator}: {self.matrix}", fontsize=9)
        if self.contours or len(pts):
            ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.14), fontsize=8, frameon=False)
        return ax


# --- the state coordinates ---------------------------------------------------------------------

def _is_3d(sc: Scenario) -> bool:
    return bool(sc.loop.runner)


def map_coordinates(sc: Scenario) -> dict[str, str]:
    """The coordinates a map of this scenario's loop accepts, with their units."""
    if _is_3d(sc):
        geo = geometry_from_section(sc.data["vehicle"])
        out = {a: "rad" for a in _ANGLES_3D}
        out.update({f"omega{i + 1}": "rad/s" for i in range(geo.n_rotors)})
        out.update({f"alpha{i + 1}": "rad" for i in range(geo.n_tilts)})
        return out
    units = {"x": "m", "y": "m", "vx": "m/s", "vy": "m/s", "omega1": "rad/s",
             "omega2": "rad/s", "domega1": "rad/s^2", "domega2": "rad/s^2", "alpha": "rad",
             "dalpha": "rad/s"}
    out = {"t": "s"}
    out.update({n: units.get(n, "") for n in sc.loop.state_names})
    return out


def default_coordinates(sc: Scenario) -> tuple[str, str]:
    """The map ``analyze`` draws without ``--map``: the planar FL loops over both propeller
    speeds (singular at 0, 0), the planar gait over time and x (its B depends on neither: a
    constant map), the 3-D loop over two opposite rotors' speeds (with a gait: over two tilts,
    where the pinned system's singular set lies)."""
    if _is_3d(sc):
        if sc.allocator_name == "gait":
            return ("alpha1", "alpha2")
        geo = geometry_from_section(sc.data["vehicle"])
        return ("omega1", f"omega{geo.n_rotors // 2 + 1}")
    if "omega1" in sc.loop.state_names:
        return ("omega1", "omega2")
    return ("t", "x")


def _start_scale(sc: Scenario, name: str, s0: np.ndarray, index: dict[str, int]) -> float:
    if name.startswith("omega"):
        if _is_3d(sc):
            n_rot = sum(1 for k in index if k.startswith("omega"))
            w = s0[M.S_W:M.S_W + n_rot]
            return float(max(np.max(np.sqrt(np.abs(w))), 1.0))
        return float(max(abs(s0[index["omega1"]]), abs(s0[index["omega2"]]), 1.0))
    return 1.0


def _default_range(sc: Scenario, name: str, s0: np.ndarray, index) -> tuple[float, float]:
    """Speeds from minus to plus the start's largest speed (0 on the grid with an odd
    count); angles over a turn; time over the reference's period; the rest +-10 units."""
    if name.startswith("omega") or name.startswith("domega"):
        w = _start_scale(sc, "omega1" if name.startswith("domega") else name, s0, index)
        return (-w, w)
    if name in ("alpha", *_ANGLES_3D) or name.startswith("alpha"):
        return (-math.pi, math.pi)
    if name == "t":
        period = float(getattr(sc.reference, "period", 2 * math.pi) or 2 * math.pi)
        return (0.0, period)
    return (-10.0, 10.0)


def parse_map_spec(text: str, accepted: dict[str, str]) -> tuple[list[str], dict[str, tuple]]:
    """``"A[=lo:hi],B[=lo:hi]"`` -> (names, ranges); ConfigError naming what is accepted."""
    parts = [p.strip() for p in str(text).split(",")]
    names, ranges = [], {}
    for p in parts:
        name, _, rng = p.partition("=")
        name = name.strip()
        if name not in accepted:
            raise ConfigError(f"--map: unknown coordinate {name!r}; this loop accepts "
                              f"{', '.join(accepted)}")
        names.append(name)
        if rng:
            lo, sep, hi = rng.partition(":")
            try:
                lo_f, hi_f = float(lo), float(hi)
            except ValueError:
                lo_f = hi_f = math.nan
            if not sep or not (math.isfinite(lo_f) and math.isfinite(hi_f)) or lo_f >= hi_f:
                raise ConfigError(f"--map: {p!r} is not NAME=LO:HI with finite LO < HI")
            ranges[name] = (lo_f, hi_f)
    if len(names) != 2 or names[0] == names[1]:
        raise ConfigError(f"--map takes two different coordinates, A,B or A=LO:HI,B=LO:HI "
                          f"(got {text!r}); this loop accepts {', '.join(accepted)}")
    return names, ranges


# --- the matrices ------------------------------------------------------------------------------

class _Planar:
    def __init__(self, sc: Scenario):
        self.cl = ClosedLoop(sc)
        self.s0 = np.asarray(sc.initial_state(), dtype=float)
        self.index = dict(sc.loop.index)
        self.inputs = tuple(sc.loop.input_names)
        self.rank_tol = math.sqrt(float(K.default_parameters()[K.A_SING_TOL]))
        self.label = f"B ({2} x {len(self.inputs)})"

    def state(self, values: dict[str, float]) -> tuple[float, np.ndarray]:
        s = self.s0.copy()
        t = 0.0
        for k, v in values.items():
            if k == "t":
                t = v
            else:
                s[self.index[k]] = v
        return t, s

    def matrix(self, values: dict[str, float]) -> np.ndarray:
        t, s = self.state(values)
        return self.cl.problem(t, s).B

    def pinned_rows(self) -> None:
        return None  # the planar gait's B is square already


class _Loop3D:
    def __init__(self, sc: Scenario):
        self.geo = geo = geometry_from_section(sc.data["vehicle"])
        self.P = LP.pack(sc)
        d = sc.data
        self.s0 = M.hover_state(geo, d["initial"]["position"], d["initial"]["velocity"])
        self.nr, self.nt = geo.n_rotors, geo.n_tilts
        self.inputs = tuple([f"dw{i + 1}" for i in range(self.nr)]
                            + [f"dalpha{i + 1}" for i in range(self.nt)])
        self.index = {f"omega{i + 1}": M.S_W + i for i in range(self.nr)}
        self.index.update({f"alpha{i + 1}": M.S_W + self.nr + i for i in range(self.nt)})
        self.rank_tol = float(sc.get("allocator.rank_tol"))
        self.C = None
        if sc.allocator_name == "gait":
            self.C, _ = GS.gait_rows(geo)
        n = geo.n_inputs
        self.label = (f"[J; C] ({6 + self.C.shape[0]} x {n}), the gait's pinned system"
                      if self.C is not None else f"J (6 x {n})")

    def state(self, values: dict[str, float]) -> tuple[float, np.ndarray]:
        s = self.s0.copy()
        rpy = [0.0, 0.0, 0.0]
        for k, v in values.items():
            if k in _ANGLES_3D:
                rpy[_ANGLES_3D.index(k)] = v
            elif k.startswith("omega"):
                s[self.index[k]] = v * abs(v)  # the state holds the signed square w
            else:
                s[self.index[k]] = v
        if any(rpy):
            s[M.S_Q:M.S_Q + 4] = _quaternion_zyx(*rpy)
        return 0.0, s

    def matrix(self, values: dict[str, float]) -> np.ndarray:
        _, s = self.state(values)
        return M.affine_terms(self.P, s)[1]

    def pinned_rows(self) -> np.ndarray | None:
        """The gait's rows C (k x n) on the inputs, or None."""
        return self.C


def _quaternion_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


# --- the map -----------------------------------------------------------------------------------

def invertibility_map(scenario, allocator: str | None = None,
                      coordinates: tuple[str, str] | list[str] | str | None = None,
                      ranges: dict[str, tuple[float, float]] | None = None,
                      points: int = 61, pinned: dict[str, float] | None = None
                      ) -> InvertibilityMap:
    """The invertibility map of a scenario's loop (module docstring).

    Parameters
    ----------
    scenario : str, Path or Scenario
    allocator : str, optional
        Default the scenario's; ``gait`` maps the gait's square pinned system.
    coordinates : (str, str) or "A,B" or "A=LO:HI,B=LO:HI", optional
        Two of :func:`map_coordinates`; default :func:`default_coordinates`.
    ranges : dict, optional
        ``{name: (lo, hi)}``; default speeds +- the start's largest, angles +-pi.
    points : int
        Grid points per axis (3 .. ``GRID_MAX``; odd puts 0 on a symmetric range).
    pinned : dict, optional
        Other coordinates set away from the start for the whole map (e.g. two rotors'
        ``omega`` = 0 for a map over their tilts).
    """
    sc = resolve_scenario(scenario, allocator)
    accepted = map_coordinates(sc)
    ranges = dict(ranges or {})
    if coordinates is None:
        names = list(default_coordinates(sc))
    elif isinstance(coordinates, str):
        names, more = parse_map_spec(coordinates, accepted)
        ranges.update(more)
    else:
        names = [str(c) for c in coordinates]
        parse_map_spec(",".join(names), accepted)
    if not isinstance(points, int | np.integer) or isinstance(points, bool) \
            or not 3 <= points <= GRID_MAX:
        raise ConfigError(f"the map's points per axis must be an integer in 3 .. {GRID_MAX} "
                          f"(got {points!r})")
    pinned = {str(k): float(v) for k, v in (pinned or {}).items()}
    for k, v in pinned.items():
        if k not in accepted or k in names:
            raise ConfigError(f"--map-at: {k!r} is not another coordinate of this loop; it "
                              f"accepts {', '.join(c for c in accepted if c not in names)}")
        if not math.isfinite(v):
            raise ConfigError(f"--map-at: {k} = {v} is not finite")
    sys_ = _Loop3D(sc) if _is_3d(sc) else _Planar(sc)
    axes = []
    for nm in names:
        lo, hi = ranges.get(nm) or _default_range(sc, nm, sys_.s0, sys_.index)
        axes.append(np.linspace(lo, hi, points))
    x, y = axes
    # the fixed column scale: each input's column norm of the effectiveness at the start
    # (pins applied); a gait's pinned rows C, in those scaled inputs, are scaled to unit norm
    # (row scales, like the column scale, move no zero)
    M0 = sys_.matrix(dict(pinned))
    scale = np.linalg.norm(M0, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    C = sys_.pinned_rows()
    if C is not None:
        C = C / scale
        C = C / np.linalg.norm(C, axis=1)[:, None]
        M0 = np.vstack([M0, C])
    mats = np.empty((len(y), len(x), *M0.shape))
    for j, yv in enumerate(y):
        for i, xv in enumerate(x):
            Mji = sys_.matrix({**pinned, names[0]: xv, names[1]: yv}) / scale
            mats[j, i] = Mji if C is None else np.vstack([Mji, C])
    if not np.all(np.isfinite(mats)):
        raise ConfigError("the map's range reaches states where the decoupling matrix is not "
                          "finite; narrow the range")
    sv = np.linalg.svd(mats, compute_uv=False)
    m, n = M0.shape
    full = min(m, n)
    smax = sv[..., 0]
    smin = sv[..., full - 1]
    rank = np.sum(sv > sys_.rank_tol * smax[..., None], axis=-1)
    rank = np.where(smax > 0, rank, 0)
    # columns zero on the whole map cannot give rank anywhere: drop them for the determinant
    alive = np.any(np.abs(mats) > 0, axis=(0, 1, 2))
    dropped = tuple(nm for nm, a in zip(sys_.inputs, alive, strict=True) if not a)
    det = None
    if int(alive.sum()) == m:
        sq = mats[..., alive]
        norms = np.prod(np.linalg.norm(sq, axis=-2), axis=-1)
        det = np.where(norms > 0, np.linalg.det(sq) / np.where(norms > 0, norms, 1.0), 0.0)
        contours = _contours(x, y, det, 0.0)
        what = "zero contour of the normalised determinant"
    else:
        # a non-square problem loses rank on a set of lower dimension than a square one's
        # (all its m x m minors vanish at once): points here, listed, not contoured
        contours = []
        what = (f"the problem is {m} x {int(alive.sum())}, not square: its singular set is "
                "the grid points listed")
    return InvertibilityMap(
        scenario=sc.name, allocator=sc.allocator_name, loop=sc.loop.name, matrix=sys_.label,
        coordinates=(names[0], names[1]), units=(accepted[names[0]], accepted[names[1]]),
        x=x, y=y, sigma_min=smin, sigma_max=smax, rank=rank, full_rank=full,
        rank_tol=sys_.rank_tol, det=det, contours=contours, contour_of=what, pinned=pinned,
        dropped=dropped)


def _contours(x, y, z, level: float, noise: float = 1e-9) -> list[np.ndarray]:
    """The level curves of z, without those rounding makes: where z touches the level
    without crossing it (a double zero), rounding flips its sign at a grid point and the
    contouring draws a small loop there.  A line is kept only if it crosses at least one
    grid cell whose corners lie beyond ``noise`` on both sides."""
    d = z - level
    d = np.where(np.abs(d) <= noise, 0.0, d)
    lo = np.minimum.reduce([d[:-1, :-1], d[1:, :-1], d[:-1, 1:], d[1:, 1:]])
    hi = np.maximum.reduce([d[:-1, :-1], d[1:, :-1], d[:-1, 1:], d[1:, 1:]])
    robust = (lo < 0) & (hi > 0)
    if not robust.any():
        return []
    gen = contourpy.contour_generator(x, y, z, line_type=contourpy.LineType.Separate)
    out = []
    for c in gen.lines(level):
        c = np.asarray(c)
        if len(c) < 2:
            continue
        i = np.clip(np.searchsorted(x, c[:, 0]) - 1, 0, len(x) - 2)
        j = np.clip(np.searchsorted(y, c[:, 1]) - 1, 0, len(y) - 2)
        if robust[j, i].any():
            out.append(c)
    return out
