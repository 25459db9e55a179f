"""Small dense solves written in plain ``jnp`` operations.

The engine solves one tiny system ``M x = b`` per batch element and per RK4 stage. A LAPACK custom call
(``jnp.linalg.solve``, ``cho_solve``) inside ``vmap`` + ``lax.scan`` deadlocks XLA:CPU on 2-core machines and is
slower for small ``n`` anyway, so every solve here is built from elementwise ops, which XLA vectorizes across the
batch. Sizes up to ``_UNROLL`` are fully unrolled (straight-line code); larger sizes use a ``fori_loop`` over
columns, so compile time stays flat as ``n`` grows.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

_UNROLL = 8


def ldl_solve_entries(A, rhs):
    """Solve ``A x = b`` for every ``b`` in ``rhs``, with ``A`` symmetric positive definite given entry by entry.

    ``A`` is an ``n × n`` nested list of scalars (only the lower triangle ``A[i][j]``, ``j ≤ i``, is read) and
    ``rhs`` a list of right-hand sides, each a list of ``n`` scalars; returns the solutions as lists of scalars.
    This is the engine's hot path for small ``n``: the factorization ``A = U D Uᵀ`` (``U`` unit lower triangular,
    ``D`` diagonal) needs no square roots and only the ``n`` reciprocals ``1/Dⱼ``, and working on scalars keeps the
    whole computation one elementwise expression, which XLA fuses into a single loop over the batch (building
    the ``(n, n)`` array in between makes XLA materialize it and evaluate its entries several times).
    """
    n = len(A)
    U = [[None] * n for _ in range(n)]
    D, R = [None] * n, [None] * n
    for j in range(n):
        W = [U[j][k] * D[k] for k in range(j)]  # row j of U D
        s = A[j][j]
        for k in range(j):
            s = s - W[k] * U[j][k]
        D[j] = s
        R[j] = 1 / s
        for i in range(j + 1, n):
            s = A[i][j]
            for k in range(j):
                s = s - U[i][k] * W[k]
            U[i][j] = s * R[j]
    out = []
    for b in rhs:
        y = list(b)
        for i in range(n):
            for k in range(i):
                y[i] = y[i] - U[i][k] * y[k]
        x = [None] * n
        for i in reversed(range(n)):
            s = y[i] * R[i]
            for k in range(i + 1, n):
                s = s - U[k][i] * x[k]
            x[i] = s
        out.append(x)
    return out


def cholesky(A: jax.Array) -> jax.Array:
    """Lower-triangular ``Lc`` with ``A = Lc Lcᵀ`` for a symmetric positive definite ``A`` of shape ``(n, n)``.

    An indefinite ``A`` gives NaN on the diagonal; callers check definiteness on concrete inputs beforehand.
    """
    n = A.shape[-1]
    if n <= _UNROLL:
        Lc = [[None] * n for _ in range(n)]
        zero = jnp.zeros((), A.dtype)
        for j in range(n):
            s = A[j, j]
            for k in range(j):
                s = s - Lc[j][k] * Lc[j][k]
            d = jnp.sqrt(s)
            Lc[j][j] = d
            for i in range(j + 1, n):
                s = A[i, j]
                for k in range(j):
                    s = s - Lc[i][k] * Lc[j][k]
                Lc[i][j] = s / d
        return jnp.stack([jnp.stack([Lc[i][j] if j <= i else zero for j in range(n)]) for i in range(n)])

    rows = jnp.arange(n)

    def column(j, Lc):
        # left-looking: v = A[:, j] - Lc[:, :j] Lc[j, :j]ᵀ; columns >= j of Lc are still zero.
        v = A[:, j] - Lc @ Lc[j]
        d = jnp.sqrt(v[j])
        col = jnp.where(rows >= j, v / d, 0.0)
        return Lc.at[:, j].set(col)

    return lax.fori_loop(0, n, column, jnp.zeros_like(A))


def _forward(Lc: jax.Array, b: jax.Array) -> jax.Array:
    """Solve ``Lc y = b`` for lower-triangular ``Lc``; ``b`` is ``(n,)`` or ``(n, k)``."""
    n = Lc.shape[-1]
    if n <= _UNROLL:
        y = []
        for i in range(n):
            s = b[i]
            for k in range(i):
                s = s - Lc[i, k] * y[k]
            y.append(s / Lc[i, i])
        return jnp.stack(y)

    def row(i, y):
        s = b[i] - Lc[i] @ y
        return y.at[i].set(s / Lc[i, i])

    return lax.fori_loop(0, n, row, jnp.zeros_like(b))


def _backward(Lc: jax.Array, y: jax.Array) -> jax.Array:
    """Solve ``Lcᵀ x = y`` for lower-triangular ``Lc``."""
    n = Lc.shape[-1]
    if n <= _UNROLL:
        x = [None] * n
        for i in reversed(range(n)):
            s = y[i]
            for k in range(i + 1, n):
                s = s - Lc[k, i] * x[k]
            x[i] = s / Lc[i, i]
        return jnp.stack(x)

    def row(r, x):
        i = n - 1 - r
        s = y[i] - Lc[:, i] @ x
        return x.at[i].set(s / Lc[i, i])

    return lax.fori_loop(0, n, row, jnp.zeros_like(y))


def cho_solve(Lc: jax.Array, b: jax.Array) -> jax.Array:
    """``A⁻¹ b`` from the Cholesky factor ``Lc`` of ``A``; ``b`` is ``(n,)`` or ``(n, k)``."""
    return _backward(Lc, _forward(Lc, b))


def spd_solve(A: jax.Array, b: jax.Array) -> jax.Array:
    """``A⁻¹ b`` for symmetric positive definite ``A``."""
    return cho_solve(cholesky(A), b)


def lu_solve(A: jax.Array, b: jax.Array) -> jax.Array:
    """``A⁻¹ b`` by Gaussian elimination without pivoting, for ``(n, n)`` ``A`` and ``(n,)`` ``b``.

    Used only for the variational integrator's Newton matrix ``∂R/∂q₁ ≈ −M/h + O(1)``, which is close to a
    definite matrix, so elimination without pivoting is stable there.
    """
    n = A.shape[-1]
    if n <= _UNROLL:
        A = [[A[i, j] for j in range(n)] for i in range(n)]
        b = [b[i] for i in range(n)]
        for k in range(n):
            for i in range(k + 1, n):
                f = A[i][k] / A[k][k]
                for j in range(k + 1, n):
                    A[i][j] = A[i][j] - f * A[k][j]
                b[i] = b[i] - f * b[k]
        x = [None] * n
        for i in reversed(range(n)):
            s = b[i]
            for j in range(i + 1, n):
                s = s - A[i][j] * x[j]
            x[i] = s / A[i][i]
        return jnp.stack(x)

    rows = jnp.arange(n)

    def eliminate(k, carry):
        A, b = carry
        f = jnp.where(rows > k, A[:, k] / A[k, k], 0.0)
        A = A - f[:, None] * A[k][None, :]
        b = b - f * b[k]
        return A, b

    U, y = lax.fori_loop(0, n, eliminate, (A, b))

    def row(r, x):
        i = n - 1 - r
        s = y[i] - U[i] @ x
        return x.at[i].set(s / U[i, i])

    return lax.fori_loop(0, n, row, jnp.zeros_like(y))
