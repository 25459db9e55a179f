"""The Hamiltonian side: the inverse Legendre transform, ``H(q, p, t)``, Hamilton's equations and Poisson brackets.

Notation: momenta ``p = ∂L/∂q̇(q, q̇, t)``, mass matrix ``M = ∂²L/∂q̇∂q̇``. The inverse Legendre transform
``q̇(q, p, t)`` solves ``∂L/∂q̇(q, q̇, t) = p`` by Newton's method with ``M`` (exact in one step when ``L`` is
quadratic in ``q̇``; a few steps for e.g. the relativistic particle, where the map is nonlinear). Then
``H = p·q̇ − L`` and, by the exact identities of the Legendre transform, ``∂H/∂p = q̇`` and
``∂H/∂q|_p = −∂L/∂q|_q̇``, so Hamilton's equations need no derivative of the Newton solution.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp

from ._calls import call_forces
from ._checks import check_newton_options
from ._dynamics import mass_matrix, momenta
from ._linalg import lu_solve
from ._newton import default_tol, newton, polish
from ._pytree import combine, partition
from ._system import System


def _check_pair(name: str, q, p):
    q = jnp.asarray(q)
    if not jnp.issubdtype(q.dtype, jnp.floating):
        q = q.astype(jnp.result_type(float))
    p = jnp.asarray(p, dtype=q.dtype)
    if q.ndim != 1 or q.shape != p.shape:
        raise ValueError(f"{name}: q and p must both have shape (n,), got {q.shape} and {p.shape} (vmap for a batch)")
    return q, p


def _solve_velocities(L, q, p, t, tol, max_steps):
    """``q̇`` with ``∂L/∂q̇(q, q̇, t) = p`` (see ``velocities``)."""
    p_of = momenta(L)
    M_of = mass_matrix(L)

    def F(x):
        return p_of(q, x, t) - p

    def direction(x, r):
        # Gaussian elimination in plain jnp: no LAPACK call, so a vmap over a scan cannot deadlock XLA:CPU
        return -lu_solve(M_of(q, x, t), r)

    tol = default_tol(q.dtype) if tol is None else tol
    x, ok, _ = newton(F, direction, jnp.zeros_like(p), tol=tol, max_steps=max_steps)
    return jnp.where(ok, polish(F, direction, x), jnp.nan)


# One jitted computation per Lagrangian (its array leaves are data, so new parameter values do not recompile):
# run op by op, the Newton solve's many small operations take seconds to dispatch.
@functools.partial(jax.jit, static_argnames=("static", "what", "tol", "max_steps"))
def _legendre(data, q, p, t, *, static, what, tol, max_steps):
    L, Q = combine(data, static)
    t = jnp.asarray(t, dtype=q.dtype)
    v = _solve_velocities(L, q, p, t, tol, max_steps)
    if what == "velocities":
        return v
    if what == "hamiltonian":
        return jnp.dot(p, v) - L(q, v, t)
    pdot = jax.grad(L, argnums=0)(q, v, t)
    if Q is not None:
        pdot = pdot + jnp.asarray(call_forces(Q, q, v, t), dtype=q.dtype)
    return v, pdot


def _legendre_fn(name: str, L, forces, tol, max_steps):
    data, static = partition((L, forces))
    tol, max_steps = check_newton_options(name, tol, max_steps)

    def f(q, p, t):
        q, p = _check_pair(name, q, p)
        return _legendre(data, q, p, t, static=static, what=name, tol=tol, max_steps=max_steps)

    return f


def velocities(L: Callable, *, tol: float | None = None, max_steps: int = 50) -> Callable:
    """The inverse Legendre transform ``q̇(q, p, t)``, shape ``(n,)``: the solution of ``∂L/∂q̇(q, q̇, t) = p``.

    Newton's method from ``q̇ = 0`` with the mass matrix, ``q̇ ← q̇ + α M⁻¹ (p − ∂L/∂q̇)``, ``α`` halved until the
    residual decreases (so that e.g. the relativistic particle's iterate stays below ``c``); stopped when the
    Newton step is below ``tol (1 + ‖q̇‖∞)`` (default ``√eps`` of the dtype), then two more full steps bring it to
    rounding and give exact first and second derivatives (``jax.grad``/``jax.hessian`` work; the loop itself is
    not differentiated). For ``L`` quadratic in ``q̇`` the first step is exact, and the second one, below the
    tolerance, ends the loop. Entries are NaN where Newton did not converge in ``max_steps`` (``M`` singular, or
    no ``q̇`` with that momentum).
    """
    return _legendre_fn("velocities", L, None, tol, max_steps)


def hamiltonian(L: Callable, *, tol: float | None = None, max_steps: int = 50) -> Callable:
    """``H(q, p, t) = p·q̇ − L(q, q̇, t)`` at ``q̇ = velocities(L)(q, p, t)``, shape ``()``.

    ``tol`` and ``max_steps`` are those of ``velocities``.
    """
    return _legendre_fn("hamiltonian", L, None, tol, max_steps)


def hamilton_equations(
    L: Callable, forces: Callable | None = None, *, tol: float | None = None, max_steps: int = 50
) -> Callable:
    """``(q̇, ṗ)(q, p, t)``, each ``(n,)``: ``q̇ = ∂H/∂p`` and ``ṗ = −∂H/∂q + Q``.

    By the identities of the Legendre transform these are ``q̇ = velocities(L)(q, p, t)`` and
    ``ṗ = ∂L/∂q(q, q̇, t) + Q(q, q̇, t)``, with generalized forces ``Q`` (a System's own by default). Holonomic
    constraints have no place here: write ``L`` in coordinates that solve them (``jl.point_transform``).
    """
    if isinstance(L, System):
        if L.constraints is not None or L.velocity_constraints is not None:
            raise ValueError(
                "hamilton_equations: the system has constraints; write L in coordinates that solve them "
                "(jl.point_transform) and use that Lagrangian"
            )
        forces = L.forces if forces is None else forces
    return _legendre_fn("hamilton_equations", L, forces, tol, max_steps)


def poisson_bracket(f: Callable, g: Callable) -> Callable:
    """``{f, g}(q, p, t) = Σᵢ ∂f/∂qᵢ ∂g/∂pᵢ − ∂f/∂pᵢ ∂g/∂qᵢ`` for ``f``, ``g`` of ``(q, p, t)``.

    ``f`` and ``g`` may return arrays: the result has shape ``f.shape + g.shape`` (so ``f = q``, ``g = p`` gives
    the ``(n, n)`` matrix ``{qᵢ, pⱼ} = δᵢⱼ``). With ``g = jl.hamiltonian(L)``, ``{f, H} = df/dt`` along the motion
    for ``f`` without explicit time dependence.
    """
    df = jax.jacfwd(f, argnums=(0, 1))
    dg = jax.jacfwd(g, argnums=(0, 1))

    def bracket(q, p, t):
        q, p = _check_pair("poisson_bracket", q, p)
        (fq, fp), (gq, gp) = df(q, p, t), dg(q, p, t)
        return jnp.tensordot(fq, gp, axes=(-1, -1)) - jnp.tensordot(fp, gq, axes=(-1, -1))

    return bracket
