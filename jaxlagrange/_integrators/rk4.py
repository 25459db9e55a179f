"""Classical fourth-order Runge–Kutta on ``(q, q̇)``, with projection onto the constraint surface."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from .._constraints import project_state
from .._motion import solve
from .base import AbstractIntegrator


# A step whose state grows by more than this factor is flagged as a runaway. The size of a state is
# ``max|q| + |dt| max|q̇| (+ dt² max|q̈|)``, in units of q. A resolved step changes it by a factor of a few at most
# (free flight doubles it from q = 0; a force switched on as tᵖ grows it by 2ᵖ in the second step); RK4 outside
# its stability interval multiplies it by about (ω dt)⁴/24 per step: 4·10⁶ for ω dt = 100, flagged at the first
# step instead of ~50 steps later at overflow. Physically unstable motion grows by e^{λ dt}: 10³ is λ dt ≈ 7.
_GROWTH = 1e3


def _amax(x):
    """``max |x|`` over every entry of ``x`` (an array, or a tuple of scalars on the entry route)."""
    return functools.reduce(jnp.maximum, [jnp.max(jnp.abs(e)) for e in jax.tree_util.tree_leaves(x)])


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
        size0 = _amax(q) + jnp.abs(dt) * _amax(v) + dt * dt * _amax(k1v)
        q = rk_sum(q, k1q, k2q, k3q, k4q)
        v = rk_sum(v, k1v, k2v, k3v, k4v)
        if problem.constrained and self.project_iters > 0:
            q, v = project_state(problem, q, v, t + dt, self.project_iters)
        # A runaway step (see ``_GROWTH``); a state at exact rest at 0 with no force has no size to compare with
        return (q, v), (_amax(q) + jnp.abs(dt) * _amax(v) <= _GROWTH * size0) | (size0 == 0)

    def observe(self, problem, state):
        return state
