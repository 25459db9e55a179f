"""The scalar-entry route: Euler–Lagrange and constraint terms built one scalar entry at a time.

Why: on the original array program every ``jvp`` in one coordinate carries a dense tangent whose other entries are
zeros that XLA cannot drop. On the scalarized program (``_scalarize``) JAX's symbolic zeros skip every term that
does not depend on the differentiated coordinate, and derivatives plus the ``LDLᵀ`` solve are one straight-line
elementwise computation that XLA fuses into a single loop over the batch. Forward mode only: tracing reverse mode
costs far more per primitive. ``_route`` decides when this route is used; ``_backends.entries`` is the backend
that evaluates the engine's terms, solves and projections from these entries.

Everything here works on lists of 0-d arrays: ``M`` is a nested list (``M[i][j]`` and ``M[j][i]`` are the same
object), vectors are lists. A state may come as ``(n,)`` arrays or as tuples of ``n`` scalars: the integrators
carry a batch as one ``(B,)`` array per coordinate (``vmap`` of a function of tuples), because stacking the
entries into ``(n,)`` arrays inside a step makes XLA:CPU build concatenations that it does not vectorize.

With ``problem.fast_math`` the scalarized programs evaluate ``sin``/``cos`` by ``_fastmath`` polynomials (NaN
outside their range: the caller redoes such a step exactly).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from ._calls import call_forces
from ._scalarize import scalarize

if TYPE_CHECKING:
    from ._problem import Problem


def put(xs: list, i: int, x) -> list:
    """``xs`` with entry ``i`` replaced by ``x``."""
    return xs[:i] + [x] + xs[i + 1 :]


def dot(xs: list, ys: list):
    """``Σ_k xs[k] ys[k]`` of two lists of scalars."""
    out = xs[0] * ys[0]
    for x, y in zip(xs[1:], ys[1:]):
        out = out + x * y
    return out


def split(x) -> list:
    """The entries of a ``(n,)`` array, or of a tuple of scalars, as a list of scalars."""
    if isinstance(x, tuple):
        return list(x)
    return [x[i] for i in range(x.shape[-1])]


def shaped_like(x, entries: list):
    """``entries`` in the form of ``x``: a tuple of scalars for a tuple, else one ``(n,)`` array."""
    return tuple(entries) if isinstance(x, tuple) else jnp.stack(entries)


def example(x):
    """An ``(n,)`` stand-in for ``x`` (array or tuple of scalars), for tracing a function of ``(n,)`` arrays."""
    if isinstance(x, tuple):
        return jax.ShapeDtypeStruct((len(x),), jnp.result_type(x[0]))
    return x


def el_entries(problem: Problem, q, qdot, t, *, mass_only: bool = False):
    """``(M, f)`` of ``M q̈ = f`` as a nested list and a list of scalars, by forward mode on the scalarized ``L``.

    With ``p_i = ∂L/∂q̇_i`` (a ``jvp`` in the scalar ``q̇_i`` alone), ``M_ij = ∂p_i/∂q̇_j`` is a ``jvp`` in ``q̇_j``,
    and ``f_i = ∂L/∂q_i − (∂p_i/∂q) q̇ − ∂p_i/∂t + Q_i`` takes one ``jvp`` along ``(q̇, 1)``. ``t`` has ``q``'s
    dtype. With ``mass_only``, ``f`` is ``None``.
    """
    g = scalarize(problem.lagrangian, example(q), example(qdot), t, fast_math=problem.fast_math)
    qs, vs = split(q), split(qdot)
    n = len(qs)
    dtype = jnp.result_type(qs[0])
    one = jnp.ones((), dtype)

    def Ls(qs_, vs_, t_):
        return g(qs_, vs_, t_)[0][()]

    def p(i, qs_, vs_, t_):
        return jax.jvp(lambda x: Ls(qs_, put(vs_, i, x), t_), (vs_[i],), (one,))[1]

    M = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            M[i][j] = M[j][i] = jax.jvp(lambda x, i=i, j=j: p(i, qs, put(vs, j, x), t), (vs[j],), (one,))[1]
    if mass_only:
        return M, None
    Lq = [jax.jvp(lambda x, i=i: Ls(put(qs, i, x), vs, t), (qs[i],), (one,))[1] for i in range(n)]
    one_t = jnp.ones_like(t)
    dp = [jax.jvp(lambda q_, t_, i=i: p(i, q_, vs, t_), (qs, t), (vs, one_t))[1] for i in range(n)]
    f = [Lq[i] - dp[i] for i in range(n)]
    Q = problem.forces
    if Q is not None:
        Qf = lambda a, b, c: jnp.asarray(call_forces(Q, a, b, c), dtype=dtype)  # noqa: E731
        Qs = scalarize(Qf, example(q), example(qdot), t, fast_math=problem.fast_math)(qs, vs, t)[0]
        f = [f[i] + Qs[i] for i in range(n)]
    return M, f


def constraint_entries(problem: Problem, q, qdot, t, *, holonomic_only: bool = False):
    """``(c, A, d, b)`` as lists of scalars (``A`` as a list of rows): the values ``c = C(q, t)``, the rows
    ``A = [∂C/∂q; ∂D/∂q̇]`` of the velocity-level constraints ``A q̇ + … = d``, their values ``d`` and the bias ``b``
    of their time derivative ``A q̈ + b = 0`` (see ``_constraints.stacked_terms``), by forward mode on the
    scalarized constraints: column ``i`` of ``J = ∂C/∂q`` is a ``jvp`` in the scalar ``q_i`` alone. With
    ``holonomic_only``, the velocity constraints ``D`` are left out."""
    C, D = problem.constraints, problem.velocity_constraints
    qs, vs = split(q), split(qdot)
    n = len(qs)
    dtype = jnp.result_type(qs[0])
    one = jnp.ones((), dtype)
    one_t = jnp.ones_like(t)
    c, A, d, b = [], [], [], []
    if C is not None:
        Cg = scalarize(lambda a, s: jnp.asarray(C(a, s), dtype=dtype), example(q), t, fast_math=problem.fast_math)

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
    if D is not None and not holonomic_only:
        Df = lambda a, v, s: jnp.asarray(D(a, v, s), dtype=dtype)  # noqa: E731
        Dg = scalarize(Df, example(q), example(qdot), t, fast_math=problem.fast_math)

        def Ds(qs_, vs_, t_):
            return list(Dg(qs_, vs_, t_)[0])

        cols = [jax.jvp(lambda x, i=i: Ds(qs, put(vs, i, x), t), (vs[i],), (one,))[1] for i in range(n)]
        A += [[cols[i][a] for i in range(n)] for a in range(len(cols[0]))]
        dd, bb = jax.jvp(lambda qs_, t_: Ds(qs_, vs, t_), (qs, t), (vs, one_t))
        d += dd
        b += bb
    return c, A, d, b
