"""Holonomic constraints ``C_α(q, t) = 0`` (and velocity constraints ``D(q, q̇, t) = 0``) by Lagrange multipliers.

Sign as in the seed: ``L̃ = L + λ^α C_α``, so ``∂L/∂q − d/dt ∂L/∂q̇ + λ^α ∂C_α/∂q + Q = 0``, i.e.
``M q̈ = f + Jᵀ λ`` with ``J = ∂C/∂q``. Differentiating ``C`` twice along the motion,
``C̈ = J q̈ + b = 0`` with ``b = q̇ᵀ C_qq q̇ + 2 C_qt q̇ + C_tt``. Eliminating ``q̈`` gives the Schur complement
system ``(J M⁻¹ Jᵀ) λ = −(J M⁻¹ f + b)``. Velocity constraints ``D = A(q, t) q̇ + a(q, t)`` add rows ``A = ∂D/∂q̇``
below ``J`` with bias ``b = (∂D/∂q) q̇ + ∂D/∂t``.

The constraint terms here (``constraint_terms``, ``velocity_constraint_terms``, ``stacked_terms``) sit below the
backends (``_backends``), which solve with them; ``constrained_accelerations`` and ``project_state`` hand the
problem to its backend, chosen by ``_route``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from ._calls import as_time

if TYPE_CHECKING:
    from ._problem import Problem


def constraint_terms(C, q, qdot, t):
    """``(C, J, Ċ, b)``: the constraint values, ``J = ∂C/∂q``, ``Ċ = J q̇ + ∂C/∂t`` and ``b = C̈ − J q̈``."""
    t = as_time(t, q)
    one = jnp.ones_like(t)

    def Cf(q_, t_):
        return jnp.asarray(C(q_, t_), dtype=q.dtype)

    c = Cf(q, t)
    J = jax.jacfwd(Cf, argnums=0)(q, t)

    def cdot(q_, t_):
        return jax.jvp(Cf, (q_, t_), (qdot, one))[1]

    cd, b = jax.jvp(cdot, (q, t), (qdot, one))
    return c, J, cd, b


def velocity_constraint_terms(D, q, qdot, t):
    """``(A, d, b)`` for velocity constraints ``D(q, q̇, t) = A(q, t) q̇ + a(q, t) = 0``: ``A = ∂D/∂q̇``, the value
    ``d = D(q, q̇, t)`` and ``b = Ḋ − A q̈ = (∂D/∂q) q̇ + ∂D/∂t`` (one ``jvp`` along ``(q̇, 0, 1)``)."""
    t = as_time(t, q)

    def Df(a, v, s):
        return jnp.asarray(D(a, v, s), dtype=q.dtype)

    A = jax.jacfwd(Df, argnums=1)(q, qdot, t)
    d, b = jax.jvp(Df, (q, qdot, t), (qdot, jnp.zeros_like(qdot), jnp.ones_like(t)))
    return A, d, b


def stacked_terms(problem: Problem, q, qdot, t, *, holonomic_only: bool = False):
    """``(A, d, b)`` for the holonomic and velocity constraints together: rows ``[J; ∂D/∂q̇]`` of the
    velocity-level constraints ``A q̇ + … = d``, and the bias ``b`` of their time derivative ``A q̈ + b = 0``."""
    rows = []
    if problem.constraints is not None:
        _, J, cd, b = constraint_terms(problem.constraints, q, qdot, t)
        rows.append((J, cd, b))
    if problem.velocity_constraints is not None and not holonomic_only:
        rows.append(velocity_constraint_terms(problem.velocity_constraints, q, qdot, t))
    A, d, b = (jnp.concatenate(x, axis=0) for x in zip(*rows))
    return A, d, b


def constrained_accelerations(problem: Problem, q, qdot, t):
    """``(q̈, λ)`` solving ``M q̈ = f + Aᵀλ``, ``A q̈ + b = 0``, with ``A = J`` (and the velocity-constraint rows
    ``∂D/∂q̇`` below it): by the problem's backend (``_backends``: with ``a₀ = M⁻¹ f`` and ``Y = M⁻¹ Aᵀ``,
    ``(A Y) λ = −(A a₀ + b)`` and ``q̈ = a₀ + Y λ``; on scalar entries or dense arrays). The Schur complement
    ``A Y`` is solved like ``M`` (``problem.solver``).
    """
    t = as_time(t, q)
    problem = problem.routed(q, qdot, t)
    return problem.backend.constrained_accelerations(problem, q, qdot, t)


def project_state(problem: Problem, q, qdot, t, iters: int):
    """Mass-weighted projection onto ``C(q, t) = 0`` and ``J q̇ + ∂C/∂t = 0`` (and ``D(q, q̇, t) = 0``).

    Positions: ``iters`` Newton steps ``q ← q − M⁻¹Jᵀ (J M⁻¹ Jᵀ)⁻¹ C(q)``, the smallest correction in the kinetic
    metric ``M = ∂²L/∂q̇²``. Velocities: the exact linear projection ``q̇ ← q̇ − M⁻¹Aᵀ (A M⁻¹ Aᵀ)⁻¹ r`` with ``A``
    and ``r`` the stacked velocity-level constraints and their residuals. ``M`` is taken once at the incoming
    state: it only weights the correction, the fixed point is the same. By the problem's backend (``_backends``).
    """
    t = as_time(t, q)
    problem = problem.routed(q, qdot, t)
    return problem.backend.project_state(problem, q, qdot, t, iters)


def constraint_tolerance(dtype) -> float:
    """How far off ``C = 0`` a state may be, relative to ``max(1, |q|)``: ``10⁴ ε`` of the dtype (2e-12 in float64,
    1e-3 in float32). Used for initial states and for the residual left after each projection."""
    return float(1e4 * jnp.finfo(dtype).eps)


def drift_tolerance(dtype) -> float:
    """How far off ``C = 0`` a state may drift during a run before the run is flagged, relative to ``max(1, |q|)``:
    ``max(10⁴ ε, √ε / 100)``, i.e. 1.5e-10 in float64 and 1e-3 in float32. Looser than ``constraint_tolerance``:
    after one projection step a coarse step leaves a residual above rounding (1.6e-11 for the Cartesian pendulum
    at dt = 0.05) that is still an accurate run; what must be caught is a projection that no longer converges."""
    eps = float(jnp.finfo(dtype).eps)
    return max(1e4 * eps, eps**0.5 / 100)


def on_surface(problem: Problem, q, t):
    """Whether ``C(q, t) = 0`` holds to ``drift_tolerance`` (``True`` without holonomic constraints)."""
    if problem.constraints is None:
        return jnp.ones((), bool)
    q = jnp.stack(q) if isinstance(q, tuple) else q
    c = jnp.asarray(problem.constraints(q, t), q.dtype)
    scale = jnp.maximum(1.0, jnp.max(jnp.abs(q)))
    return jnp.max(jnp.abs(c)) <= drift_tolerance(q.dtype) * scale
