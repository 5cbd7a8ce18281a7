"""A test allocator: a registered method with one actuator's deviation from the orbit's input
scaled by k -- the loop broken at that input with a gain, for checking gain margins in
simulation (shared by the certificate and linear-analysis tests)."""

import numpy as np

from tiltalloc.alloc import Allocator, make_allocator


class ScaledActuator(Allocator):
    """``inner``'s allocation on ``loop`` with actuator i's deviation from u0 scaled by k."""

    name = "scaled-actuator"

    def __init__(self, inner: str, loop: str, k: float, i: int, u0):
        super().__init__()
        self.loops = (loop,)
        self.inner, self.k, self.i, self.u0 = make_allocator(inner, loop=loop), k, i, u0

    def allocate(self, problem):
        res = self.inner.allocate(problem)
        u = np.array(res.u, dtype=float)
        u[self.i] = self.u0[self.i] + self.k * (u[self.i] - self.u0[self.i])
        return type(res)(u, res.status)
