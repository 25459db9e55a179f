"""Small dense solves written in plain ``jnp`` operations.

The engine solves one tiny system ``M x = b`` per batch element and per RK4 stage. A LAPACK custom call
(``jnp.linalg.solve``, ``cho_solve``) inside ``vmap`` + ``lax.scan`` deadlocks XLA:CPU on 2-core machines and is
slower for small ``n`` anyway, so every solve here is built from elementwise ops, which XLA vectorizes across the
batch. The symmetric positive definite solve of the array route (``spd_solve``) is one ``fori_loop`` over the
pivots, whose compile time does not grow with ``n``; the LU solves are unrolled up to ``_UNROLL``.
``ldl_solve_entries`` works on scalar entries for the engine's fused small-``n`` hot path.

``solve``/``solve_entries`` pick the factorization named by a problem's ``solver``: ``"cholesky"`` (symmetric
positive definite; on entries a square-root-free ``LDLᵀ``, NaN at a pivot ≤ 0 as on arrays),
``"lu"`` (partial pivoting, any invertible matrix) and ``"pinv"`` (least squares by the pseudo-inverse, as the
Lagrangian Neural Networks formula does; that one uses LAPACK's eigendecomposition, see its note).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

_UNROLL = 8
# pivots per trip of the Gauss–Jordan loop: fewer loop trips for a larger body. Measured on the N-link chain at
# N = 32 (CPU time): 4 pivots per trip cut the solve's time by 30 % against 1; 8 gained less than 10 % more at N = 32,
# nothing at N = 64, and compiled a third longer.
_GJ_UNROLL = 4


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
        # a pivot ≤ 0 (M no longer positive definite) gives NaN, as ``spd_solve``'s does on the array route: the
        # failure flag must not depend on the route (this one would solve on through an indefinite M)
        R[j] = jnp.where(s > 0, 1 / s, jnp.nan)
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


def spd_solve(A: jax.Array, b: jax.Array) -> jax.Array:
    """``A⁻¹ b`` for a symmetric positive definite ``(n, n)`` ``A``; ``b`` is ``(n,)`` or ``(n, k)``.

    Gauss–Jordan elimination without pivoting on ``[A | b]`` in a ``fori_loop`` over the pivots,
    ``_GJ_UNROLL`` pivots per trip: pivot ``k`` scales row ``k`` by ``1/A_kk`` and subtracts ``A_ik`` times it
    from every other row ``i``, which leaves ``[I | A⁻¹ b]``. The pivots are those of ``A = U D Uᵀ`` (the
    leading Schur complements), all positive for a definite ``A``, so no pivoting is needed; a pivot ``≤ 0``
    (``A`` not positive definite) gives NaN, as a Cholesky factor would.

    Why not a Cholesky factorization: under ``vmap`` every operation here is one elementwise update of the whole
    batch's ``(n, n + k)`` arrays in one small loop body, so compile time does not grow with ``n``, and it is one
    loop instead of a factorization plus two substitutions. It does ``n²(n + k)`` multiply-adds against
    ``n³/3 + 2n²k``, but in a fixed-shape loop the trailing-submatrix savings cannot be had without masking.
    Measured on the ``N``-link chain (batch 256, RK4, ``benchmarks/bench_chain.py``): the unrolled Cholesky
    it replaced for ``n ≤ 8`` compiled 2.5–3.5× longer and ran 1.6–1.8× slower; the blocked one for larger ``n``
    compiled in 16 s at ``N = 16`` (wall-clock, shared machine). Also tried and slower: a fully unrolled
    right-looking Cholesky on shrinking static slices (28 s of CPU time to compile at ``N = 32``), blocked
    Gauss–Jordan with rank-8 updates (as outer products or batched matrix products), and Gaussian elimination
    on shrinking static blocks with a blocked back substitution.
    """
    n = A.shape[-1]
    vec = b.ndim == 1
    X = jnp.concatenate([A, (b[:, None] if vec else b).astype(A.dtype)], axis=1)
    rows = jnp.arange(n)
    nan = jnp.array(jnp.nan, A.dtype)

    def pivot(k, X):
        row = lax.dynamic_index_in_dim(X, k, axis=0, keepdims=False)
        col = lax.dynamic_index_in_dim(X, k, axis=1, keepdims=False)
        p = lax.dynamic_index_in_dim(row, k, keepdims=False)
        row = row * jnp.where(p > 0, 1 / p, nan)
        X = X - jnp.where(rows == k, 0.0, col)[:, None] * row[None, :]
        return lax.dynamic_update_index_in_dim(X, row, k, axis=0)

    X = lax.fori_loop(0, n, pivot, X, unroll=_GJ_UNROLL)
    return X[:, n] if vec else X[:, n:]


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
        return spd_solve(A, b)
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
