"""Unconstrained Lagrangian dynamics by autodiff.

Notation as in the seed: ``L(q, q̇, t)``, momenta ``p = ∂L/∂q̇``, mass matrix ``M = ∂²L/∂q̇∂q̇``, generalized
forces ``Q`` entering ``d/dt ∂L/∂q̇ − ∂L/∂q = Q``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from ._linalg import cho_solve, cholesky
from ._system import resolve, resolve_velocity


def _t(t, like):
    return jnp.asarray(t, dtype=jnp.result_type(like))


def momenta(L: Callable) -> Callable:
    """``p(q, q̇, t) = ∂L/∂q̇``, shape ``(n,)``."""
    L, _, _ = resolve(L)

    def p(q, qdot, t):
        return jax.grad(L, argnums=1)(q, qdot, _t(t, q))

    return p


def mass_matrix(L: Callable) -> Callable:
    """``M(q, q̇, t) = ∂²L/∂q̇∂q̇``, shape ``(n, n)``."""
    p = momenta(L)

    def M(q, qdot, t):
        return jax.jacfwd(p, argnums=1)(q, qdot, t)

    return M


def energy(L: Callable) -> Callable:
    """The energy function ``h(q, q̇, t) = q̇·∂L/∂q̇ − L``, shape ``()``."""
    L, _, _ = resolve(L)
    p = momenta(L)

    def h(q, qdot, t):
        return jnp.dot(qdot, p(q, qdot, t)) - L(q, qdot, _t(t, q))

    return h


def _force(Q, q, qdot, t):
    return jnp.zeros_like(q) if Q is None else jnp.asarray(Q(q, qdot, t), dtype=q.dtype)


def euler_lagrange_residual(L: Callable, forces: Callable | None = None) -> Callable:
    """``r(q, q̇, q̈, t) = d/dt ∂L/∂q̇ − ∂L/∂q − Q`` along the curve through ``(q, q̇, q̈)``, shape ``(n,)``.

    ``d/dt ∂L/∂q̇ = (∂²L/∂q̇∂q) q̇ + (∂²L/∂q̇∂q̇) q̈ + ∂²L/∂q̇∂t`` is one ``jvp`` of ``p`` along ``(q̇, q̈, 1)``.
    """
    L, _, forces = resolve(L, None, forces)
    grad = jax.grad(L, argnums=(0, 1))

    def r(q, qdot, qddot, t):
        t = _t(t, q)
        p_of = lambda q_, v_, t_: grad(q_, v_, t_)[1]  # noqa: E731
        Lq = grad(q, qdot, t)[0]
        _, dp = jax.jvp(p_of, (q, qdot, t), (qdot, qddot, jnp.ones_like(t)))
        return dp - Lq - _force(forces, q, qdot, t)

    return r


def el_terms(L: Callable, forces: Callable | None, q, qdot, t):
    """``(M, f)`` with ``M q̈ = f`` the Euler–Lagrange equations:
    ``f = ∂L/∂q − (∂²L/∂q̇∂q) q̇ − ∂²L/∂q̇∂t + Q``.

    One ``linearize`` of ``(∂L/∂q, ∂L/∂q̇)`` gives both: its tangent along ``(0, eᵢ, 0)`` is the column ``i`` of
    ``M`` and along ``(q̇, 0, 1)`` it is the Coriolis and explicit-time term, so the primal is computed once.
    """
    t = _t(t, q)
    n = q.shape[-1]
    p_of = lambda q_, v_, t_: jax.grad(L, argnums=1)(q_, v_, t_)  # noqa: E731
    Lq = jax.grad(L, argnums=0)(q, qdot, t)
    _, lin = jax.linearize(p_of, q, qdot, t)
    eye = jnp.eye(n, dtype=q.dtype)
    tq = jnp.concatenate([jnp.zeros((n, n), q.dtype), qdot[None]], axis=0)
    tv = jnp.concatenate([eye, jnp.zeros((1, n), q.dtype)], axis=0)
    tt = jnp.concatenate([jnp.zeros((n,), q.dtype), jnp.ones((1,), q.dtype)])
    cols = jax.vmap(lin)(tq, tv, tt)  # (n+1, n)
    M = cols[:n].T
    M = 0.5 * (M + M.T)
    f = Lq - cols[n] + _force(forces, q, qdot, t)
    return M, f


def accelerations(
    L: Callable,
    constraints: Callable | None = None,
    forces: Callable | None = None,
    *,
    velocity_constraints: Callable | None = None,
) -> Callable:
    """``q̈(q, q̇, t)`` from the Euler–Lagrange equations, shape ``(n,)``.

    Unconstrained: ``q̈ = M⁻¹ (∂L/∂q − (∂²L/∂q̇∂q) q̇ − ∂²L/∂q̇∂t + Q)``, by a Cholesky solve in plain ``jnp``.
    With ``constraints`` (or ``velocity_constraints``) the multiplier equations are solved too
    (see ``jl.multipliers``).
    """
    L, constraints, forces = resolve(L, constraints, forces)
    D = resolve_velocity(L, velocity_constraints)
    if constraints is not None or D is not None:
        from ._constraints import constrained_accelerations

        return lambda q, qdot, t: constrained_accelerations(L, constraints, forces, q, qdot, t, D)[0]

    def a(q, qdot, t):
        M, f = el_terms(L, forces, q, qdot, t)
        return cho_solve(cholesky(M), f)

    return a
