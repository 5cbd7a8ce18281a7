"""The decorator of the simulator's hot path.

``_nrt=False`` turns off numba's reference counting inside these kernels.  They never
allocate (every array is passed in), and with counting on, each small helper that takes an
array and branches pays two atomic operations per call -- measured here at ~14 ns a call,
which made up most of an ode3 step.  ``error_model="numpy"`` drops the zero-division checks
(the kernels test their denominators themselves).
"""

from numba import njit

__all__ = ["hot"]


def hot(fn):
    return njit(cache=True, error_model="numpy", _nrt=False)(fn)
