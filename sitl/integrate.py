"""Fixed-step Runge-Kutta integration. Knows nothing about quadcopters.

``f(x, u, p, env, out)`` writes dx/dt into ``out``. The input may vary within
a step: ``u3[0]``, ``u3[1]`` and ``u3[2]`` are its values at t, t + dt/2 and
t + dt (the three times classical RK4 evaluates). The step updates ``x`` in
place using a caller-owned ``work`` buffer of shape (5, len(x)), so that a
step allocates nothing.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def make_work(n: int) -> np.ndarray:
    """Scratch space for rk4_step on an n-dimensional state."""
    return np.empty((5, n))


@njit(cache=True, error_model="numpy")
def rk4_step(f, x, u3, p, env, dt, work):
    """One classical 4th-order Runge-Kutta step of size dt, in place on x."""
    n = x.shape[0]
    k1, k2, k3, k4, xs = work[0], work[1], work[2], work[3], work[4]
    f(x, u3[0], p, env, k1)
    for i in range(n):
        xs[i] = x[i] + 0.5 * dt * k1[i]
    f(xs, u3[1], p, env, k2)
    for i in range(n):
        xs[i] = x[i] + 0.5 * dt * k2[i]
    f(xs, u3[1], p, env, k3)
    for i in range(n):
        xs[i] = x[i] + dt * k3[i]
    f(xs, u3[2], p, env, k4)
    for i in range(n):
        x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
