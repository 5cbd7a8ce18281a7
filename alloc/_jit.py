"""The decorator of the simulator's hot path.

``_nrt=False`` turns off numba's reference counting inside these kernels.  They never
allocate (every array is passed in), and with counting on, each small helper that takes an
array and branches pays two atomic operations per call -- measured here at ~14 ns a call,
which made up most of an ode3 step.  ``error_model="numpy"`` drops the zero-division checks
(the kernels test their denominators themselves).
"""

from numba import njit

__all__ = ["hot", "inlined"]


def hot(fn):
    return njit(cache=True, error_model="numpy", _nrt=False)(fn)


def inlined(fn):
    """A hot-path piece that numba inlines into its caller (at numba IR level).

    Each loop/allocator piece takes a dozen arrays; a real call passes every one as an
    expanded struct, which cost more than the arithmetic inside.  Inlining them lets the
    compiled loop run as one function, as a hand-written kernel would.
    """
    return njit(cache=True, error_model="numpy", _nrt=False, inline="always")(fn)
