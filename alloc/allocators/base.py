"""The allocator interface and its registry.

An allocator turns one :class:`AllocationProblem` -- effectiveness ``B``, virtual command
``nu``, bounds ``lo``/``hi`` and the loop's preferred input ``u_pref`` -- into inputs ``u``
and a status.  Built-in methods also carry a ``kernel_id`` so the simulator can run them
inside its compiled loop; any other subclass runs in the same loop through Python.

To add a method, subclass :class:`Allocator` in one file and decorate it with
:func:`register`::

    @register("mine")
    class Mine(Allocator):
        description = "my method"
        def allocate(self, problem):
            u = np.linalg.lstsq(problem.B, problem.nu, rcond=None)[0]
            return AllocationResult(u, OK)
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..errors import ConfigError, UnknownAllocatorError, shorten
from ..status import Status
from . import kernel
from .kernel import AT_BOUND, FALLBACK, NONFINITE, OK, SINGULAR, STATUS_NAMES

__all__ = ["AllocationProblem", "AllocationResult", "Allocator", "CompiledAllocator",
           "register", "unregister", "available_allocators", "make_allocator",
           "describe_allocators",
           "OK", "AT_BOUND", "FALLBACK", "SINGULAR", "NONFINITE", "STATUS_NAMES"]


@dataclass
class AllocationProblem:
    """One allocation: find u with ``B u = nu`` (as well as possible) and ``lo <= u <= hi``.

    ``nu`` is what ``B u`` must produce; in FL4 it is already net of the drift term ``M``.
    ``u_pref`` is the loop's split-holding preference (used by ``nullspace`` and ``gait``).
    """

    B: np.ndarray
    nu: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    u_pref: np.ndarray
    t: float = 0.0

    @property
    def n(self) -> int:
        return self.B.shape[1]


@dataclass
class AllocationResult:
    """The inputs ``u`` an allocator chose and its :class:`~tiltalloc.alloc.status.Status`."""

    u: np.ndarray
    status: Status = Status.OK

    @property
    def status_name(self) -> str:
        return Status(self.status).label


class Allocator(ABC):
    """Base class of every allocation method.

    Subclasses set ``name`` (by :func:`register`), ``description`` and ``loops`` (the loops
    they apply to) and implement :meth:`allocate`.  ``options`` are the scenario's
    ``[allocator]`` table; a subclass reads what it needs and ignores the rest.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    loops: ClassVar[tuple[str, ...]] = ("fl3", "gait", "fl4")
    kernel_id: ClassVar[int | None] = None
    #: claims the conformance battery (:mod:`tiltalloc.testing`) checks: the method keeps u
    #: inside [lo, hi], so omega inside its limits; it holds the thrust split still
    honours_limits: ClassVar[bool] = False
    holds_split: ClassVar[bool] = False

    def __init__(self, **options):
        self.options = dict(options)

    def reset(self) -> None:  # noqa: B027 - optional hook, most methods keep no state
        """Forget any warm-start state (called at the start of every run)."""

    @abstractmethod
    def allocate(self, problem: AllocationProblem) -> AllocationResult:
        """Solve one problem; never return non-finite u (use a fallback and a status)."""

    def parameters(self) -> np.ndarray:
        """The parameter vector the compiled kernel reads (see ``kernel.A_*``)."""
        AP = kernel.default_parameters()
        o = self.options
        AP[kernel.A_EPS] = float(o.get("epsilon", AP[kernel.A_EPS]))
        wu = o.get("weights", [1.0, 1.0, 1.0])
        wv = o.get("output_weights", [1.0, 1.0])
        AP[kernel.A_WU:kernel.A_WU + len(wu)] = wu
        AP[kernel.A_WV:kernel.A_WV + len(wv)] = wv
        AP[kernel.A_PREF] = 1.0 if o.get("use_preference", False) else 0.0
        AP[kernel.A_SING_TOL] = float(o.get("singular_tol", AP[kernel.A_SING_TOL]))
        AP[kernel.A_MAX_ITER] = float(o.get("max_iter", AP[kernel.A_MAX_ITER]))
        return AP

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class CompiledAllocator(Allocator):
    """A built-in method whose kernel the simulator runs in its compiled loop."""

    def __init__(self, **options):
        super().__init__(**options)
        self._AP = self.parameters()
        self._ws = np.zeros(64)
        self._iws = np.zeros(kernel.N_IWORK, dtype=np.int64)
        self._B = np.zeros((2, 3))
        self._v3 = [np.zeros(3) for _ in range(4)]

    def reset(self) -> None:
        self._iws[:] = 0

    def allocate(self, problem: AllocationProblem) -> AllocationResult:
        n = problem.n
        B, (lo, hi, up, u) = self._B, self._v3
        B[:, :n] = problem.B
        lo[:n], hi[:n], up[:n] = problem.lo, problem.hi, problem.u_pref
        status = kernel.allocate(self.kernel_id, n, B, np.asarray(problem.nu, dtype=float),
                                 lo, hi, up, self._AP, self._ws, self._iws, u)
        return AllocationResult(u[:n].copy(), int(status))


