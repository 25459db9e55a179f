"""Unconstrained Lagrangian dynamics by autodiff.

Notation as in the seed: ``L(q, q̇, t)``, momenta ``p = ∂L/∂q̇``, mass matrix ``M = ∂²L/∂q̇∂q̇``, generalized
forces ``Q`` entering ``d/dt ∂L/∂q̇ − ∂L/∂q = Q``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp

from ._linalg import cho_solve, cholesky, ldl_solve_entries
from ._scalarize import scalarize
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
    L_, _, _ = resolve(L)

    def M(q, qdot, t):
        if use_entries(L_, q, qdot, t):
            return jnp.stack([jnp.stack(row) for row in _mass_entries(L_, q, qdot, _t(t, q))])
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


# The Euler–Lagrange terms are built on scalar entries (``_el_entries``, fast at run time: one fused loop) when
# ``n ≤ _ENTRIES_MAX`` and the straight-line program stays small: its size is about ``K n (n + 3) / 2`` scalar
# operations for a Lagrangian of ``K`` scalar operations, and XLA's compile time grows faster than linearly in it.
# Beyond, one ``linearize`` and array solves, whose trace and compile time grow slowly with ``n``.
_ENTRIES_MAX = 6
_ENTRIES_BUDGET = 400


def _jaxpr_size(jaxpr) -> int:
    """Scalar operations of a jaxpr: the entries of every equation's outputs, calls included."""
    k = 0
    for eqn in jaxpr.eqns:
        sub = eqn.params.get("jaxpr")
        if sub is not None and hasattr(sub, "jaxpr"):
            k += _jaxpr_size(sub.jaxpr)
            continue
        k += sum(math.prod(getattr(v.aval, "shape", ())) for v in eqn.outvars)
    return k


def use_entries(L: Callable, q, qdot, t) -> bool:
    """Whether the scalar-entry route fits (see ``_ENTRIES_BUDGET``); decided at trace time from ``L``'s jaxpr."""
    n = q.shape[-1]
    if n > _ENTRIES_MAX:
        return False
    size = _jaxpr_size(jax.make_jaxpr(L)(q, qdot, _t(t, q)).jaxpr)
    return size * n * (n + 3) // 2 <= _ENTRIES_BUDGET


def _scalar_lagrangian(L, q, qdot, t):
    """The coordinates as lists of scalars, and ``L`` as a function of such lists (``scalarize``)."""
    n = q.shape[-1]
    g = scalarize(L, q, qdot, t)

    def Ls(qs, vs, t_):
        return g(qs, vs, t_)[0][()]

    return [q[i] for i in range(n)], [qdot[i] for i in range(n)], Ls


def _put(xs, i, x):
    return xs[:i] + [x] + xs[i + 1 :]


def _el_entries(L: Callable, forces: Callable | None, q, qdot, t, *, mass_only: bool = False):
    """``(M, f)`` of ``M q̈ = f`` as a nested list and a list of scalars, by forward mode on the scalarized ``L``.

    With ``p_i = ∂L/∂q̇_i`` (a ``jvp`` in the scalar ``q̇_i`` alone), ``M_ij = ∂p_i/∂q̇_j`` is a ``jvp`` in ``q̇_j``,
    and ``f_i = ∂L/∂q_i − (∂p_i/∂q) q̇ − ∂p_i/∂t + Q_i`` takes one ``jvp`` along ``(q̇, 1)``. On scalars JAX's
    symbolic zeros drop every term that does not depend on the differentiated coordinate, and the traced program
    is straight-line elementwise code that XLA fuses with the solve into one loop over the batch. (Forward mode
    only: tracing reverse mode costs far more per primitive.) ``M[i][j]`` and ``M[j][i]`` are the same object.
    """
    qs, vs, Ls = _scalar_lagrangian(L, q, qdot, t)
    n = len(qs)
    one = jnp.ones((), q.dtype)

    def p(i, qs_, vs_, t_):
        return jax.jvp(lambda x: Ls(qs_, _put(vs_, i, x), t_), (vs_[i],), (one,))[1]

    M = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            M[i][j] = M[j][i] = jax.jvp(lambda x, i=i, j=j: p(i, qs, _put(vs, j, x), t), (vs[j],), (one,))[1]
    if mass_only:
        return M, None
    Lq = [jax.jvp(lambda x, i=i: Ls(_put(qs, i, x), vs, t), (qs[i],), (one,))[1] for i in range(n)]
    one_t = jnp.ones_like(t)
    dp = [jax.jvp(lambda q_, t_, i=i: p(i, q_, vs, t_), (qs, t), (vs, one_t))[1] for i in range(n)]
    f = [Lq[i] - dp[i] for i in range(n)]
    if forces is not None:
        Q = scalarize(lambda a, b, c: jnp.asarray(forces(a, b, c), dtype=q.dtype), q, qdot, t)(qs, vs, t)[0]
        f = [f[i] + Q[i] for i in range(n)]
    return M, f


def _mass_entries(L: Callable, q, qdot, t):
    """``M_ij = ∂²L/∂q̇_i∂q̇_j`` as a nested list of scalars (see ``_el_entries``)."""
    return _el_entries(L, None, q, qdot, t, mass_only=True)[0]


def el_terms(L: Callable, forces: Callable | None, q, qdot, t):
    """``(M, f)`` with ``M q̈ = f`` the Euler–Lagrange equations:
    ``f = ∂L/∂q − (∂²L/∂q̇∂q) q̇ − ∂²L/∂q̇∂t + Q``.

    For small programs (``use_entries``) the entries come from ``_el_entries``. Beyond, on arrays: ``M`` is
    forward-over-reverse (``jacfwd`` of ``∂L/∂q̇`` in ``q̇`` alone) and the Coriolis and explicit-time term one
    ``jvp`` of ``∂L/∂q̇`` along ``(q̇, 1)`` in ``(q, t)``. (Pushing all ``n + 1`` tangents through one ``linearize``
    in ``(q, q̇, t)`` costs more: ``n`` of them carry zero ``q``-tangents through the whole linear map.)
    """
    t = _t(t, q)
    if use_entries(L, q, qdot, t):
        M, f = _el_entries(L, forces, q, qdot, t)
        return jnp.stack([jnp.stack(row) for row in M]), jnp.stack(f)
    grad_v = jax.grad(L, argnums=1)
    M = jax.jacfwd(grad_v, argnums=1)(q, qdot, t)
    M = 0.5 * (M + M.T)
    dp = jax.jvp(lambda q_, t_: grad_v(q_, qdot, t_), (q, t), (qdot, jnp.ones_like(t)))[1]
    f = jax.grad(L, argnums=0)(q, qdot, t) - dp + _force(forces, q, qdot, t)
    return M, f


def el_accelerations(L: Callable, forces: Callable | None, q, qdot, t):
    """``q̈ = M⁻¹ f`` with ``(M, f)`` from ``el_terms``: the unconstrained hot path of every integrator.

    For small ``n`` the solve runs on the entries (``ldl_solve_entries``), so derivatives and solve stay one
    fused elementwise computation; otherwise a Cholesky solve on arrays.
    """
    t = _t(t, q)
    if use_entries(L, q, qdot, t):
        M, f = _el_entries(L, forces, q, qdot, t)
        return jnp.stack(ldl_solve_entries(M, [f])[0])
    M, f = el_terms(L, forces, q, qdot, t)
    return cho_solve(cholesky(M), f)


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
        return el_accelerations(L, forces, q, qdot, t)

    return a
