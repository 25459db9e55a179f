"""Lyapunov exponents and flow Jacobians against closed forms and an independent two-trajectory estimate."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from helpers import double_pendulum
from jax.tree_util import Partial

import jaxlagrange as jl

pytestmark = pytest.mark.timeout(300)


def inverted_oscillator(k, q, v, t):
    # L = ½ẋ² + ½ k x²: ẍ = k x, eigenvalues ±√k
    return 0.5 * jnp.dot(v, v) + 0.5 * k * jnp.dot(q, q)


def harmonic(w, q, v, t):
    return 0.5 * jnp.dot(v, v) - 0.5 * w**2 * jnp.dot(q, q)


def pendulum(q, v, t):
    # plane pendulum by angle, g/l = 1: integrable, the period depends on the amplitude
    return 0.5 * v[0] ** 2 + jnp.cos(q[0])


@pytest.mark.parametrize("method, rtol", [("rk4", 1e-8), ("variational", 1e-4)])
def test_linear_system_exponent_is_its_eigenvalue(method, rtol):
    # ẍ = k x: the tangent evolves by exp(A t), so λ(T) = ln|exp(A T) δ0| / T exactly, and λ → √k
    k, dt, steps = 4.0, 0.01, 1000
    d0 = np.array([1.0, 0.0])
    lam = jl.lyapunov_exponent(
        Partial(inverted_oscillator, k),
        jnp.array([0.1]),
        jnp.array([0.0]),
        dt=dt,
        steps=steps,
        method=method,
        tangent=d0,
    )
    T = dt * steps
    A = np.array([[0.0, 1.0], [k, 0.0]])
    exact = np.log(np.linalg.norm(scipy.linalg.expm(A * T) @ d0)) / T
    assert abs(float(lam) - exact) <= rtol * exact
    # the transient ln|component of δ0 along the unstable direction| / T is 0.11 / T here
    assert abs(float(lam) - np.sqrt(k)) <= 0.02


def test_integrable_motion_has_zero_exponent():
    # harmonic oscillator: |δx| stays between 1/ω and ω times its start, so |λ(T)| ≤ ln ω / T → 0
    w, dt, steps = 2.0, 0.02, 2000
    lam = jl.lyapunov_exponent(Partial(harmonic, w), jnp.array([1.0]), jnp.array([0.0]), dt=dt, steps=steps)
    assert abs(float(lam)) <= np.log(w) / (dt * steps) + 1e-6


@pytest.mark.slow
def test_integrable_shear_decays_like_log_t_over_t():
    # pendulum libration: the period depends on the energy, so |δx| grows linearly in t (shear, no exponential
    # growth): |δx(t)| / t = exp(λ(t) t) / t levels off and λ(t) ≈ (ln t + const) / t
    lam, t, running = jl.lyapunov_exponent(
        pendulum, jnp.array([1.0]), jnp.array([0.0]), dt=0.05, steps=20000, renormalize_every=20, return_history=True
    )
    t, running = np.asarray(t), np.asarray(running)
    late = t >= 100.0
    per_t = np.exp(running[late] * t[late]) / t[late]
    assert per_t.max() <= 1.5 * per_t.min()
    slope = np.polyfit(np.log(t[late]), running[late] * t[late], 1)[0]
    assert 0.8 < slope < 1.2
    assert 0 < float(lam) < np.log(t[-1]) / t[-1]


@pytest.mark.slow
def test_chaotic_double_pendulum_positive_and_matches_two_trajectory_estimate():
    # high-energy double pendulum is chaotic: λ > 0; and the jvp (tangent) estimate equals the classical one from
    # a companion trajectory at distance ε, renormalized the same way (Benettin with finite differences)
    q0, v0 = jnp.array([2.0, 2.5]), jnp.array([0.0, 0.0])
    dt, block, n_blocks = 0.01, 10, 100
    d0 = jnp.array([1.0, -0.5, 0.3, 0.2]) / jnp.linalg.norm(jnp.array([1.0, -0.5, 0.3, 0.2]))
    lam = float(
        jl.lyapunov_exponent(
            double_pendulum, q0, v0, dt=dt, steps=block * n_blocks, renormalize_every=block, tangent=d0
        )
    )

    @jax.jit
    def flow(x):
        tr = jl.simulate(double_pendulum, x[:2], x[2:], dt=dt, steps=block, save_every=block, check=False)
        return jnp.concatenate([tr.q[-1], tr.qdot[-1]])

    eps = 1e-7
    x, y, total = jnp.concatenate([q0, v0]), jnp.concatenate([q0, v0]) + eps * d0, 0.0
    for _ in range(n_blocks):
        x, y = flow(x), flow(y)
        dist = float(jnp.linalg.norm(y - x))
        total += np.log(dist / eps)
        y = x + (eps / dist) * (y - x)
    lam_fd = total / (dt * block * n_blocks)
    assert lam > 0.5
    assert abs(lam - lam_fd) <= 1e-3 * lam


def test_flow_jacobian_harmonic_closed_form():
    # ẍ = −ω² x: ∂(x, ẋ)(t)/∂(x0, ẋ0) = [[cos ωt, sin ωt / ω], [−ω sin ωt, cos ωt]]
    w, dt, steps = 1.7, 0.01, 150
    J = jl.flow_jacobian(Partial(harmonic, w), jnp.array([0.3]), jnp.array([0.1]), dt=dt, steps=steps)
    wt = w * dt * steps
    exact = np.array([[np.cos(wt), np.sin(wt) / w], [-w * np.sin(wt), np.cos(wt)]])
    np.testing.assert_allclose(J, exact, atol=1e-9)


@pytest.mark.slow
def test_flow_jacobian_determinant_is_liouville():
    # Liouville in (q, q̇): phase volume is conserved in (q, p), so det ∂(q, q̇)/∂(q0, q̇0) = det M(q0) / det M(q(t))
    q0, v0 = jnp.array([[1.0, -0.5], [2.0, 1.0]]), jnp.array([[0.0, 0.3], [1.0, 0.0]])
    dt, steps = 0.005, 200
    J = jl.flow_jacobian(double_pendulum, q0, v0, dt=dt, steps=steps)
    assert J.shape == (2, 4, 4)
    tr = jl.simulate(double_pendulum, q0, v0, dt=dt, steps=steps, save_every=steps)
    M = jax.vmap(jl.mass_matrix(double_pendulum), in_axes=(0, 0, None))
    ratio = jnp.linalg.det(M(q0, v0, 0.0)) / jnp.linalg.det(M(tr.q[:, -1], tr.qdot[:, -1], 0.0))
    np.testing.assert_allclose(jnp.linalg.det(J), ratio, rtol=1e-6)


def test_bad_inputs():
    with pytest.raises(ValueError, match="renormalize_every"):
        jl.lyapunov_exponent(pendulum, jnp.array([1.0]), jnp.array([0.0]), dt=0.01, steps=100, renormalize_every=7)
    with pytest.raises(ValueError, match="tangent"):
        jl.lyapunov_exponent(pendulum, jnp.array([1.0]), jnp.array([0.0]), dt=0.01, steps=100, tangent=jnp.ones(3))
    with pytest.raises(ValueError, match="dt"):
        jl.flow_jacobian(pendulum, jnp.array([1.0]), jnp.array([0.0]), dt=-0.01, steps=100)
