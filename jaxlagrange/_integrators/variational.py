"""Midpoint variational integrator (constrained: RATTLE-type), for any Lagrangian."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .._constraints import constraint_terms
from .._dynamics import _t, momenta
from .._linalg import cho_solve, cholesky, lu_solve
from .base import AbstractIntegrator


@dataclasses.dataclass(frozen=True)
class Variational(AbstractIntegrator):
    """Second-order symplectic integrator from the midpoint discrete Lagrangian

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
    """

    newton_iters: int = 4
    legendre_iters: int = 2
    order = 2

    def init(self, problem, q, qdot, t):
        return (q, qdot, momenta(problem.lagrangian)(q, qdot, t))

    def observe(self, problem, state):
        return state[0], state[1]

    def step(self, problem, state, t, dt):
        L, C = problem.lagrangian, problem.constraints
        q, v, p = state
        t = _t(t, q)
        h = jnp.asarray(dt, q.dtype)
        tm, t1 = t + 0.5 * h, t + h
        grad = jax.grad(L, argnums=(0, 1))

        Q = problem.forces

        def d_terms(q1):
            qm, vm = 0.5 * (q + q1), (q1 - q) / h
            Lq, Lv = grad(qm, vm, tm)
            if Q is not None:
                # discrete Lagrange–d'Alembert: the forcing F_d^± = (h/2) Q at the midpoint joins ∂L/∂q
                Lq = Lq + Q(qm, vm, tm)
            return 0.5 * h * Lq - Lv, 0.5 * h * Lq + Lv  # D1 L_d (+F_d^-), D2 L_d (+F_d^+)

        def residual(q1, lam):
            r = p + d_terms(q1)[0]
            if C is not None:
                r = r + B @ lam
            return r

        if C is None:
            a = problem.accelerations(q, v, t)
            lam = None
        else:
            a, lam = problem.solve(q, v, t)
            B = 0.5 * h * jax.jacfwd(C, argnums=0)(q, t).T  # (n, m)
        q1 = q + h * v + 0.5 * h * h * a

        A = jax.jacfwd(lambda x: p + d_terms(x)[0])(q1)
        n = q.shape[-1]
        Ainv = jax.vmap(lu_solve, in_axes=(None, 1), out_axes=1)(A, jnp.eye(n, dtype=q.dtype))
        if C is not None:
            AiB = Ainv @ B
        for _ in range(self.newton_iters):
            r = residual(q1, lam)
            if C is None:
                q1 = q1 - Ainv @ r
            else:
                Jq = jax.jacfwd(C, argnums=0)(q1, t1)
                S = Jq @ AiB
                Air = Ainv @ r
                dlam = lu_solve(S, C(q1, t1) - Jq @ Air)
                q1 = q1 - Air - AiB @ dlam
                lam = lam + dlam

        p1 = d_terms(q1)[1]
        # Legendre map q̇ ↔ p at the new point; start from the midpoint-velocity extrapolation.
        pfun = momenta(L)
        v1 = 2.0 * (q1 - q) / h - v
        for _ in range(self.legendre_iters):
            Lc = cholesky(problem.mass(q1, v1, t1))
            v1 = v1 + cho_solve(Lc, p1 - pfun(q1, v1, t1))
        if C is not None:
            _, J1, cd, _ = constraint_terms(C, q1, v1, t1)
            MJt = cho_solve(Lc, J1.T)
            S = J1 @ MJt
            v1 = v1 - MJt @ cho_solve(cholesky(0.5 * (S + S.T)), cd)
            p1 = pfun(q1, v1, t1)
        return (q1, v1, p1)
