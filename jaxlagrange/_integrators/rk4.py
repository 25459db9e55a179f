"""Classical fourth-order Runge–Kutta on ``(q, q̇)``, with projection onto the constraint surface."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .._constraints import project_state
from .._motion import solve
from .base import AbstractIntegrator


@dataclasses.dataclass(frozen=True)
class RK4(AbstractIntegrator):
    """Classical RK4 on ``q̇ = v``, ``v̇ = q̈(q, v, t)``.

    With constraints, ``q̈`` is the multiplier-constrained acceleration (index reduction), and after every step
    the state is projected back onto ``C = 0`` and ``J q̇ + ∂C/∂t = 0`` (``project_iters`` mass-weighted Newton
    steps on the positions, then the exact velocity projection, velocity constraints ``D = 0`` included).
    ``project_iters=0`` turns projection off, and the constraint error then grows as ``O(dt⁴)`` per unit time.
    (``simulate`` flags a run whose saved states drift off ``C = 0`` beyond ``_constraints.drift_tolerance``.)
    """

    # One Newton step suffices: after an RK4 step the residual is O(dt⁵), and Newton squares it to rounding.
    project_iters: int = 1
    order = 4
    velocity_constraints = True
    entrywise = True

    def init(self, problem, q, qdot, t):
        return (q, qdot)

    def step(self, problem, state, t, dt):
        q, v = state

        def a(q, v, t):
            return solve(problem, q, v, t)[0]

        def axpy(x, h, y):  # x + h y, on arrays or on tuples of scalars alike
            return jax.tree_util.tree_map(lambda a, b: a + h * b, x, y)

        def rk_sum(x, k1, k2, k3, k4):
            return jax.tree_util.tree_map(
                lambda x, a, b, c, d: x + (dt / 6) * (a + 2 * b + 2 * c + d), x, k1, k2, k3, k4
            )

        h2 = 0.5 * dt
        k1q, k1v = v, a(q, v, t)
        k2q, k2v = axpy(v, h2, k1v), a(axpy(q, h2, k1q), axpy(v, h2, k1v), t + h2)
        k3q, k3v = axpy(v, h2, k2v), a(axpy(q, h2, k2q), axpy(v, h2, k2v), t + h2)
        k4q, k4v = axpy(v, dt, k3v), a(axpy(q, dt, k3q), axpy(v, dt, k3v), t + dt)
        q = rk_sum(q, k1q, k2q, k3q, k4q)
        v = rk_sum(v, k1v, k2v, k3v, k4v)
        if problem.constrained and self.project_iters > 0:
            q, v = project_state(problem, q, v, t + dt, self.project_iters)
        return (q, v), jnp.ones((), bool)

    def observe(self, problem, state):
        return state
