"""The scalar-entry backend: ``M q̈ = f`` built one scalar entry at a time and solved on entries.

Why: on the scalarized program (``_scalarize``) forward mode skips every term that does not depend on the
differentiated coordinate, and derivatives, ``LDLᵀ`` solve and Schur complement are one straight-line elementwise
computation that XLA fuses into a single loop over the batch (``_entries`` says more). For small programs only:
``_route`` decides (``entries_fit``).

``M_ij = ∂p_i/∂q̇_j`` and ``f_i = ∂L/∂q_i − (∂p_i/∂q) q̇ − ∂p_i/∂t + Q_i`` with ``p_i = ∂L/∂q̇_i`` come from
``_entries.el_entries``; with constraints, ``a₀ = M⁻¹ f``, ``Y = M⁻¹ Aᵀ``, ``(A Y) λ = −(A a₀ + b)`` and
``q̈ = a₀ + Y λ``, every quantity a scalar entry. A state may be an ``(n,)`` array or a tuple of ``n`` scalars
(one ``(B,)`` column per coordinate, see ``_entries``).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, ClassVar

import jax.numpy as jnp

from .._entries import constraint_entries, dot, el_entries, shaped_like
from .._linalg import solve_entries

if TYPE_CHECKING:
    from .._problem import Problem


def _stack(M: list):
    return jnp.stack([jnp.stack(row) for row in M])


@dataclasses.dataclass(frozen=True)
class Entries:
    """The scalar-entry backend (module docstring)."""

    name: ClassVar[str] = "entries"
    route: ClassVar[str] = "entries"
    # the stages fuse into one straight-line program (``_route``'s table)
    stages_in_loop: ClassVar[bool] = False

    def mass(self, problem: Problem, q, qdot, t):
        return _stack(el_entries(problem, q, qdot, t, mass_only=True)[0])

    def el_terms(self, problem: Problem, q, qdot, t):
        M, f = el_entries(problem, q, qdot, t)
        return _stack(M), jnp.stack(f)

    def accelerations(self, problem: Problem, q, qdot, t):
        # the solve stays on entries too: derivatives and solve are one fused elementwise computation
        M, f = el_entries(problem, q, qdot, t)
        return shaped_like(q, solve_entries(M, [f], problem.solver)[0])

    def constrained_accelerations(self, problem: Problem, q, qdot, t):
        M, f = el_entries(problem, q, qdot, t)
        _, A, _, b = constraint_entries(problem, q, qdot, t)
        n, m = len(M), len(A)
        a0, *Y = solve_entries(M, [f] + A, problem.solver)
        S = [[dot(A[a], Y[c]) for c in range(m)] for a in range(m)]
        r = [-(dot(A[a], a0) + b[a]) for a in range(m)]
        (lam,) = solve_entries(S, [r], problem.solver)
        qdd = [a0[i] + dot([Y[a][i] for a in range(m)], lam) for i in range(n)]
        return shaped_like(q, qdd), jnp.stack(lam)

    def project_state(self, problem: Problem, q, qdot, t, iters: int):
        # x ← x − M⁻¹Aᵀ (A M⁻¹ Aᵀ)⁻¹ r on entries, M taken once at the incoming state (it only weights the step)
        M = el_entries(problem, q, qdot, t, mass_only=True)[0]
        n = len(M)

        def correct(x, A, r):
            Y = solve_entries(M, A, problem.solver)
            S = [[dot(A[a], Y[c]) for c in range(len(A))] for a in range(len(A))]
            (mu,) = solve_entries(S, [r], problem.solver)
            return shaped_like(x, [x[i] - dot([Y[a][i] for a in range(len(A))], mu) for i in range(n)])

        if problem.constraints is not None:
            for _ in range(iters):
                c, A, _, _ = constraint_entries(problem, q, qdot, t, holonomic_only=True)
                q = correct(q, A, c)
        _, A, d, _ = constraint_entries(problem, q, qdot, t)
        return q, correct(qdot, A, d)


ENTRIES = Entries()
