"""Unconstrained Lagrangian dynamics by autodiff.

Notation as in the seed: ``L(q, q̇, t)``, momenta ``p = ∂L/∂q̇``, mass matrix ``M = ∂²L/∂q̇∂q̇``, generalized
forces ``Q`` entering ``d/dt ∂L/∂q̇ − ∂L/∂q = Q``. The Euler–Lagrange equations are ``M q̈ = f`` with
``f = ∂L/∂q − (∂²L/∂q̇∂q) q̇ − ∂²L/∂q̇∂t + Q``.

The internal functions take ``(problem, q, qdot, t)`` and follow the problem's route (``_problem``): scalar entries
(``_entries``) or arrays (here). The public functions build the problem at the boundary.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from ._entries import el_entries, shaped_like
from ._linalg import solve, solve_entries
from ._problem import Problem, as_time, call_forces, make_problem, structured_dynamics, structured_terms


def state_pair(name: str, q, qdot):
    """``(q, q̇)`` as arrays, refused unless both have shape ``(n,)``: a structural check, so it holds on tracers
    too (a length mismatch would otherwise give a wrong-sized ``M`` or a raw ``jvp`` error)."""
    q, qdot = jnp.asarray(q), jnp.asarray(qdot)
    if q.ndim != 1 or qdot.shape != q.shape:
        raise ValueError(
            f"{name}: q and qdot must both have shape (n,), got {q.shape} and {qdot.shape} (jax.vmap for a batch)"
        )
    return q, qdot


def _stack(M: list) -> jax.Array:
    return jnp.stack([jnp.stack(row) for row in M])


def force(problem: Problem, q, qdot, t):
    """``Q(q, q̇, t)`` in ``q``'s dtype, zeros without forces."""
    Q = problem.forces
    return jnp.zeros_like(q) if Q is None else jnp.asarray(call_forces(Q, q, qdot, t), dtype=q.dtype)


def mass(problem: Problem, q, qdot, t) -> jax.Array:
    """``M = ∂²L/∂q̇∂q̇``, ``(n, n)``: forward-over-reverse on arrays, or entry by entry."""
    t = as_time(t, q)
    problem = problem.routed(q, qdot, t)
    if problem.route == "entries":
        return _stack(el_entries(problem, q, qdot, t, mass_only=True)[0])
    own = structured_terms(problem.lagrangian)
    if own is not None:
        return own(q, qdot, t)[0]
    grad_v = jax.grad(problem.lagrangian, argnums=1)
    return jax.jacfwd(grad_v, argnums=1)(q, qdot, t)


def el_terms(problem: Problem, q, qdot, t):
    """``(M, f)`` with ``M q̈ = f`` the Euler–Lagrange equations, as arrays.

    On arrays: ``M`` is ``jacfwd`` of ``∂L/∂q̇`` in ``q̇`` alone, and the Coriolis and explicit-time term one ``jvp``
    of ``∂L/∂q̇`` along ``(q̇, 1)`` in ``(q, t)``. (Pushing all ``n + 1`` tangents through one ``linearize`` in
    ``(q, q̇, t)`` costs more: ``n`` of them carry zero ``q``-tangents through the whole linear map.) A Lagrangian
    that carries its own terms (``_problem.structured_terms``: a kinematic tree's Newton–Euler pass) gives them.
    """
    t = as_time(t, q)
    problem = problem.routed(q, qdot, t)
    if problem.route == "entries":
        M, f = el_entries(problem, q, qdot, t)
        return _stack(M), jnp.stack(f)
    own = structured_terms(problem.lagrangian)
    if own is not None:
        M, f = own(q, qdot, t)
        return M, f + force(problem, q, qdot, t)
    L = problem.lagrangian
    grad_v = jax.grad(L, argnums=1)
    M = jax.jacfwd(grad_v, argnums=1)(q, qdot, t)
    M = 0.5 * (M + M.T)
    dp = jax.jvp(lambda q_, t_: grad_v(q_, qdot, t_), (q, t), (qdot, jnp.ones_like(t)))[1]
    f = jax.grad(L, argnums=0)(q, qdot, t) - dp + force(problem, q, qdot, t)
    return M, f


