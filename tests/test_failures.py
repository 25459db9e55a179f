"""Honest failure in the library: diverged trajectories are flagged exactly, impossible runs are refused up front,
and every bad input gets a ValueError that names it instead of NaN, garbage or a deep traceback."""

import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl

pytestmark = pytest.mark.timeout(300)


def stiff(q, v, t, k=1e6):
    return 0.5 * v @ v - 0.5 * k * q @ q


def test_stiff_batch_flags_exactly_the_diverged_elements():
    # RK4 is unstable for ω·dt = 100 ≫ 2.8: every trajectory that starts off 0 grows without bound; x ≡ 0 stays
    q0 = jnp.array([[0.0], [1.0], [0.5], [2.0]])
    tr = jl.simulate(stiff, q0, jnp.zeros_like(q0), dt=0.1, steps=400)
    finite = np.all(np.isfinite(np.asarray(tr.q)), axis=(-1, -2))
    np.testing.assert_array_equal(np.asarray(tr.ok), [True, False, False, False])
    np.testing.assert_array_equal(np.asarray(tr.ok), finite)
    for i in (1, 2, 3):
        bad = ~np.isfinite(np.asarray(tr.q[i, :, 0])) | ~np.isfinite(np.asarray(tr.qdot[i, :, 0]))
        # RK4's amplification at ω dt = 100 is ≈ (ω dt)⁴/24 = 4·10⁶ per step: the first step is flagged as a
        # runaway, long before the state overflows
        assert tr.failed_at[i] == 1 < np.flatnonzero(bad)[0]
    assert tr.failed_at[0] == -1
    first = min(float(tr.t[int(tr.failed_at[i])]) for i in (1, 2, 3))
    with pytest.raises(jl.SimulationError, match=rf"3 of 4 trajectories failed.*the first by t = {first:.6g}:"):
        jl.raise_if_failed(tr)
    assert jl.raise_if_failed(tr._replace(ok=tr.ok[:1], failed_at=tr.failed_at[:1])) is not None


def singular_later(q, v, t):
    # L = ½ x² ẋ²: with y = x²/2 it is the free particle ½ẏ², so from x = 1, ẋ = −1 (ẏ = −1) the motion reaches
    # y = 0, where the mass matrix M = x² vanishes, at t = 0.5; beyond, no real motion exists
    return 0.5 * q[0] ** 2 * v[0] ** 2


@pytest.mark.parametrize("method", ["rk4", "variational"])
def test_mass_matrix_singular_mid_run_is_flagged(method):
    tr = jl.simulate(singular_later, jnp.array([1.0]), jnp.array([-1.0]), dt=1e-2, steps=100, method=method)
    assert not bool(tr.ok)
    t_fail = float(tr.t[int(tr.failed_at)])
    # the variational step stops converging at the singularity; RK4 steps over x = 0 and runs on a few steps of
    # finite values until the state overflows: no per-step test sees a mass matrix that is singular between steps
    assert 0.4 < t_fail <= (0.6 if method == "variational" else 0.8)
    # well before the singularity the motion is the exact one, x = sqrt(1 − 2t)
    np.testing.assert_allclose(tr.q[40, 0], np.sqrt(1 - 2 * 0.4), rtol=1e-3)


def test_variational_newton_divergence_is_flagged_not_garbage():
    # a stiff quartic well, L = ½q̇² − ¼kq⁴ with k = 10⁴: the implicit midpoint step's chord-Newton iteration
    # diverges for dt = 0.1 ≫ 1/√k, and the very first step must be flagged
    L = lambda q, v, t: 0.5 * v @ v - 0.25e4 * jnp.sum(q**4)
    tr = jl.simulate(L, jnp.array([1.0]), jnp.array([0.0]), dt=0.1, steps=50, method="variational")
    assert not bool(tr.ok)
    assert int(tr.failed_at) == 1
    # the same well at dt = 10⁻³ (ω dt ≈ 0.1) converges at every step
    assert bool(jl.simulate(L, jnp.array([1.0]), jnp.array([0.0]), dt=1e-3, steps=50, method="variational").ok)


