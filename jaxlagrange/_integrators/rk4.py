"""Classical fourth-order Runge–Kutta on ``(q, q̇)``, with projection onto the constraint surface."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from .._constraints import on_surface, project_state
from .._motion import solve
from .base import AbstractIntegrator


@dataclasses.dataclass(frozen=True)
class RK4(AbstractIntegrator):
    """Classical RK4 on ``q̇ = v``, ``v̇ = q̈(q, v, t)``.

    With constraints, ``q̈`` is the multiplier-constrained acceleration (index reduction), and after every step
    the state is projected back onto ``C = 0`` and ``J q̇ + ∂C/∂t = 0`` (``project_iters`` mass-weighted Newton
    steps on the positions, then the exact velocity projection, velocity constraints ``D = 0`` included).
    ``project_iters=0`` turns projection off, and the constraint error then grows as ``O(dt⁴)`` per unit time.
    A step is flagged (``ok = False``) when the projected state is still off ``C = 0`` by more than the tolerance.
    """

    # One Newton step suffices: after an RK4 step the residual is O(dt⁵), and Newton squares it to rounding.
    project_iters: int = 1
    order = 4
    velocity_constraints = True

    def init(self, problem, q, qdot, t):
        return (q, qdot)

    def step(self, problem, state, t, dt):
        q, v = state

        def a(q, v, t):
            return solve(problem, q, v, t)[0]

        h2 = 0.5 * dt
        k1q, k1v = v, a(q, v, t)
        k2q, k2v = v + h2 * k1v, a(q + h2 * k1q, v + h2 * k1v, t + h2)
        k3q, k3v = v + h2 * k2v, a(q + h2 * k2q, v + h2 * k2v, t + h2)
        k4q, k4v = v + dt * k3v, a(q + dt * k3q, v + dt * k3v, t + dt)
        q = q + (dt / 6) * (k1q + 2 * k2q + 2 * k3q + k4q)
        v = v + (dt / 6) * (k1v + 2 * k2v + 2 * k3v + k4v)
        ok = jnp.ones((), bool)
        if problem.constrained and self.project_iters > 0:
            q, v = project_state(problem, q, v, t + dt, self.project_iters)
            ok = on_surface(problem, q, t + dt)
        return (q, v), ok

    def observe(self, problem, state):
        return state
