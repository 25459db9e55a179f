"""Unconstrained Lagrangian dynamics: the Euler–Lagrange terms of a problem, and the derived quantities by autodiff.

Notation as in the seed: ``L(q, q̇, t)``, momenta ``p = ∂L/∂q̇``, mass matrix ``M = ∂²L/∂q̇∂q̇``, generalized
forces ``Q`` entering ``d/dt ∂L/∂q̇ − ∂L/∂q = Q``. The Euler–Lagrange equations are ``M q̈ = f`` with
``f = ∂L/∂q − (∂²L/∂q̇∂q) q̇ − ∂²L/∂q̇∂t + Q``.

The internal functions take ``(problem, q, qdot, t)``, decide the problem's route once (``Problem.routed``) and hand
it to the backend the route names (``_backends``: scalar entries, arrays, a tree's own terms). The public functions
build the problem at the boundary.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from ._calls import as_time, force
from ._problem import Problem, make_problem


def state_pair(name: str, q, qdot):
    """``(q, q̇)`` as arrays, refused unless both have shape ``(n,)``: a structural check, so it holds on tracers
    too (a length mismatch would otherwise give a wrong-sized ``M`` or a raw ``jvp`` error)."""
    q, qdot = jnp.asarray(q), jnp.asarray(qdot)
    if q.ndim != 1 or qdot.shape != q.shape:
        raise ValueError(
            f"{name}: q and qdot must both have shape (n,), got {q.shape} and {qdot.shape} (jax.vmap for a batch)"
        )
    return q, qdot


def mass(problem: Problem, q, qdot, t) -> jax.Array:
    """``M = ∂²L/∂q̇∂q̇``, ``(n, n)``, by the problem's backend."""
    t = as_time(t, q)
    problem = problem.routed(q, qdot, t)
    return problem.backend.mass(problem, q, qdot, t)


def el_terms(problem: Problem, q, qdot, t):
    """``(M, f)`` with ``M q̈ = f`` the Euler–Lagrange equations, as arrays, by the problem's backend: autodiff on
    arrays, scalar entries, or the terms a Lagrangian carries itself (a kinematic tree's Newton–Euler pass)."""
    t = as_time(t, q)
    problem = problem.routed(q, qdot, t)
    return problem.backend.el_terms(problem, q, qdot, t)


def el_accelerations(problem: Problem, q, qdot, t):
    """``q̈ = M⁻¹ f``, the unconstrained hot path of every integrator, by the problem's backend (on entries the
    solve stays on entries; a large tree takes the articulated-body algorithm)."""
    t = as_time(t, q)
    problem = problem.routed(q, qdot, t)
    return problem.backend.accelerations(problem, q, qdot, t)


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