def test_no_failure_is_ok_everywhere():
    L = lambda q, v, t: 0.5 * v @ v - 0.5 * q @ q
    tr = jl.simulate(L, jnp.ones((3, 2)), jnp.zeros((3, 2)), dt=1e-2, steps=100, method="variational")
    assert np.asarray(tr.ok).all() and (np.asarray(tr.failed_at) == -1).all()
    np.testing.assert_allclose(tr.q[:, -1], np.cos(1.0), rtol=1e-4)  # harmonic oscillator, x = cos t


def test_huge_output_is_refused_in_under_a_second():
    tic = time.perf_counter()
    with pytest.raises(ValueError, match="save_every"):
        jl.simulate(stiff, jnp.array([1.0]), jnp.array([0.0]), dt=1e-3, steps=10**9)
    assert time.perf_counter() - tic < 1.0
    with pytest.raises(ValueError, match="more than the limit"):
        jl.simulate(stiff, jnp.array([1.0]), jnp.array([0.0]), dt=1e-3, steps=1000, max_output_bytes=1000)


def indefinite(q, v, t):
    # L = q̇₁q̇₂ − q₁q₂: M = [[0, 1], [1, 0]] is invertible but indefinite; the EL equations are q̈ = −q
    return v[0] * v[1] - q[0] * q[1]


def negative(q, v, t):
    # L = −½q̇² + ½q²: M = −1, negative definite; the EL equation is again q̈ = −q
    return -0.5 * v @ v + 0.5 * q @ q


@pytest.mark.parametrize("L, kind", [(indefinite, "indefinite"), (negative, "negative definite")])
@pytest.mark.slow
def test_non_positive_mass_matrix_is_refused_alike_or_solved_by_lu(L, kind):
    n = 2 if L is indefinite else 1
    q, v = jnp.arange(1.0, n + 1), jnp.zeros(n)
    for call in (
        lambda: jl.accelerations(L)(q, v, 0.0),
        lambda: jl.simulate(L, q, v, dt=1e-2, steps=10),
    ):
        with pytest.raises(ValueError, match=f"{kind}.*solver='lu'"):
            call()
    np.testing.assert_allclose(jl.accelerations(L, solver="lu")(q, v, 0.0), -q, rtol=1e-14)
    tr = jl.simulate(L, q, v, dt=1e-2, steps=100, solver="lu")
    np.testing.assert_allclose(tr.q[-1], q * np.cos(1.0), rtol=1e-8)  # q(t) = q0 cos t
    # and under jit (no value check possible) the lu route is what solves it, exactly
    np.testing.assert_allclose(jax.jit(jl.accelerations(L, solver="lu"))(q, v, 0.0), -q, rtol=1e-14)


def test_redundant_constraints_are_refused_not_nan():
    L = lambda q, v, t: 0.5 * v @ v - 9.81 * q[1]
    C = lambda q, t: jnp.array([q @ q - 1.0, 2.0 * (q @ q - 1.0)])  # the same rod twice
    q, v = jnp.array([0.6, -0.8]), jnp.zeros(2)
    with pytest.raises(ValueError, match="not independent"):
        jl.multipliers(L, C)(q, v, 0.0)
    with pytest.raises(ValueError, match="not independent"):
        jl.constraint_forces(L, C)(q, v, 0.0)


def test_project_onto_unreachable_surface_is_refused():
    L = lambda q, v, t: 0.5 * v @ v
    C = lambda q, t: jnp.array([q @ q + 1.0])  # |q|² = −1: no real point
    with pytest.raises(ValueError, match="not reached"):
        jl.project(L, C, jnp.array([0.5, 0.5]), jnp.zeros(2))


def test_small_bad_inputs_get_named_value_errors():
    L = lambda q, v, t: 0.5 * v @ v
    with pytest.raises(ValueError, match="no coordinates"):
        jl.simulate(L, jnp.zeros(0), jnp.zeros(0), dt=0.1, steps=1)
    with pytest.raises(ValueError, match="t0 must be a finite"):
        jl.simulate(L, jnp.zeros(1), jnp.zeros(1), dt=0.1, steps=1, t0=float("nan"))
    with pytest.raises(ValueError, match="real floating-point scalar"):
        jl.simulate(lambda q, v, t: 1, jnp.zeros(1), jnp.zeros(1), dt=0.1, steps=1)
    with pytest.raises(ValueError, match="real floating-point scalar"):
        jl.simulate(lambda q, v, t: (1 + 1j) * v @ v, jnp.zeros(1), jnp.zeros(1), dt=0.1, steps=1)
    q32 = jnp.zeros(1, jnp.float32)
    for dt in (1e-50, 1e300):
        with pytest.raises(ValueError, match="float32"):
            jl.simulate(L, q32, q32, dt=dt, steps=1)


