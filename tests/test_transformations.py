"""Transformations through every public door, with the default ``check=True``: the Lagrangian (or the constraint,
or the force) closes over the traced value, as research code writes it, and ``jax.grad``, ``jax.jvp`` and
``jax.vmap`` must agree with central finite differences (or a Python loop over the values)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl

pytestmark = pytest.mark.timeout(300)

G = 9.81
H = 1e-5  # central differences: error O(H²) ≈ 1e-10 on these smooth maps


def fd(f, x):
    return (f(x + H) - f(x - H)) / (2 * H)


def pendulum(R):
    # plane pendulum of length R (unit mass): L = ½R²φ̇² + gR cos φ
    return lambda q, v, t: 0.5 * R**2 * v[0] ** 2 + G * R * jnp.cos(q[0])


def rod(R):
    # the same pendulum in Cartesian coordinates, held on the circle x² + y² = R²
    L = lambda q, v, t: 0.5 * v @ v - G * q[1]
    C = lambda q, t: jnp.array([q @ q - R**2])
    return L, C


def cart_state(R):
    a = 0.7
    return jnp.array([R * jnp.sin(a), -R * jnp.cos(a)]), jnp.array([0.3 * R * jnp.cos(a), 0.3 * R * jnp.sin(a)])


def check_all(f, x0, xs):
    """grad and jvp of scalar ``f`` against finite differences at ``x0``; vmap against a Python loop on ``xs``."""
    ref = fd(f, x0)
    np.testing.assert_allclose(jax.grad(f)(x0), ref, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(jax.jvp(f, (x0,), (1.0,))[1], ref, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(jax.vmap(f)(xs), np.array([f(x) for x in xs]), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(jax.jit(jax.grad(f))(x0), ref, rtol=1e-6, atol=1e-9)


XS = jnp.array([0.8, 1.0, 1.3])


@pytest.mark.slow
def test_simulate_closure():
    def f(R):
        return jl.simulate(pendulum(R), jnp.array([0.5]), jnp.array([0.0]), dt=1e-3, steps=20).q[-1, 0]

    check_all(f, 0.8, XS)


@pytest.mark.slow
def test_simulate_closure_constrained_and_forces():
    # a constraint and a damping force that both close over the traced value
    def f(R):
        L, C = rod(R)
        Q = lambda q, v, t: -0.1 * R * v
        q0, v0 = cart_state(R)
        tr = jl.simulate(L, q0, v0, dt=1e-2, steps=20, constraints=C, forces=Q, method="variational")
        return tr.q[-1, 0] + tr.multipliers[-1, 0]

    check_all(f, 1.1, XS)


@pytest.mark.slow
def test_accelerations_multipliers_constraint_forces_closure():
    def acc(R):
        return jl.accelerations(pendulum(R))(jnp.array([0.4]), jnp.array([0.2]), 0.0)[0]

    def lam(R):
        L, C = rod(R)
        return jl.multipliers(L, C)(*cart_state(R), 0.0)[0]

    def force(R):
        L, C = rod(R)
        return jl.constraint_forces(L, C)(*cart_state(R), 0.0)[1]

    for f in (acc, lam, force):
        check_all(f, 1.1, XS)
    # and the closed form: λ = −(m / 2l²)(ẋ² + ẏ² − g y) for the rod of length R
    q, v = cart_state(1.1)
    np.testing.assert_allclose(lam(1.1), -(v @ v - G * q[1]) / (2 * 1.1**2), rtol=1e-12)


@pytest.mark.slow
def test_project_closure():
    def f(R):
        L, C = rod(R)
        q, v = jl.project(L, C, jnp.array([0.5, -0.7]), jnp.array([0.3, 0.1]))
        return q[0] + v[1]

    check_all(f, 1.1, XS)


@pytest.mark.slow
def test_lyapunov_closure():
    def f(R):
        return jl.lyapunov_exponent(pendulum(R), jnp.array([0.5]), jnp.array([0.0]), dt=1e-2, steps=20)

    check_all(f, 0.9, XS)


@pytest.mark.slow
def test_sweep_closure():
    # the swept model closes over an outer traced value too
    def f(R):
        model = lambda p: pendulum(R * p)
        tr = jl.sweep(model, jnp.array([1.0, 1.5]), jnp.array([0.5]), jnp.array([0.0]), dt=1e-2, steps=10)
        return tr.q[1, -1, 0]

    check_all(f, 0.9, XS)


def test_fit_closure():
    # jl.fit differentiates through a model whose Lagrangian is a plain closure over the fitted (traced) length,
    # not a Partial or a System; it recovers the length that generated the data (simulated at R = 1)
    observed = jl.simulate(pendulum(1.0), jnp.array([0.5]), jnp.array([0.0]), dt=0.05, steps=20)
    observed = jl.Trajectory(observed.t, observed.q, observed.qdot)
    res = jl.fit(pendulum, 1.2, observed, dt=0.05, steps=40, window=5)
    np.testing.assert_allclose(res.params, 1.0, rtol=1e-6)
