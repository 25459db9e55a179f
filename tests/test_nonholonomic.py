"""Velocity (nonholonomic) constraints A(q, t) q̇ + a(q, t) = 0 with the same multiplier machinery, against
closed-form solutions."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl

G = 9.81


def test_knife_edge_on_inclined_plane():
    # A knife edge (skate) on a plane inclined at α, blade along θ, no sideways slip: ẋ sin θ − ẏ cos θ = 0.
    # With θ = ωt and rest at the origin: x = (g sin α / 2ω²) sin² ωt, y = (g sin α / 2ω²)(ωt − ½ sin 2ωt).
    m, I, alpha, w = 1.3, 0.2, 0.4, 1.7
    L = lambda q, v, t: 0.5 * m * (v[0] ** 2 + v[1] ** 2) + 0.5 * I * v[2] ** 2 + m * G * jnp.sin(alpha) * q[0]  # noqa: E731
    D = lambda q, v, t: jnp.array([v[0] * jnp.sin(q[2]) - v[1] * jnp.cos(q[2])])  # noqa: E731
    tr = jl.simulate(L, jnp.zeros(3), jnp.array([0.0, 0.0, w]), dt=1e-3, steps=3000, velocity_constraints=D, save_every=100)
    t = np.asarray(tr.t)
    k = G * np.sin(alpha) / (2 * w**2)
    np.testing.assert_allclose(tr.q[:, 0], k * np.sin(w * t) ** 2, atol=1e-9)
    np.testing.assert_allclose(tr.q[:, 1], k * (w * t - 0.5 * np.sin(2 * w * t)), atol=1e-9)
    np.testing.assert_allclose(tr.q[:, 2], w * t, atol=1e-10)
    # the sideways constraint force is the multiplier times ∂D/∂q̇ = (sin θ, −cos θ, 0)
    assert tr.multipliers.shape == (t.size, 1)
    np.testing.assert_allclose(np.asarray(D(tr.q[-1], tr.qdot[-1], 0.0)), 0.0, atol=1e-13)


def test_rolling_disk_rolls_on_a_circle():
    # Vertical disk rolling without slipping: ẋ = R φ̇ cos θ, ẏ = R φ̇ sin θ. θ̇ and φ̇ stay constant and the
    # contact point runs on a circle of radius R φ̇ / θ̇ (closed form).
    m, R = 1.0, 0.3
    I_roll, I_turn = 0.5 * m * R**2, 0.25 * m * R**2

    def L(q, v, t):
        return 0.5 * m * (v[0] ** 2 + v[1] ** 2) + 0.5 * I_turn * v[2] ** 2 + 0.5 * I_roll * v[3] ** 2

    def D(q, v, t):
        th = q[2]
        return jnp.array([v[0] - R * v[3] * jnp.cos(th), v[1] - R * v[3] * jnp.sin(th)])

    thd, phid = 0.8, 2.0
    q0 = jnp.zeros(4)
    v0 = jnp.array([R * phid, 0.0, thd, phid])
    sys_ = jl.System(L, velocity_constraints=D, q0=q0, qdot0=v0)
    tr = jl.simulate(sys_, q0, v0, dt=1e-2, steps=800, save_every=100)
    t = np.asarray(tr.t)
    rho = R * phid / thd
    np.testing.assert_allclose(tr.q[:, 0], rho * np.sin(thd * t), atol=1e-8)
    np.testing.assert_allclose(tr.q[:, 1], rho * (1 - np.cos(thd * t)), atol=1e-8)
    np.testing.assert_allclose(tr.qdot[:, 2:], np.broadcast_to([thd, phid], (t.size, 2)), atol=1e-10)
    # energy is conserved: the rolling constraint does no work
    E = np.asarray([jl.energy(L)(a, b, 0.0) for a, b in zip(tr.q, tr.qdot)])
    np.testing.assert_allclose(E, E[0], rtol=1e-10)


def test_velocity_constraint_errors():
    L = lambda q, v, t: 0.5 * v @ v  # noqa: E731
    D = lambda q, v, t: jnp.array([v[0] - v[1]])  # noqa: E731
    with pytest.raises(ValueError, match="initial velocity violates"):
        jl.simulate(L, jnp.zeros(2), jnp.array([1.0, 0.0]), dt=0.01, steps=2, velocity_constraints=D)
    with pytest.raises(ValueError, match="need method='rk4'"):
        jl.simulate(L, jnp.zeros(2), jnp.ones(2), dt=0.01, steps=2, velocity_constraints=D, method="variational")
    qp, vp = jl.project(L, None, jnp.zeros(2), jnp.array([1.0, 0.0]), velocity_constraints=D)
    np.testing.assert_allclose(vp, [0.5, 0.5], rtol=1e-14)  # the nearest admissible velocity in the kinetic metric