_REGISTRY: dict[str, Callable[..., Allocator]] = {}
_DESCRIPTIONS: dict[str, str] = {}


def register(name: str, description: str | None = None, *, replace: bool = False):
    """Class decorator (or plain call with a factory) adding an allocator to the registry.

    A name is taken once: registering a name in use raises :class:`ConfigError` unless
    ``replace=True`` (see also :func:`unregister`).
    """
    if not isinstance(name, str) or not name:
        raise TypeError(f"register() takes a non-empty allocator name (str), got "
                        f"{shorten(name)}")

    def deco(obj):
        if not callable(obj):
            raise TypeError(f"register({name!r}) takes an Allocator subclass or a factory, "
                            f"got {shorten(obj)}")
        if name in _REGISTRY and not replace:
            raise ConfigError(f"allocator name {name!r} is taken; pass replace=True to "
                              f"replace it, or unregister({name!r}) first")
        if isinstance(obj, type):
            obj.name = name
        _REGISTRY[name] = obj
        _DESCRIPTIONS[name] = description or getattr(obj, "description", "")
        return obj

    return deco


def unregister(name: str) -> None:
    """Remove an allocator from the registry (raises :class:`UnknownAllocatorError`)."""
    available_allocators()
    if name not in _REGISTRY:
        raise UnknownAllocatorError(f"unknown allocator {shorten(name)}; available: "
                                    + ", ".join(sorted(_REGISTRY)))
    del _REGISTRY[name]
    _DESCRIPTIONS.pop(name, None)


def available_allocators(loop: str | None = None) -> list[str]:
    """Registered allocator names (those that apply to ``loop`` if given)."""
    from . import builtin  # noqa: F401  (fills the registry)

    names = sorted(_REGISTRY)
    if loop is None:
        return names
    return [n for n in names if loop in getattr(_REGISTRY[n], "loops", ("fl3", "gait", "fl4"))]


def describe_allocators() -> dict[str, str]:
    available_allocators()
    return {n: _DESCRIPTIONS[n] for n in sorted(_REGISTRY)}


def make_allocator(name: str | Allocator, loop: str | None = None, **options) -> Allocator:
    """Build the allocator called ``name``; raise a :class:`ConfigError` naming the choices."""
    if isinstance(name, Allocator):
        alloc = name
    elif not isinstance(name, str):
        what = (f"the class {name.__name__} (pass an instance: {name.__name__}())"
                if isinstance(name, type) else shorten(name))
        raise TypeError(f"allocator must be a registered name (str) or an Allocator "
                        f"instance, got {what}")
    else:
        names = available_allocators()
        if name not in _REGISTRY:
            hint = ""
            if name.startswith("qp-"):
                hint = " (a qp-<backend> needs that qpsolvers backend installed)"
            raise UnknownAllocatorError(
                f"unknown allocator {shorten(name)}{hint}; available: {', '.join(names)}")
        alloc = _REGISTRY[name](**options)
    if loop is not None and loop not in alloc.loops:
        raise ConfigError(f"allocator {alloc.name!r} does not apply to the {loop} loop; "
                          f"it applies to: {', '.join(alloc.loops)}")
    return alloc