def el_accelerations(problem: Problem, q, qdot, t):
    """``q̈ = M⁻¹ f``, the unconstrained hot path of every integrator. On entries the solve stays on entries too,
    so derivatives and solve are one fused elementwise computation."""
    t = as_time(t, q)
    problem = problem.routed(q, qdot, t)
    if problem.route == "entries":
        M, f = el_entries(problem, q, qdot, t)
        return shaped_like(q, solve_entries(M, [f], problem.solver)[0])
    own = structured_dynamics(problem.lagrangian)
    if own is not None:
        return own(q, qdot, t, force(problem, q, qdot, t))
    M, f = el_terms(problem, q, qdot, t)
    return solve(M, f, problem.solver)


def momenta(L: Callable) -> Callable:
    """``p(q, q̇, t) = ∂L/∂q̇``, shape ``(n,)``."""
    Lf = make_problem(L).lagrangian

    def p(q, qdot, t):
        q, qdot = state_pair("momenta", q, qdot)
        return jax.grad(Lf, argnums=1)(q, qdot, as_time(t, q))

    return p


def mass_matrix(L: Callable) -> Callable:
    """``M(q, q̇, t) = ∂²L/∂q̇∂q̇``, shape ``(n, n)``.

    Examples:
        A free particle in polar coordinates ``(r, φ)`` has ``M = diag(m, m r²)``:

        >>> import jax.numpy as jnp
        >>> import jaxlagrange as jl
        >>> m = 2.0
        >>> L = lambda q, v, t: 0.5 * m * (v[0] ** 2 + q[0] ** 2 * v[1] ** 2)
        >>> jl.mass_matrix(L)(jnp.array([3.0, 0.5]), jnp.zeros(2), 0.0).tolist()
        [[2.0, 0.0], [0.0, 18.0]]
    """
    problem = make_problem(L)
    return lambda q, qdot, t: mass(problem, *state_pair("mass_matrix", q, qdot), t)


def energy(L: Callable) -> Callable:
    """The energy function ``h(q, q̇, t) = q̇·∂L/∂q̇ − L``, shape ``()``.

    Examples:
        For the harmonic oscillator ``L = ½ q̇² − ½ q²``, ``h = ½ q̇² + ½ q²``:

        >>> import jax.numpy as jnp
        >>> import jaxlagrange as jl
        >>> L = lambda q, v, t: 0.5 * v @ v - 0.5 * q @ q
        >>> float(jl.energy(L)(jnp.array([1.0]), jnp.array([2.0]), 0.0))
        2.5
    """
    Lf = make_problem(L).lagrangian
    p = momenta(Lf)

    def h(q, qdot, t):
        q, qdot = state_pair("energy", q, qdot)
        return jnp.dot(qdot, p(q, qdot, t)) - Lf(q, qdot, as_time(t, q))

    return h


def euler_lagrange_residual(L: Callable, forces: Callable | None = None) -> Callable:
    """``r(q, q̇, q̈, t) = d/dt ∂L/∂q̇ − ∂L/∂q − Q`` along the curve through ``(q, q̇, q̈)``, shape ``(n,)``.

    ``d/dt ∂L/∂q̇ = (∂²L/∂q̇∂q) q̇ + (∂²L/∂q̇∂q̇) q̈ + ∂²L/∂q̇∂t`` is one ``jvp`` of ``p`` along ``(q̇, q̈, 1)``.
    """
    problem = make_problem(L, forces=forces)
    grad = jax.grad(problem.lagrangian, argnums=(0, 1))

    def r(q, qdot, qddot, t):
        t = as_time(t, q)
        Lq = grad(q, qdot, t)[0]
        _, dp = jax.jvp(lambda q_, v_, t_: grad(q_, v_, t_)[1], (q, qdot, t), (qdot, qddot, jnp.ones_like(t)))
        return dp - Lq - force(problem, q, qdot, t)

    return r
