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

A name is taken once: :func:`register` refuses a registered name unless ``replace=True``,
and :func:`unregister` removes one.  A method that needs a library is registered by import
string, so that listing the registry imports nothing (the library backends of
:mod:`.builtin` are registered this way)::

    register("qp-mine", "my QP backend", target="mypackage.mine:MineAllocator",
             requires=("minelib",))

It is listed only where ``minelib`` is installed, and imported by the first
``make_allocator("qp-mine")``.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import re
import reprlib
import sys
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..errors import ConfigError, UnknownAllocatorError, shorten
from ..status import Status
from . import general, kernel
from .catalog import BUILTINS, LIBRARY_BACKENDS
from .kernel import AT_BOUND, FALLBACK, NONFINITE, OK, SINGULAR, STATUS_NAMES

__all__ = ["AllocationProblem", "AllocationResult", "Allocator", "CompiledAllocator",
           "Registration", "register", "unregister", "registrations", "available_allocators",
           "make_allocator", "describe_allocators", "check_allocator_arg", "library_backends",
           "ALL_LOOPS",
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
    """The inputs ``u`` an allocator chose and its :class:`~tiltalloc.alloc.status.Status`.

    ``iterations`` (active-set iterations, redistribution rounds or Jacobi sweeps; 0 where
    not counted), ``working_set`` (per input -1 at lo, 0 free, +1 at hi; None where not
    kept) and ``message`` (why a status is not ``ok``, where known) are filled by the
    standalone API (:func:`tiltalloc.allocate`) and the general m x n kernels.
    """

    u: np.ndarray
    status: Status = Status.OK
    iterations: int = 0
    working_set: np.ndarray | None = None
    message: str = ""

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
    #: it takes any m x n problem (m <= 8, n <= 16), not only the loops' 2 x 3 / 2 x 2: the
    #: battery then draws its random and degenerate problems in more shapes too
    any_shape: ClassVar[bool] = False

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
        # the planar kernels' vector holds 3 and 2 (a 3-D problem reads its own, any length)
        wu, wv = list(wu)[:3], list(wv)[:2]
        AP[kernel.A_WU:kernel.A_WU + len(wu)] = wu
        AP[kernel.A_WV:kernel.A_WV + len(wv)] = wv
        AP[kernel.A_PREF] = 1.0 if o.get("use_preference", False) else 0.0
        AP[kernel.A_SING_TOL] = float(o.get("singular_tol", AP[kernel.A_SING_TOL]))
        AP[kernel.A_MAX_ITER] = float(o.get("max_iter", AP[kernel.A_MAX_ITER]))
        return AP

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class CompiledAllocator(Allocator):
    """A built-in method whose kernel the simulator runs in its compiled loop (any shape).

    A 2 x 2 or 2 x 3 problem (the planar loops') goes to the fixed-size kernels of
    :mod:`.kernel`, unchanged; any other m x n (m <= 8, n <= 16) to :mod:`.general`, with
    the options ``epsilon``, ``weights`` and ``output_weights`` (padded with ones),
    ``use_preference``, ``max_iter`` and ``rank_tol`` (relative, default
    :data:`.general.RANK_TOL`).  ``gait`` there pins the inputs of the option ``pin``
    (indices, default the last input, as the planar tilt) at their ``u_pref`` values.
    """

    any_shape = True
    loops: ClassVar[tuple[str, ...]] = ("fl3", "gait", "fl4", "fl3d")  # fl3d: 6 x n, 3-D

    def __init__(self, **options):
        super().__init__(**options)
        self._AP = self.parameters()
        self._ws = np.zeros(64)
        self._iws = np.zeros(kernel.N_IWORK, dtype=np.int64)
        self._B = np.zeros((2, 3))
        self._v3 = [np.zeros(3) for _ in range(4)]
        self._general: dict[tuple[int, int], Any] = {}

    def reset(self) -> None:
        self._iws[:] = 0
        for state in self._general.values():
            state["wset"][:] = 0
            state["warm"] = False

    def allocate(self, problem: AllocationProblem) -> AllocationResult:
        B = np.asarray(problem.B)
        if B.ndim != 2 or B.shape[0] != 2 or B.shape[1] not in (2, 3):
            return self._allocate_general(problem)
        n = problem.n
        B, (lo, hi, up, u) = self._B, self._v3
        B[:, :n] = problem.B
        lo[:n], hi[:n], up[:n] = problem.lo, problem.hi, problem.u_pref
        status = kernel.allocate(self.kernel_id, n, B, np.asarray(problem.nu, dtype=float),
                                 lo, hi, up, self._AP, self._ws, self._iws, u)
        return AllocationResult(u[:n].copy(), int(status))

    def _allocate_general(self, problem: AllocationProblem) -> AllocationResult:
        B = np.ascontiguousarray(problem.B, dtype=float)
        if B.ndim != 2 or not (1 <= B.shape[0] <= general.MAX_M
                               and 1 <= B.shape[1] <= general.MAX_N):
            raise ConfigError(f"B of shape {B.shape} is not accepted: 1 to {general.MAX_M} "
                              f"rows and 1 to {general.MAX_N} columns")
        m, n = B.shape
        state = self._general.get((m, n))
        if state is None:
            o = self.options

            def vec(key, k):
                v = np.ones(k)
                given = np.atleast_1d(np.asarray(o.get(key, []), dtype=float))[:k]
                v[:len(given)] = given
                return v[None, :]

            pin = np.atleast_1d(np.asarray(o.get("pin", [n - 1]), dtype=np.int64))
            state = {"wv": vec("output_weights", m), "wu": vec("weights", n),
                     "eps": np.array([float(o.get("epsilon", 1e-6))]),
                     "work": general.workspace(m, n), "pin": pin, "u0": np.zeros((1, n)),
                     "wset": np.zeros((1, n), dtype=np.int64), "warm": False}
            self._general[(m, n)] = state
        wv, wu, eps, work, pin = (state[k] for k in ("wv", "wu", "eps", "work", "pin"))
        u0, wset = state["u0"], state["wset"]
        lo = np.array(problem.lo, dtype=float).reshape(1, n)
        hi = np.array(problem.hi, dtype=float).reshape(1, n)
        up = np.asarray(problem.u_pref, dtype=float).reshape(1, n)
        method = int(self.kernel_id)
        if method == kernel.GAIT:
            lo[0, pin] = hi[0, pin] = up[0, pin]
        use_pref = bool(self.options.get("use_preference", False))
        U = np.zeros((1, n))
        status = np.zeros(1, dtype=np.int64)
        iters = np.zeros(1, dtype=np.int64)
        wout = np.zeros((1, n), dtype=np.int64)
        general.solve_many(method, m, n, B[None], np.asarray(problem.nu, dtype=float)[None],
                           lo, hi, wu, wv, eps, up, use_pref, u0, state["warm"], wset,
                           float(self.options.get("rank_tol", general.RANK_TOL)),
                           int(self.options.get("max_iter", general.MAX_ITER)), *work, U,
                           status, iters, wout)
        if method in (kernel.QP, kernel.GAIT):  # warm start of the next call
            wset[:] = wout
            u0[:] = U
            state["warm"] = bool(status[0] <= kernel.FALLBACK)
        return AllocationResult(U[0], int(status[0]), int(iters[0]), wout[0].astype(np.int8))


# --- the registry ------------------------------------------------------------------------------

ALL_LOOPS: tuple[str, ...] = ("fl3", "gait", "fl4")

_FOUND: dict[str, bool] = {}


def _module_found(module: str) -> bool:
    """Whether ``module`` can be imported, found without importing it (cached)."""
    found = _FOUND.get(module)
    if found is None:
        if sys.modules.get(module) is not None:
            found = True
        else:
            try:
                found = importlib.util.find_spec(module) is not None
            except (ImportError, ValueError):  # a missing parent package, a broken spec
                found = False
        _FOUND[module] = found
    return found


@dataclass(frozen=True)
class Registration:
    """One entry of the allocator registry: a name, what it applies to, how to build it.

    Parameters
    ----------
    name : str
        The registered name (``--allocator NAME``, ``make_allocator(NAME)``).
    target : class, callable or str
        The :class:`Allocator` subclass (or any factory returning an Allocator, called with
        the scenario's ``[allocator]`` options), or an import string
        ``"package.module:attribute"`` naming it: then nothing is imported until the
        allocator is first built.
    description : str
        One line for ``tiltalloc scenarios``.
    loops : tuple of str
        The loops it applies to.
    requires : tuple of str
        Top-level modules it needs.  The entry is listed only when every one of them is
        installed, which is checked with :func:`importlib.util.find_spec`, without importing.
    library : str
        The library it solves through (e.g. ``"osqp"``, ``"qpsolvers/daqp"``); empty for
        the toolkit's own methods.
    """

    name: str
    target: Callable[..., Allocator] | str
    description: str = ""
    loops: tuple[str, ...] = ALL_LOOPS
    requires: tuple[str, ...] = ()
    library: str = ""

    @property
    def available(self) -> bool:
        """Whether every module in ``requires`` is installed."""
        return all(_module_found(m) for m in self.requires)

    @property
    def missing(self) -> list[str]:
        """The modules in ``requires`` that are not installed."""
        return [m for m in self.requires if not _module_found(m)]

    def load(self) -> Callable[..., Allocator]:
        """The allocator class or factory, imported now if ``target`` is an import string.

        Raises
        ------
        UnknownAllocatorError
            When the import fails (a library that is installed but broken).
        """
        obj = self.target
        if isinstance(obj, str):
            module, _, attr = obj.partition(":")
            try:
                obj = importlib.import_module(module)
                for part in attr.split("."):
                    obj = getattr(obj, part)
            except (ImportError, AttributeError, ValueError) as exc:
                raise UnknownAllocatorError(
                    f"allocator {self.name!r} could not be loaded from {self.target!r}: "
                    f"{type(exc).__name__}: {exc}") from exc
        if isinstance(obj, type):
            # the registry is the one source of the name and the listed description
            obj.name = self.name
            if self.description and not vars(obj).get("description"):
                obj.description = self.description
        return obj


_REGISTRY: dict[str, Registration] = {}
_BUILTINS_LOADED = False
_IMPORT_STRING = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")


def _fill() -> None:
    """Register the built-in methods and the library backends' entries once, from
    :mod:`.catalog` (import strings: nothing is imported until first built)."""
    global _BUILTINS_LOADED
    if not _BUILTINS_LOADED:
        _BUILTINS_LOADED = True
        for name, e in {**BUILTINS, **LIBRARY_BACKENDS}.items():
            _REGISTRY.setdefault(name, Registration(name, e.target, e.description, e.loops,
                                                    e.requires, e.library))


def _refuse_taken(name: str, replace: bool) -> None:
    """A ``ConfigError`` if ``name`` is in use (registered and available) and not ``replace``.

    An entry whose library is not installed does not hold its name: it is not listed.
    """
    _fill()
    old = _REGISTRY.get(name)
    if old is not None and old.available and not replace:
        raise ConfigError(f"allocator {name!r} is already registered "
                          f"({old.description or old.target!r}); pass replace=True to "
                          f"replace it, or unregister({name!r}) first")


def _add(entry: Registration, replace: bool) -> None:
    _refuse_taken(entry.name, replace)
    _REGISTRY[entry.name] = entry


def register(name: str, description: str | None = None, *,
             target: str | Callable[..., Allocator] | None = None,
             loops: Sequence[str] | None = None, requires: Sequence[str] = (),
             library: str = "", replace: bool = False):
    """Add an allocator to the registry, under ``name``.

    As a class decorator (or called with a factory)::

        @register("mine", description="my method")
        class Mine(Allocator): ...

    or, with ``target``, directly, for a backend imported only when first built::

        register("qp-mine", "my QP backend", target="mypackage.mine:MineAllocator",
                 requires=("minelib",))

    Parameters
    ----------
    name : str
        Non-empty; the name ``make_allocator`` and ``--allocator`` take.
    description : str, optional
        One line for ``tiltalloc scenarios``; default the class's ``description``.
    target : str or callable, optional
        An import string ``"package.module:attribute"`` or the class/factory itself; without
        it, ``register`` returns a decorator.
    loops : sequence of str, optional
        The loops it applies to; default the class's ``loops`` (all loops for a lazy target).
    requires : sequence of str
        Top-level modules it needs (checked without importing them): the name is listed
        only where all are installed.
    library : str
        The library it solves through, if any.
    replace : bool
        Replace an existing registration of ``name``; without it, an existing name (one
        that is available) is refused.

    Returns
    -------
    Registration or decorator
        The new entry when ``target`` is given, else a decorator returning its argument.

    Raises
    ------
    ConfigError
        When ``name`` is already registered and ``replace`` is false.
    TypeError
        When ``name`` is not a non-empty string, or the decorated object is not callable.
    """
    if not isinstance(name, str) or not name:
        raise TypeError(f"an allocator name must be a non-empty str, not {name!r}")
    if isinstance(loops, str):  # one loop, not its letters
        loops = (loops,)
    if isinstance(requires, str):
        requires = (requires,)

    def entry_for(obj) -> Registration:
        if not (isinstance(obj, str) or callable(obj)):
            raise TypeError(f"register({name!r}) takes an Allocator subclass, a factory or "
                            f"an import string 'module:attribute', not {reprlib.repr(obj)}")
        if isinstance(obj, type) and not issubclass(obj, Allocator):
            raise TypeError(f"register({name!r}) takes an Allocator subclass, a factory or an "
                            f"import string 'module:attribute', not the class "
                            f"{obj.__name__} (not a subclass of Allocator)")
        if callable(obj) and not isinstance(obj, type):
            _check_factory(name, obj)
        if isinstance(obj, str) and not _IMPORT_STRING.fullmatch(obj):
            raise ValueError(f"register({name!r}): {obj!r} is not an import string "
                             "'package.module:attribute'")
        if isinstance(obj, str):
            desc, lps = description or "", tuple(loops) if loops is not None else ALL_LOOPS
        else:
            desc = description or getattr(obj, "description", "")
            lps = tuple(loops if loops is not None else getattr(obj, "loops", ALL_LOOPS))
        return Registration(name, obj, desc, lps, tuple(requires), library)

    if target is not None:
        entry = entry_for(target)
        _add(entry, replace)
        return entry
    _refuse_taken(name, replace)  # at the call, not only once the class is decorated

    def deco(obj):
        entry = entry_for(obj)
        _add(entry, replace)
        if isinstance(obj, type):
            obj.name = name
        return obj

    return deco


def _check_factory(name: str, obj: Callable) -> None:
    """A factory is called with the scenario's ``[allocator]`` options as keywords, none at
    all by default: one that needs a positional argument (``lambda p: ...``, an allocate
    function given in place of a class) is not one."""
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return  # a builtin without a signature: judged when called
    try:
        sig.bind()
    except TypeError:
        need = [p.name for p in sig.parameters.values() if p.default is p.empty
                and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
        raise TypeError(f"register({name!r}): {reprlib.repr(obj)} is not an Allocator "
                        f"factory: it needs the argument(s) {', '.join(need)}, while a factory "
                        "is called with the [allocator] options as keywords only; give an "
                        "Allocator subclass, or a callable returning one") from None


def unregister(name: str) -> None:
    """Remove ``name`` from the registry (a built-in name too).

    Raises
    ------
    UnknownAllocatorError
        When no allocator of that name is registered.
    """
    _fill()
    if name not in _REGISTRY:
        raise UnknownAllocatorError(f"cannot unregister {name!r}: no allocator of that name "
                                    f"is registered; registered: {', '.join(sorted(_REGISTRY))}")
    del _REGISTRY[name]


def registrations() -> dict[str, Registration]:
    """Every registry entry by name, installed or not, in registration order (a copy)."""
    _fill()
    return dict(_REGISTRY)


def library_backends() -> dict[str, str]:
    """Name -> library of every registered library-backed allocator that is installed."""
    return {n: e.library for n, e in registrations().items() if e.library and e.available}


def available_allocators(loop: str | None = None) -> list[str]:
    """Registered allocator names whose libraries are installed (those for ``loop`` if given).

    Nothing is imported: the library backends are found with ``importlib.util.find_spec``.
    """
    _fill()
    return sorted(n for n, e in _REGISTRY.items()
                  if e.available and (loop is None or loop in e.loops))


def describe_allocators() -> dict[str, str]:
    """Name -> one-line description of every available allocator (nothing imported)."""
    _fill()
    return {n: _REGISTRY[n].description for n in available_allocators()}


def check_allocator_arg(value: Any, *, optional: bool = False) -> str | Allocator | None:
    """Return ``value`` if it is a valid allocator argument, else raise a ``TypeError``.

    Valid: a registered name (``str``), an :class:`Allocator` instance, or ``None`` when
    ``optional`` (meaning "the scenario's allocator").  Whether the name is registered is
    :func:`make_allocator`'s check.
    """
    if isinstance(value, (str, Allocator)) or (optional and value is None):
        return value
    accepted = ("an allocator name (str)" + (", None" if optional else "")
                + " or an Allocator instance")
    if isinstance(value, type) and issubclass(value, Allocator):
        got = (f"the class {value.__name__}: pass an instance, {value.__name__}(), or "
               f"register it and pass its name")
    else:
        got = f"{type(value).__name__} {reprlib.repr(value)}"
    raise TypeError(f"allocator must be {accepted}, not {got}")


def make_allocator(name: str | Allocator, loop: str | None = None, **options) -> Allocator:
    """Build the allocator called ``name`` (importing its library now if it has one).

    Parameters
    ----------
    name : str or Allocator
        A registered name, or an instance (returned as it is).
    loop : str, optional
        The loop it is for; an allocator that does not apply to it is refused.
    **options
        The scenario's ``[allocator]`` table.

    Raises
    ------
    UnknownAllocatorError
        For a name that is not registered, or whose library is not installed (the message
        lists the available names).
    ConfigError
        When it does not apply to ``loop``.
    TypeError
        When ``name`` is neither a string nor an Allocator instance.
    """
    check_allocator_arg(name)
    if isinstance(name, Allocator):
        alloc = name
    else:
        _fill()
        entry = _REGISTRY.get(name)
        if entry is None or not entry.available:
            hint = ""
            if name.startswith("qp-"):
                hint = " (a qp-<backend> needs that qpsolvers backend installed)"
            what = (f"unknown allocator {shorten(name)}" if entry is None else
                    f"allocator {name!r} needs {', '.join(entry.missing)}, not installed")
            raise UnknownAllocatorError(
                f"{what}{hint}; available: {', '.join(available_allocators())}")
        if loop is not None and loop not in entry.loops:  # before importing anything
            raise ConfigError(f"allocator {name!r} does not apply to the {loop} loop; "
                              f"it applies to: {', '.join(entry.loops)}")
        alloc = entry.load()(**options)
        if not isinstance(alloc, Allocator):
            raise TypeError(f"the factory registered as {name!r} returned "
                            f"{type(alloc).__name__}, not an Allocator")
    if loop is not None and loop not in alloc.loops:
        raise ConfigError(f"allocator {alloc.name!r} does not apply to the {loop} loop; "
                          f"it applies to: {', '.join(alloc.loops)}")
    return alloc
