"""Holonomic constraints ``C_α(q, t) = 0`` by Lagrange multipliers.

Sign as in the seed: ``L̃ = L + λ^α C_α``, so ``∂L/∂q − d/dt ∂L/∂q̇ + λ^α ∂C_α/∂q + Q = 0``, i.e.
``M q̈ = f + Jᵀ λ`` with ``J = ∂C/∂q``. Differentiating ``C`` twice along the motion,
``C̈ = J q̈ + b = 0`` with ``b = q̇ᵀ C_qq q̇ + 2 C_qt q̇ + C_tt``. Eliminating ``q̈`` gives the Schur complement
system ``(J M⁻¹ Jᵀ) λ = −(J M⁻¹ f + b)``, solved with the same Cholesky routine as ``M``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from ._dynamics import (
    _el_entries,
    _mass_entries,
    _t,
    el_terms,
    mass_matrix,
    use_entries,
)
from ._linalg import cho_solve, cholesky, ldl_solve_entries
from ._scalarize import scalarize
from ._system import resolve, resolve_velocity


def constraint_terms(C, q, qdot, t):
    """``(C, J, Ċ, b)``: the constraint values, ``J = ∂C/∂q``, ``Ċ = J q̇ + ∂C/∂t`` and ``b = C̈ − J q̈``."""
    t = _t(t, q)
    one = jnp.ones_like(t)
    c = C(q, t)
    J = jax.jacfwd(C, argnums=0)(q, t)

    def cdot(q_, t_):
        return jax.jvp(C, (q_, t_), (qdot, one))[1]

    cd, b = jax.jvp(cdot, (q, t), (qdot, one))
    return c, J, cd, b


def velocity_constraint_terms(D, q, qdot, t):
    """``(A, d, b)`` for velocity constraints ``D(q, q̇, t) = A(q, t) q̇ + a(q, t) = 0``: ``A = ∂D/∂q̇``, the value
    ``d = D(q, q̇, t)`` and ``b = Ḋ − A q̈ = (∂D/∂q) q̇ + ∂D/∂t`` (one ``jvp`` along ``(q̇, 0, 1)``)."""
    t = _t(t, q)
    A = jax.jacfwd(D, argnums=1)(q, qdot, t)
    d, b = jax.jvp(D, (q, qdot, t), (qdot, jnp.zeros_like(qdot), jnp.ones_like(t)))
    return A, d, b


def stacked_terms(C, D, q, qdot, t):
    """``(A, d, b)`` for holonomic ``C`` and velocity constraints ``D`` together: rows ``[J; ∂D/∂q̇]`` of the
    velocity-level constraints ``A q̇ + … = d``, and the bias ``b`` of their time derivative ``A q̈ + b = 0``."""
    rows = []
    if C is not None:
        _, J, cd, b = constraint_terms(C, q, qdot, t)
        rows.append((J, cd, b))
    if D is not None:
        rows.append(velocity_constraint_terms(D, q, qdot, t))
    A, d, b = (jnp.concatenate(x, axis=0) for x in zip(*rows))
    return A, d, b


def _dot(xs, ys):
    out = xs[0] * ys[0]
    for x, y in zip(xs[1:], ys[1:]):
        out = out + x * y
    return out


def _constraint_entries(C, D, q, qdot, t):
    """``(c, A, d, b)``: the values ``c = C(q, t)`` and the ``(A, d, b)`` of ``stacked_terms``, as lists of scalars
    (rows of ``A``), by forward mode on the scalarized constraints (``scalarize``): column ``i`` of ``J = ∂C/∂q``
    is a ``jvp`` in the scalar ``q_i`` alone, as in ``_el_entries``."""
    n = q.shape[-1]
    qs = [q[i] for i in range(n)]
    vs = [qdot[i] for i in range(n)]
    one = jnp.ones((), q.dtype)
    one_t = jnp.ones_like(t)
    c, A, d, b = [], [], [], []

    def put(xs, i, x):
        return xs[:i] + [x] + xs[i + 1 :]

    if C is not None:
        Cg = scalarize(C, q, t)

        def Cs(qs_, t_):
            return list(Cg(qs_, t_)[0])

        cols = [jax.jvp(lambda x, i=i: Cs(put(qs, i, x), t), (qs[i],), (one,))[1] for i in range(n)]
        A += [[cols[i][a] for i in range(n)] for a in range(len(cols[0]))]

        def cdot(qs_, t_):
            return jax.jvp(Cs, (qs_, t_), (vs, one_t))[1]

        c += Cs(qs, t)
        cd, bb = jax.jvp(cdot, (qs, t), (vs, one_t))
        d += cd
        b += bb
    if D is not None:
        Dg = scalarize(D, q, qdot, t)

        def Ds(qs_, vs_, t_):
            return list(Dg(qs_, vs_, t_)[0])

        cols = [jax.jvp(lambda x, i=i: Ds(qs, put(vs, i, x), t), (vs[i],), (one,))[1] for i in range(n)]
        A += [[cols[i][a] for i in range(n)] for a in range(len(cols[0]))]
        dd, bb = jax.jvp(lambda qs_, t_: Ds(qs_, vs, t_), (qs, t), (vs, one_t))
        d += dd
        b += bb
    return c, A, d, b


def constrained_accelerations(L, C, forces, q, qdot, t, D=None):
    """``(q̈, λ)`` solving ``M q̈ = f + Aᵀλ``, ``A q̈ + b = 0``, with ``A = J`` (and the velocity-constraint rows
    ``∂D/∂q̇`` below it when ``D`` is given).

    With ``a₀ = M⁻¹ f`` and ``Y = M⁻¹ Aᵀ``: ``(A Y) λ = −(A a₀ + b)`` and ``q̈ = a₀ + Y λ``. For small ``n`` every
    quantity is kept as scalar entries (``_el_entries``, ``ldl_solve_entries``) so that XLA fuses the whole
    computation into one loop over the batch; otherwise the same equations on arrays with Cholesky solves.
    (The choice is ``use_entries``.)
    """
    t = _t(t, q)
    n = q.shape[-1]
    if use_entries(L, q, qdot, t):
        M, f = _el_entries(L, forces, q, qdot, t)
        _, A, _, b = _constraint_entries(C, D, q, qdot, t)
        m = len(A)
        a0, *Y = ldl_solve_entries(M, [f] + A)
        S = [[_dot(A[a], Y[c]) for c in range(m)] for a in range(m)]
        r = [-(_dot(A[a], a0) + b[a]) for a in range(m)]
        (lam,) = ldl_solve_entries(S, [r])
        qdd = [a0[i] + _dot([Y[a][i] for a in range(m)], lam) for i in range(n)]
        return jnp.stack(qdd), jnp.stack(lam)
    M, f = el_terms(L, forces, q, qdot, t)
    J, _, b = stacked_terms(C, D, q, qdot, t)
    Lc = cholesky(M)
    a0 = cho_solve(Lc, f)
    MJt = cho_solve(Lc, J.T)  # (n, m)
    S = J @ MJt
    lam = cho_solve(cholesky(0.5 * (S + S.T)), -(J @ a0 + b))
    return a0 + MJt @ lam, lam


def multipliers(
    L: Callable,
    constraints: Callable | None = None,
    forces: Callable | None = None,
    *,
    velocity_constraints: Callable | None = None,
) -> Callable:
    """``λ(q, q̇, t)``, shape ``(m,)``: the Lagrange multipliers of ``L̃ = L + λ^α C_α``.

    For the plane pendulum in Cartesian coordinates, ``λ = −(m / 2l²)(ẋ² + ẏ² − g y)``. With velocity
    constraints, their multipliers follow the holonomic ones (shape ``(m + k,)``).
    """
    L, constraints, forces = resolve(L, constraints, forces)
    D = resolve_velocity(L, velocity_constraints)
    if constraints is None and D is None:
        raise ValueError("multipliers needs constraints: pass constraints=C or a System that has them")
    return lambda q, qdot, t: constrained_accelerations(L, constraints, forces, q, qdot, t, D)[1]


def constraint_forces(
    L: Callable,
    constraints: Callable | None = None,
    forces: Callable | None = None,
    *,
    velocity_constraints: Callable | None = None,
) -> Callable:
    """``F(q, q̇, t) = λ^α ∂C_α/∂q``, shape ``(n,)``: the generalized force that holds the motion on ``C = 0``
    (plus ``λ^β ∂D_β/∂q̇`` for velocity constraints ``D``)."""
    L, constraints, forces = resolve(L, constraints, forces)
    D = resolve_velocity(L, velocity_constraints)
    lam = multipliers(L, constraints, forces, velocity_constraints=D)

    def F(q, qdot, t):
        A = stacked_terms(constraints, D, q, qdot, t)[0]
        return A.T @ lam(q, qdot, t)

    return F


def project_state(L, C, q, qdot, t, iters: int, D=None):
    """Mass-weighted projection onto ``C(q, t) = 0`` and ``J q̇ + ∂C/∂t = 0`` (and ``D(q, q̇, t) = 0``).

    Positions: ``iters`` Newton steps ``q ← q − M⁻¹Jᵀ (J M⁻¹ Jᵀ)⁻¹ C(q)``, the smallest correction in the kinetic
    metric ``M = ∂²L/∂q̇²``. Velocities: the exact linear projection ``q̇ ← q̇ − M⁻¹Aᵀ (A M⁻¹ Aᵀ)⁻¹ r`` with ``A``
    and ``r`` the stacked velocity-level constraints and their residuals. ``M`` is taken once at the incoming
    state: it only weights the correction, the fixed point is the same. For small ``n`` this runs on scalar
    entries (as ``constrained_accelerations`` does), so XLA fuses it into a few loops over the batch.
    """
    t = _t(t, q)
    n = q.shape[-1]
    if use_entries(L, q, qdot, t):
        M = _mass_entries(L, q, qdot, t)

        def correct(x, A, r):
            Y = ldl_solve_entries(M, A)
            S = [[_dot(A[a], Y[c]) for c in range(len(A))] for a in range(len(A))]
            (mu,) = ldl_solve_entries(S, [r])
            return jnp.stack([x[i] - _dot([Y[a][i] for a in range(len(A))], mu) for i in range(n)])

        if C is not None:
            for _ in range(iters):
                c, A, _, _ = _constraint_entries(C, None, q, qdot, t)
                q = correct(q, A, c)
        _, A, d, _ = _constraint_entries(C, D, q, qdot, t)
        return q, correct(qdot, A, d)
    Lc = cholesky(mass_matrix(L)(q, qdot, t))

    def correct(x, J, r):
        MJt = cho_solve(Lc, J.T)
        S = J @ MJt
        return x - MJt @ cho_solve(cholesky(0.5 * (S + S.T)), r)

    if C is not None:
        for _ in range(iters):
            J = jax.jacfwd(C, argnums=0)(q, t)
            q = correct(q, J, C(q, t))
    A, d, _ = stacked_terms(C, D, q, qdot, t)
    qdot = correct(qdot, A, d)
    return q, qdot
