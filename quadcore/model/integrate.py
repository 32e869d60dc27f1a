"""Fixed-step Runge-Kutta integration. Knows nothing about quadcopters.

``make_rk4(f, n)`` compiles one classical RK4 step for a derivative
``f(x, u, p, env, out)`` (writes dx/dt into ``out``) on an n-dimensional
state. The input may vary within the step: ``u0``, ``uh`` and ``u1`` are its
values at t, t + dt/2 and t + dt, the three times RK4 evaluates. The step
updates ``x`` in place and uses caller-owned stage buffers ``k1..k4, xs`` (each
length n), so it allocates nothing.

The state size is baked in as a compile-time constant: with a literal loop
bound LLVM unrolls the stage updates, which makes the step about 4x faster
than a runtime-sized loop (measured: 72 ns vs 300 ns per 13-state step).
"""

from __future__ import annotations

import numpy as np
from numba import njit


def make_stages(n: int) -> np.ndarray:
    """The five stage buffers (rows k1, k2, k3, k4, xs) of an RK4 step on an n-dimensional state."""
    return np.zeros((5, n))


def make_rk4(f, n: int):
    """A compiled RK4 step ``rk4(x, u0, uh, u1, p, env, dt, k1, k2, k3, k4, xs)`` for derivative f."""

    @njit(error_model="numpy")
    def rk4(x, u0, uh, u1, p, env, dt, k1, k2, k3, k4, xs):
        f(x, u0, p, env, k1)
        for i in range(n):
            xs[i] = x[i] + 0.5 * dt * k1[i]
        f(xs, uh, p, env, k2)
        for i in range(n):
            xs[i] = x[i] + 0.5 * dt * k2[i]
        f(xs, uh, p, env, k3)
        for i in range(n):
            xs[i] = x[i] + dt * k3[i]
        f(xs, u1, p, env, k4)
        for i in range(n):
            x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])

    return rk4
