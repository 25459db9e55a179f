"""Small dense solves written in plain ``jnp`` operations.

The engine solves one tiny system ``M x = b`` per batch element and per RK4 stage. A LAPACK custom call
(``jnp.linalg.solve``, ``cho_solve``) inside ``vmap`` + ``lax.scan`` deadlocks XLA:CPU on 2-core machines and is
slower for small ``n`` anyway, so every solve here is built from elementwise ops, which XLA vectorizes across the
batch. Sizes up to ``_UNROLL`` are fully unrolled (straight-line code); larger sizes use a ``fori_loop`` over
blocks of ``_BLOCK`` columns whose body is matrix products plus one unrolled ``_BLOCK × _BLOCK`` block, so compile
time stays flat as ``n`` grows. ``ldl_solve_entries`` works on scalar entries for the engine's fused small-``n``
hot path.

``solve``/``solve_entries`` pick the factorization named by a problem's ``solver``: ``"cholesky"`` (symmetric
positive definite; on entries a square-root-free ``LDLᵀ``, which also solves a negative definite matrix),
``"lu"`` (partial pivoting, any invertible matrix) and ``"pinv"`` (least squares by the pseudo-inverse, as the
Lagrangian Neural Networks formula does; that one uses LAPACK's eigendecomposition, see its note).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

_UNROLL = 8
_BLOCK = 8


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


def _cholesky_unrolled(A: jax.Array) -> list:
    """Entries of the Cholesky factor of a small ``(n, n)`` array, as a nested list (upper entries ``None``).

    One reciprocal square root per column: the other entries of the column are products, not divisions.
    """
    n = A.shape[-1]
    Lc = [[None] * n for _ in range(n)]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s = s - Lc[j][k] * Lc[j][k]
        r = lax.rsqrt(s)
        Lc[j][j] = s * r
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s = s - Lc[i][k] * Lc[j][k]
            Lc[i][j] = s * r
    return Lc


def _as_array(Lc: list, dtype) -> jax.Array:
    zero = jnp.zeros((), dtype)
    return jnp.stack([jnp.stack([x if x is not None else zero for x in row]) for row in Lc])


def _padded(A: jax.Array, n_pad: int) -> jax.Array:
    """``A`` bordered by an identity block to size ``n + n_pad`` (its Cholesky factor is bordered the same way)."""
    if n_pad == 0:
        return A
    n = A.shape[-1]
    out = jnp.eye(n + n_pad, dtype=A.dtype)
    return out.at[:n, :n].set(A)


def cholesky(A: jax.Array) -> jax.Array:
    """Lower-triangular ``Lc`` with ``A = Lc Lcᵀ`` for a symmetric positive definite ``A`` of shape ``(n, n)``.

    Up to ``_UNROLL`` fully unrolled. Beyond, blocked right-looking Cholesky in a ``fori_loop`` over blocks of
    ``_BLOCK`` columns (``A`` bordered by an identity to a multiple of ``_BLOCK``): each block computes its
    columns left-looking within the block, on whole columns (diagonal block and panel at once), then updates the
    matrix as ``A ← A − P Pᵀ`` with the block's columns ``P``. The ``O(n³)`` work is one matrix product per block
    and the compiled loop body does not grow with ``n``. An indefinite ``A`` gives NaN; callers check definiteness
    on concrete inputs beforehand.
    """
    n = A.shape[-1]
    if n <= _UNROLL:
        return _as_array(_cholesky_unrolled(A), A.dtype)
    b = _BLOCK
    N = -(-n // b) * b
    A = _padded(A, N - n)
    rows = jnp.arange(N)

    def block(k, carry):
        A, Lc = carry
        s = k * b
        cols = []
        for j in range(b):
            v = lax.dynamic_index_in_dim(A, s + j, axis=1, keepdims=False)
            for i in range(j):
                v = v - cols[i] * lax.dynamic_index_in_dim(cols[i], s + j, keepdims=False)
            r = lax.rsqrt(lax.dynamic_index_in_dim(v, s + j, keepdims=False))
            cols.append(jnp.where(rows >= s + j, v * r, 0.0))
        P = jnp.stack(cols, axis=1)
        return A - P @ P.T, lax.dynamic_update_slice(Lc, P, (0, s))

    Lc = lax.fori_loop(0, N // b, block, (A, jnp.zeros_like(A)))[1]
    return Lc[:n, :n]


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
    bs = _BLOCK
    N = -(-n // bs) * bs
    Lc = _padded(Lc, N - n)
    y0 = jnp.zeros((N,) + b.shape[1:], b.dtype).at[:n].set(b)
    rows = jnp.arange(N).reshape((N,) + (1,) * (b.ndim - 1))

    def block(k, y):
        # rows s..s+bs: L_kk y_k = b_k − L[k, :s] y[:s]  (y[s:] still holds b: masked out of the product)
        s = k * bs
        Lrow = lax.dynamic_slice_in_dim(Lc, s, bs, axis=0)
        r = lax.dynamic_slice_in_dim(y, s, bs, axis=0) - Lrow @ jnp.where(rows < s, y, 0.0)
        Lkk = lax.dynamic_slice_in_dim(Lrow, s, bs, axis=1)
        yk = []
        for i in range(bs):
            acc = r[i]
            for j in range(i):
                acc = acc - Lkk[i, j] * yk[j]
            yk.append(acc / Lkk[i, i])
        return lax.dynamic_update_slice_in_dim(y, jnp.stack(yk), s, axis=0)

    return lax.fori_loop(0, N // bs, block, y0)[:n]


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
    bs = _BLOCK
    N = -(-n // bs) * bs
    Lc = _padded(Lc, N - n)
    x0 = jnp.zeros((N,) + y.shape[1:], y.dtype).at[:n].set(y)
    rows = jnp.arange(N).reshape((N,) + (1,) * (y.ndim - 1))

    def block(r, x):
        # rows s..s+bs: L_kkᵀ x_k = y_k − L[s+bs:, k]ᵀ x[s+bs:]
        s = (N // bs - 1 - r) * bs
        Lcol = lax.dynamic_slice_in_dim(Lc, s, bs, axis=1)
        rhs = lax.dynamic_slice_in_dim(x, s, bs, axis=0) - Lcol.T @ jnp.where(rows >= s + bs, x, 0.0)
        Lkk = lax.dynamic_slice_in_dim(Lcol, s, bs, axis=0)
        xk = [None] * bs
        for i in reversed(range(bs)):
            acc = rhs[i]
            for j in range(i + 1, bs):
                acc = acc - Lkk[j, i] * xk[j]
            xk[i] = acc / Lkk[i, i]
        return lax.dynamic_update_slice_in_dim(x, jnp.stack(xk), s, axis=0)

    return lax.fori_loop(0, N // bs, block, x0)[:n]


def cho_solve(Lc: jax.Array, b: jax.Array) -> jax.Array:
    """``A⁻¹ b`` from the Cholesky factor ``Lc`` of ``A``; ``b`` is ``(n,)`` or ``(n, k)``."""
    return _backward(Lc, _forward(Lc, b))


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


def lu_solve_pivoted(A: jax.Array, b: jax.Array) -> jax.Array:
    """``A⁻¹ b`` by Gaussian elimination with partial pivoting, for any invertible ``(n, n)`` ``A``; ``b`` is
    ``(n,)`` or ``(n, k)``.

    Written out (no LAPACK ``getrf``: the deadlock above) as a ``fori_loop`` over the pivot columns on the
    augmented matrix ``[A | b]``, unrolled for small ``n``. The pivot row is found with ``argmax`` and swapped in
    with a gather, so under ``vmap`` every batch element pivots on its own.
    """
    n = A.shape[-1]
    vec = b.ndim == 1
    B = b[:, None] if vec else b
    Mx = jnp.concatenate([A, B.astype(A.dtype)], axis=1)
    rows = jnp.arange(n)

    def eliminate(k, Mx):
        p = jnp.argmax(jnp.where(rows >= k, jnp.abs(Mx[:, k]), -1.0))
        rk, rp = Mx[k], Mx[p]
        Mx = Mx.at[p].set(rk).at[k].set(rp)
        f = jnp.where(rows > k, Mx[:, k] / Mx[k, k], 0.0)
        return Mx - f[:, None] * Mx[k][None, :]

    Mx = lax.fori_loop(0, n, eliminate, Mx, unroll=n <= _UNROLL)
    U, Y = Mx[:, :n], Mx[:, n:]

    def back(r, X):
        i = n - 1 - r
        return X.at[i].set((Y[i] - U[i] @ X) / U[i, i])

    X = lax.fori_loop(0, n, back, jnp.zeros_like(Y), unroll=n <= _UNROLL)
    return X[:, 0] if vec else X


def pinv_solve(A: jax.Array, b: jax.Array) -> jax.Array:
    """``A⁺ b``, the least-squares solution of smallest norm, for a symmetric ``A`` (a mass matrix).

    This is the Lagrangian Neural Networks formula ``q̈ = (∇²_q̇ L)⁺ (…)``: finite for any ``∂²L/∂q̇²``, singular
    or indefinite, as a freshly initialised network's is. It calls LAPACK (``eigh``): there is no plain-``jnp``
    eigendecomposition, so under ``vmap`` + ``lax.scan`` on a 2-core CPU prefer small batches or ``"lu"``.
    """
    return jnp.linalg.pinv(0.5 * (A + A.T), hermitian=True) @ b


def solve(A: jax.Array, b: jax.Array, solver: str = "cholesky") -> jax.Array:
    """``A⁻¹ b`` (or ``A⁺ b``) by the named ``solver``; ``b`` is ``(n,)`` or ``(n, k)``."""
    if solver == "cholesky":
        return cho_solve(cholesky(A), b)
    if solver == "lu":
        return lu_solve_pivoted(A, b)
    if solver == "pinv":
        return pinv_solve(A, b)
    raise ValueError(f"unknown solver {solver!r}")


def solve_entries(A: list, rhs: list, solver: str = "cholesky") -> list:
    """``solve`` on entries: ``A`` a nested list of scalars, ``rhs`` a list of right-hand sides (lists of scalars).

    ``"cholesky"`` stays on entries (``ldl_solve_entries``, the fused hot path); the others stack the entries into
    arrays once and solve there.
    """
    if solver == "cholesky":
        return ldl_solve_entries(A, rhs)
    n = len(A)
    Am = jnp.stack([jnp.stack([A[i][j] for j in range(n)]) for i in range(n)])
    B = jnp.stack([jnp.stack(r) for r in rhs], axis=1)  # (n, k)
    X = solve(Am, B, solver)
    return [[X[i, c] for i in range(n)] for c in range(len(rhs))]
