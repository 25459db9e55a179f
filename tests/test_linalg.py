"""The plain-jnp solves against NumPy's LAPACK, and the scalar-entry hot path against the array path.

The engine solves ``M q̈ = f`` for every batch element and RK4 stage with these routines (no LAPACK call in the
hot loop, see ``_linalg``), so they must match ``numpy.linalg.solve`` to rounding for every size it meets.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import double_pendulum, double_pendulum_eom

import jaxlagrange as jl
from jaxlagrange import _linalg as la
from jaxlagrange import systems
from jaxlagrange._dynamics import el_accelerations, el_terms
from jaxlagrange._problem import make_problem


def _spd(rng, batch, n):
    X = rng.normal(size=(batch, n, n))
    return X @ np.swapaxes(X, 1, 2) + n * np.eye(n)


_spd_solve = jax.jit(jax.vmap(la.spd_solve))
_lu = jax.jit(jax.vmap(la.lu_solve))


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 9, 13, 16, 33, 64])
def test_spd_solve_matches_numpy(n):
    # SPD systems M x = b (mass matrices), one and several right-hand sides (the multiplier equations' M⁻¹Jᵀ):
    # the plain-jnp Gauss–Jordan solve equals LAPACK's solve to rounding
    rng = np.random.default_rng(n)
    A, b, B = _spd(rng, 4, n), rng.normal(size=(4, n)), rng.normal(size=(4, n, 3))
    x = np.asarray(_spd_solve(jnp.asarray(A), jnp.asarray(b)))
    ref = np.linalg.solve(A, b[..., None])[..., 0]
    assert np.max(np.abs(x - ref)) <= 1e-12 * max(1.0, np.max(np.abs(ref)))
    X = np.asarray(_spd_solve(jnp.asarray(A), jnp.asarray(B)))
    np.testing.assert_allclose(X, np.linalg.solve(A, B), rtol=0, atol=1e-12 * max(1.0, np.max(np.abs(X))))


@pytest.mark.parametrize("n", [1, 3, 12])
def test_spd_solve_refuses_indefinite(n):
    # a matrix with a negative eigenvalue is no mass matrix the "cholesky" solver takes: NaN, never a silent value
    rng = np.random.default_rng(40 + n)
    A = _spd(rng, 1, n)[0]
    A[n - 1, n - 1] = -A[n - 1, n - 1]
    assert np.min(np.linalg.eigvalsh(A)) < 0
    assert np.all(np.isnan(np.asarray(la.spd_solve(jnp.asarray(A), jnp.ones(n)))))


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6, 8])
@pytest.mark.slow
def test_ldl_entries_solve_matches_numpy(n):
    # the scalar-entry LDLᵀ solve (small-n hot path), batched under jit+vmap, several right-hand sides at once
    rng = np.random.default_rng(10 + n)
    A, B = _spd(rng, 8, n), rng.normal(size=(8, 3, n))

    def solve(A, B):
        ents = [[A[i, j] for j in range(n)] for i in range(n)]
        rhs = [[B[k, i] for i in range(n)] for k in range(3)]
        return jnp.stack([jnp.stack(x) for x in la.ldl_solve_entries(ents, rhs)])

    X = np.asarray(jax.jit(jax.vmap(solve))(jnp.asarray(A), jnp.asarray(B)))
    ref = np.linalg.solve(A[:, None], B[..., None])[..., 0]
    np.testing.assert_allclose(X, ref, rtol=0, atol=1e-12 * max(1.0, np.max(np.abs(ref))))


@pytest.mark.parametrize("n", [1, 2, 4, 8, 9, 16])
def test_lu_solve_near_definite(n):
    # the variational integrator's Newton matrix −M/h + O(1): LU without pivoting equals LAPACK's solve
    rng = np.random.default_rng(20 + n)
    h = 1e-2
    A = -_spd(rng, 4, n) / h + rng.normal(size=(4, n, n))
    b = rng.normal(size=(4, n))
    x = np.asarray(_lu(jnp.asarray(A), jnp.asarray(b)))
    ref = np.linalg.solve(A, b[..., None])[..., 0]
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-11 * np.max(np.abs(ref)))


def test_entries_path_matches_closed_form_double_pendulum():
    # q̈ of the double pendulum from the scalar-entry path equals the hand-derived closed form
    rng = np.random.default_rng(3)
    q, v = jnp.asarray(rng.uniform(-2, 2, (16, 2))), jnp.asarray(rng.uniform(-2, 2, (16, 2)))
    a = jax.jit(jax.vmap(lambda q, v: el_accelerations(make_problem(double_pendulum), q, v, 0.0)))(q, v)
    np.testing.assert_allclose(np.asarray(a), np.asarray(jax.vmap(double_pendulum_eom)(q, v)), atol=1e-12)


def _charged_chain(q, qdot, t):
    # a vectorized Lagrangian with cumsum, dot, explicit time and a velocity-dependent (magnetic-like) term
    n = q.shape[0]
    vx = jnp.cumsum(jnp.cos(q) * qdot)
    vy = jnp.cumsum(jnp.sin(q) * qdot)
    A = 0.3 * jnp.sin(q + 0.5 * t)
    return 0.5 * jnp.sum(vx**2 + vy**2) + jnp.dot(A, qdot) + 9.81 * jnp.sum(jnp.cumsum(jnp.cos(q))) / n


def _force(q, qdot, t):
    return -0.1 * qdot * (1 + t)


@pytest.mark.parametrize("n", [2, 3])
def test_entries_path_matches_array_path(n):
    # two derivative routes for M and f (forward mode on scalar entries vs linearize of ∂L/∂q̇ on arrays) agree
    assert make_problem(_charged_chain).routed(jnp.zeros(n), jnp.zeros(n), 0.0).route == (
        "entries" if n == 2 else "arrays"
    )
    rng = np.random.default_rng(n)
    q, v = jnp.asarray(rng.uniform(-1, 1, (4, n))), jnp.asarray(rng.uniform(-1, 1, (4, n)))
    t = 0.7
    M, f = jax.jit(jax.vmap(lambda a, b: el_terms(make_problem(_charged_chain, forces=_force), a, b, t)))(q, v)

    def array_route(q, v):
        p = jax.grad(_charged_chain, argnums=1)
        Mr = jax.jacfwd(p, argnums=1)(q, v, t)
        _, dp = jax.jvp(lambda a, s: p(a, v, s), (q, jnp.asarray(t)), (v, jnp.ones(())))
        return Mr, jax.grad(_charged_chain)(q, v, t) - dp + _force(q, v, t)

    Mr, fr = jax.jit(jax.vmap(array_route))(q, v)
    np.testing.assert_allclose(np.asarray(M), np.asarray(Mr), atol=1e-12)
    np.testing.assert_allclose(np.asarray(f), np.asarray(fr), atol=1e-12)
    a = jax.jit(jax.vmap(lambda a, b: el_accelerations(make_problem(_charged_chain, forces=_force), a, b, t)))(q, v)
    np.testing.assert_allclose(
        np.asarray(a), np.linalg.solve(np.asarray(Mr), np.asarray(fr)[..., None])[..., 0], atol=1e-11
    )


def _chain_closed_form(q, v, g=9.81):
    # unit masses and rods: M_ij = (N − max(i, j)) cos(θᵢ − θⱼ), and the Euler–Lagrange equations
    # Σ_j M_ij θ̈ⱼ = −Σ_j (N − max(i, j)) sin(θᵢ − θⱼ) θ̇ⱼ² − g (N − i) sin θᵢ (0-based i, j), derived by hand
    n = q.shape[-1]
    i = np.arange(n)
    c = n - np.maximum(i[:, None], i[None, :])
    d = q[:, None] - q[None, :]
    return np.linalg.solve(c * np.cos(d), -(c * np.sin(d)) @ (v * v) - g * (n - i) * np.sin(q))


@pytest.mark.parametrize("N", [16, 32])
def test_chain_accelerations_match_closed_form(N):
    # the catalog's N-link chain on the array route (autodiff M and f, Gauss–Jordan solve): θ̈ equals the
    # hand-derived closed form, solved by LAPACK, at random states
    system = systems.catalog()["chain"](N=N)
    assert make_problem(system).routed(jnp.zeros(N), jnp.zeros(N), 0.0).route == "arrays"
    rng = np.random.default_rng(N)
    q, v = rng.uniform(-np.pi, np.pi, (8, N)), rng.uniform(-2, 2, (8, N))
    a = np.asarray(jax.jit(jax.vmap(lambda q, v: jl.accelerations(system)(q, v, 0.0)))(q, v))
    ref = np.stack([_chain_closed_form(*x) for x in zip(q, v)])
    np.testing.assert_allclose(a, ref, rtol=0, atol=1e-10 * max(1.0, np.max(np.abs(ref))))