def test_constraint_returning_a_list_works_like_an_array():
    L = lambda q, v, t: 0.5 * v @ v - 9.81 * q[1]
    q, v = jnp.array([0.6, -0.8]), jnp.array([0.8, 0.6])
    as_list = jl.multipliers(L, lambda q, t: [q @ q - 1.0])(q, v, 0.0)
    as_array = jl.multipliers(L, lambda q, t: jnp.array([q @ q - 1.0]))(q, v, 0.0)
    np.testing.assert_allclose(as_list, as_array, rtol=1e-15)
    # closed form for the unit rod with unit mass: λ = −½(ẋ² + ẏ² − g y)
    np.testing.assert_allclose(as_array[0], -0.5 * (v @ v - 9.81 * q[1]), rtol=1e-13)


def test_sweep_refuses_what_simulate_refuses():
    model = lambda p: lambda q, v, t: 0.5 * p * v @ v - 0.5 * q @ q
    with pytest.raises(ValueError, match="coordinates|shape"):
        # the model's L uses 2 coordinates (v @ v broadcasts), but a q0 of the wrong size must not give NaN
        jl.sweep(
            lambda p: lambda q, v, t: 0.5 * p * v[0] ** 2 + v[2],
            jnp.ones(2),
            jnp.zeros(2),
            jnp.zeros(2),
            dt=0.1,
            steps=2,
        )
    with pytest.raises(ValueError, match="parameter value 1.*singular"):
        jl.sweep(model, jnp.array([1.0, 0.0]), jnp.ones(1), jnp.zeros(1), dt=0.1, steps=2)
    with pytest.raises(ValueError, match="non-finite"):
        jl.sweep(model, jnp.ones(2), jnp.array([jnp.nan]), jnp.zeros(1), dt=0.1, steps=2)


def test_coarse_projected_run_is_not_flagged():
    # the Cartesian pendulum at a coarse dt = 0.05: one projection step leaves |C| ~ 1e-11 (above rounding, far
    # below any drift); the run is accurate (the rod length holds to 1e-10) and must not be flagged
    from jaxlagrange import systems

    pc = systems.catalog()["plane_pendulum_cartesian"]()
    tr = jl.simulate(pc, pc.q0, pc.qdot0, dt=0.05, steps=400)
    assert bool(tr.ok)
    l = float(pc.params["l"]) if "l" in pc.params else 1.0
    assert np.max(np.abs(np.sum(np.asarray(tr.q) ** 2, axis=-1) - l**2)) < 1e-9


def test_spectrum_bound_clears_only_what_lapack_clears():
    # the value checks clear a mass matrix or a constraint Gram matrix without LAPACK when an LDLᵀ bound proves it
    # positive definite with λ_min/λ_max ≥ 1e-8. Oracle: numpy's eigvalsh. The bound must never clear a matrix
    # whose true spectrum fails (soundness), and must clear well-conditioned ones (it is not vacuous)
    from jaxlagrange._checks import _CERTIFY_MIN, _certified

    rng = np.random.default_rng(7)
    for k in range(1, 7):
        Q = np.linalg.qr(rng.normal(size=(3000, k, k)))[0]
        lam = 10.0 ** rng.uniform(-12, 0, size=(3000, k)) * rng.choice([1, 1, 1, -1], size=(3000, k))
        lam[:1000] = 10.0 ** rng.uniform(-1, 0, size=(1000, k))  # condition numbers ≤ 10
        lam[1000:1100, 0] = 0.0  # singular
        G = np.einsum("bij,bj,bkj->bik", Q, lam, Q)
        G = 0.5 * (G + np.swapaxes(G, -1, -2)) * 10.0 ** rng.uniform(-20, 20, size=(3000, 1, 1))
        ok = np.asarray(_certified(jnp.asarray(G)))
        eig = np.linalg.eigvalsh(G)
        assert np.all(eig[ok, 0] > 0)
        assert np.all(eig[ok, 0] >= _CERTIFY_MIN * (1 - 1e-9) * eig[ok, -1])
        assert ok[:1000].all()
        assert not ok[1000:1100].any()
