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

    def step(self, problem, state, t, dt, *, stages_in_loop: bool | None = None):
        """``x⁺ = x + dt/6 (k₁ + 2k₂ + 2k₃ + k₄)`` with ``kᵢ = (q̇, q̈)`` at ``x + cᵢ kᵢ₋₁``, ``c = (0, dt/2, dt/2,
        dt)``; the stages traced once each, or as one loop body where the backend says so (``stages_in_loop``: a
        tree whose ``q̈`` runs loops over its links, where a quarter of the program compiles in about half the
        time, ``_route``'s table) or the caller asks (the event search). Both evaluate the same sums in the same
        order."""
        q, v = state
        in_loop = stages_in_loop
        if in_loop is None:
            in_loop = problem.backend is not None and problem.backend.stages_in_loop
        q, v = (_looped if in_loop else _unrolled)(lambda q, v, t: solve(problem, q, v, t)[0], q, v, t, dt)
        if problem.constrained and self.project_iters > 0:
            q, v = project_state(problem, q, v, t + dt, self.project_iters)
        return (q, v), jnp.ones((), bool)

    def observe(self, problem, state):
        return state


def _axpy(x, h, y):
    """``x + h y`` on arrays or on tuples of scalars (the entry route's layout) alike."""
    return jax.tree_util.tree_map(lambda a, b: a + h * b, x, y)


def _unrolled(a, q, v, t, dt):
    """The RK4 sums with ``q̈ = a(q, q̇, t)`` traced at each of the four stages."""

    def rk_sum(x, k1, k2, k3, k4):
        return jax.tree_util.tree_map(lambda x, a, b, c, d: x + (dt / 6) * (a + 2 * b + 2 * c + d), x, k1, k2, k3, k4)

    h2 = 0.5 * dt
    k1q, k1v = v, a(q, v, t)
    k2q, k2v = _axpy(v, h2, k1v), a(_axpy(q, h2, k1q), _axpy(v, h2, k1v), t + h2)
    k3q, k3v = _axpy(v, h2, k2v), a(_axpy(q, h2, k2q), _axpy(v, h2, k2v), t + h2)
    k4q, k4v = _axpy(v, dt, k3v), a(_axpy(q, dt, k3q), _axpy(v, dt, k3v), t + dt)
    return rk_sum(q, k1q, k2q, k3q, k4q), rk_sum(v, k1v, k2v, k3v, k4v)


def _looped(a, q, v, t, dt):
    """The same sums as ``_unrolled`` (the same operations in the same order: ``((k₁ + 2k₂) + 2k₃) + k₄``), with the
    four stages one ``lax.scan`` body over ``(cᵢ, bᵢ)``, ``b = (1, 2, 2, 1)``: ``a`` is traced once."""
    dtype = jnp.result_type(*jax.tree_util.tree_leaves(q))
    h2 = 0.5 * dt
    # each cᵢ rounded to the state's dtype once, as the unrolled step's Python or traced scalars are where they meet it
    c = jnp.stack([jnp.zeros_like(h2), h2, h2, dt]).astype(dtype)
    b = jnp.asarray([1.0, 2.0, 2.0, 1.0], dtype)

    def stage(carry, cb):
        (kq, kv), (sq, sv) = carry
        ci, bi = cb
        qi, vi = _axpy(q, ci, kq), _axpy(v, ci, kv)
        k = (vi, a(qi, vi, t + ci))
        # the first stage's sum is 0 + 1·k₁ = k₁ exactly, as the unrolled sum starts from k₁
        return (k, (_axpy(sq, bi, k[0]), _axpy(sv, bi, k[1]))), None

    zero = jax.tree_util.tree_map(jnp.zeros_like, (q, v))
    (_, (sq, sv)), _ = jax.lax.scan(stage, (zero, zero), (c, b))
    return _axpy(q, dt / 6, sq), _axpy(v, dt / 6, sv)
