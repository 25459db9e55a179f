"""The constrained solve and the projection on dense ``(n, n)`` arrays, shared by the array backends
(``arrays``, ``tree``): given ``M`` (and ``f``) from a backend, with ``A`` and ``b`` from ``_constraints``;
``Solves``, the three methods of the interface that both backends build on their own ``mass`` and ``el_terms``.

Sign as in the seed (``L̃ = L + λ^α C_α``): ``M q̈ = f + Aᵀλ`` and ``A q̈ + b = 0``, so with ``a₀ = M⁻¹ f`` and
``Y = M⁻¹ Aᵀ``, ``(A Y) λ = −(A a₀ + b)`` and ``q̈ = a₀ + Y λ``. The Schur complement ``A Y`` is solved like ``M``
(``problem.solver``), symmetrized first (it is symmetric in exact arithmetic).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .._constraints import constraint_terms, stacked_terms
from .._linalg import solve

if TYPE_CHECKING:
    from .._problem import Problem


def constrained_accelerations(M, f, problem: Problem, q, qdot, t):
    """``(q̈, λ)`` from the backend's ``(M, f)`` at ``(q, q̇, t)``."""
    A, _, b = stacked_terms(problem, q, qdot, t)
    a0 = solve(M, f, problem.solver)
    Y = solve(M, A.T, problem.solver)  # (n, m)
    S = A @ Y
    lam = solve(0.5 * (S + S.T), -(A @ a0 + b), problem.solver)
    return a0 + Y @ lam, lam


def project_state(M, problem: Problem, q, qdot, t, iters: int):
    """Positions: ``iters`` Newton steps ``q ← q − M⁻¹Jᵀ (J M⁻¹ Jᵀ)⁻¹ C(q)``; velocities: the exact projection
    ``q̇ ← q̇ − M⁻¹Aᵀ (A M⁻¹ Aᵀ)⁻¹ r``. ``M`` is the backend's at the incoming state: it only weights the
    correction, the fixed point is the same."""

    def correct(x, A, r):
        Y = solve(M, A.T, problem.solver)
        S = A @ Y
        return x - Y @ solve(0.5 * (S + S.T), r, problem.solver)

    if problem.constraints is not None:
        for _ in range(iters):
            c, J, _, _ = constraint_terms(problem.constraints, q, qdot, t)
            q = correct(q, J, c)
    A, d, _ = stacked_terms(problem, q, qdot, t)
    return q, correct(qdot, A, d)


class Solves:
    """``accelerations``, ``constrained_accelerations`` and ``project_state`` of a backend whose ``mass`` and
    ``el_terms`` give dense arrays: ``q̈ = M⁻¹ f``, and the functions above."""

    def accelerations(self, problem: Problem, q, qdot, t):
        M, f = self.el_terms(problem, q, qdot, t)
        return solve(M, f, problem.solver)

    def constrained_accelerations(self, problem: Problem, q, qdot, t):
        M, f = self.el_terms(problem, q, qdot, t)
        return constrained_accelerations(M, f, problem, q, qdot, t)

    def project_state(self, problem: Problem, q, qdot, t, iters: int):
        return project_state(self.mass(problem, q, qdot, t), problem, q, qdot, t, iters)
