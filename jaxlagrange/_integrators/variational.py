"""Midpoint variational integrator (constrained: RATTLE-type), for any Lagrangian."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .._calls import as_time, call_forces
from .._constraints import constraint_terms
from .._dynamics import mass
from .._linalg import lu_solve, solve
from .._motion import solve as solve_motion
from .base import AbstractIntegrator


def _triple_jump(p: int) -> tuple[float, ...]:
    """Step fractions of Yoshida's triple-jump composition raising a symmetric method of order ``p`` to ``p + 2``:
    ``γ₁ = γ₃ = 1/(2 − 2^{1/(p+1)})``, ``γ₂ = 1 − 2γ₁`` (the middle step runs backward in time)."""
    g = 1.0 / (2.0 - 2.0 ** (1.0 / (p + 1)))
    return (g, 1.0 - 2.0 * g, g)


def composition(order: int) -> tuple[float, ...]:
    """The fractions of ``dt`` of the midpoint substeps of one step of the given even ``order`` (2, 4, 6):
    the triple jump applied recursively, so 1, 3 and 9 substeps. Each composed map is symmetric and symplectic."""
    fractions = (1.0,)
    for p in range(2, order, 2):
        fractions = tuple(f * g for g in _triple_jump(p) for f in fractions)
    return fractions


@dataclasses.dataclass(frozen=True)
class Variational(AbstractIntegrator):
    """Symplectic integrator of order 2, 4 or 6 from the midpoint discrete Lagrangian

    ``L_d(q_k, q_{k+1}) = h L((q_k + q_{k+1})/2, (q_{k+1} − q_k)/h, t_k + h/2)``.

    The discrete Euler–Lagrange equations in momentum form are
    ``p_k + D₁L_d(q_k, q_{k+1}) + (h/2) J(q_k)ᵀ λ = 0``, ``C(q_{k+1}, t_{k+1}) = 0`` and
    ``p_{k+1} = D₂L_d(q_k, q_{k+1}) + (h/2) J(q_{k+1})ᵀ μ`` with ``μ`` chosen so that
    ``J q̇_{k+1} + ∂C/∂t = 0`` (the constrained terms drop out without constraints). ``D₁L_d = (h/2) ∂L/∂q − ∂L/∂q̇``
    and ``D₂L_d = (h/2) ∂L/∂q + ∂L/∂q̇`` at the midpoint. The implicit equation for ``(q_{k+1}, λ)`` is solved by
    ``newton_iters`` chord-Newton steps from an explicit second-order predictor, with the Jacobian taken once per
    step at the predictor; for ``dt`` small against the system's time scales this converges to rounding in 2–3 steps.
    Velocities are recovered from ``p_{k+1} = ∂L/∂q̇(q_{k+1}, q̇_{k+1})`` by Newton on the mass matrix
    (exact in one step for Lagrangians quadratic in ``q̇``).

    Time-dependent and velocity-dependent (non-separable) Lagrangians are handled as they are, since only ``L``
    itself enters ``L_d``. Generalized forces ``Q`` enter by the discrete Lagrange–d'Alembert principle,
    ``F_d^± = (h/2) Q(q_{k+½}, (q_{k+1} − q_k)/h, t_k + h/2)`` added to ``D₁L_d`` and ``D₂L_d``; the map is then
    no longer symplectic, as the physics demands. Velocity (nonholonomic) constraints are not supported here.

    ``order=4`` and ``order=6`` compose the midpoint step symmetrically (Yoshida's triple jump, recursively: 3 and
    9 substeps of ``γᵢ dt``, ``Σγᵢ = 1``). Constraints compose too: every substep is a constrained (RATTLE-type)
    step that lands on ``C = 0``. The order-4 and order-6 steps cost 3× and 9× the midpoint step.

    A step is flagged (``ok = False``) when the last Newton correction of some coordinate is still above ``√ε``
    relative to that coordinate's displacement scale ``|qᵢ| + h|q̇ᵢ|`` (the iteration did not converge: ``dt`` too
    large for the system's time scales, or a mass matrix turning singular); ``simulate`` also flags saved states off
    ``C = 0``.
    """

    order: int = 2
    newton_iters: int = 4
    legendre_iters: int = 2

    def __post_init__(self):
        if self.order not in (2, 4, 6):
            raise ValueError(f"Variational(order=...) must be 2, 4 or 6, got {self.order!r}")

    def init(self, problem, q, qdot, t):
        return (q, qdot, _momenta(problem, q, qdot, t))

    def observe(self, problem, state):
        return state[0], state[1]

    def step(self, problem, state, t, dt):
        t = as_time(t, state[0])
        ok = jnp.ones((), bool)
        for gamma in composition(self.order):
            state, ok_k = self._midpoint(problem, state, t, gamma * dt)
            t = t + gamma * dt
            ok = ok & ok_k
        return state, ok

    def _midpoint(self, problem, state, t, dt):
        L, C = problem.lagrangian, problem.constraints
        q, v, p = state
        t = as_time(t, q)
        h = jnp.asarray(dt, q.dtype)
        tm, t1 = t + 0.5 * h, t + h
        grad = jax.grad(L, argnums=(0, 1))

        Q = problem.forces

        def d_terms(q1):
            qm, vm = 0.5 * (q + q1), (q1 - q) / h
            Lq, Lv = grad(qm, vm, tm)
            if Q is not None:
                # discrete Lagrange–d'Alembert: the forcing F_d^± = (h/2) Q at the midpoint joins ∂L/∂q
                Lq = Lq + call_forces(Q, qm, vm, tm)
            return 0.5 * h * Lq - Lv, 0.5 * h * Lq + Lv  # D1 L_d (+F_d^-), D2 L_d (+F_d^+)

        def residual(q1, lam):
            r = p + d_terms(q1)[0]
            if C is not None:
                r = r + B @ lam
            return r

        a, lam = solve_motion(problem, q, v, t)
        if C is not None:
            B = 0.5 * h * jax.jacfwd(C, argnums=0)(q, t).T  # (n, m)
        q1 = q + h * v + 0.5 * h * h * a

        A = jax.jacfwd(lambda x: p + d_terms(x)[0])(q1)
        n = q.shape[-1]
        Ainv = jax.vmap(lu_solve, in_axes=(None, 1), out_axes=1)(A, jnp.eye(n, dtype=q.dtype))
        if C is not None:
            AiB = Ainv @ B
        dq = jnp.zeros_like(q1)
        for _ in range(self.newton_iters):
            r = residual(q1, lam)
            if C is None:
                dq = Ainv @ r
                q1 = q1 - dq
            else:
                Jq = jax.jacfwd(C, argnums=0)(q1, t1)
                S = Jq @ AiB
                Air = Ainv @ r
                dlam = lu_solve(S, C(q1, t1) - Jq @ Air)
                dq = Air + AiB @ dlam
                q1 = q1 - dq
                lam = lam + dlam
        # Per coordinate, so that the test does not depend on the size of an unrelated coordinate (x = 1000
        # beside a stiff y hid y's divergence): each correction against its own coordinate's displacement scale
        # |q₁ᵢ| + |h||q̇ᵢ| (|h|: h < 0 in the backward substep of a composition), plus the rounding level of the
        # whole state, eps·max, for a coordinate at rest at 0 that is coupled to large ones.
        eps = jnp.finfo(q.dtype).eps
        own = jnp.abs(q1) + jnp.abs(h) * jnp.abs(v)
        scale = own + eps * jnp.max(own) + jnp.finfo(q.dtype).tiny
        converged = jnp.all(jnp.abs(dq) <= jnp.sqrt(eps) * scale)

        p1 = d_terms(q1)[1]
        # Legendre map q̇ ↔ p at the new point; start from the midpoint-velocity extrapolation.
        v1 = 2.0 * (q1 - q) / h - v
        for _ in range(self.legendre_iters):
            M1 = mass(problem, q1, v1, t1)
            v1 = v1 + solve(M1, p1 - _momenta(problem, q1, v1, t1), problem.solver)
        if C is not None:
            _, J1, cd, _ = constraint_terms(C, q1, v1, t1)
            MJt = solve(M1, J1.T, problem.solver)
            S = J1 @ MJt
            v1 = v1 - MJt @ solve(0.5 * (S + S.T), cd, problem.solver)
            p1 = _momenta(problem, q1, v1, t1)
        return (q1, v1, p1), converged


def _momenta(problem, q, qdot, t):
    """``p = ∂L/∂q̇``."""
    return jax.grad(problem.lagrangian, argnums=1)(q, qdot, as_time(t, q))
