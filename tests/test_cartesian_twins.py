"""Constrained Cartesian systems against their generalized-coordinate twins, and the seed's multipliers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl
from jaxlagrange import systems

RNG = np.random.default_rng(11)
DT, STEPS, SAVE = 1e-3, 300, 30

# (Cartesian system, its twin in angles, shared non-default parameters)
TWINS = {
    "plane": (
        "plane_pendulum_cartesian",
        "plane_pendulum",
        {"m": 1.3, "l": 0.7, "g": 9.5, "phi0": 2.2, "phidot0": 0.5},
    ),
    "spherical": (
        "spherical_pendulum_cartesian",
        "spherical_pendulum",
        {"m": 1.2, "l": 0.9, "g": 9.7, "theta0": 2.0, "phi0": 0.4, "thetadot0": 0.3, "phidot0": 2.0},
    ),
    "double": (
        "double_pendulum_cartesian",
        "double_pendulum",
        {"m1": 1.3, "m2": 0.6, "l1": 1.1, "l2": 0.7, "g": 9.7, "theta0": (1.8, 2.6), "thetadot0": (0.5, -1.0)},
    ),
    "sliding": (
        "sliding_pendulum_cartesian",
        "sliding_pendulum",
        {"m1": 1.7, "m2": 0.6, "l": 0.8, "g": 9.6, "x0": 0.2, "phi0": 1.3, "xdot0": 0.4, "phidot0": -1.0},
    ),
    "driven": (
        "driven_pendulum_cartesian",
        "driven_pendulum",
        {"m1": 1.4, "m2": 0.7, "l": 0.9, "g": 9.6, "A": 0.3, "omega": 4.0, "phi0": 0.8, "phidot0": 0.5},
    ),
}


@pytest.fixture(scope="module")
def runs():
    """RK4 trajectories of every twin pair from the same physical initial state."""
    out = {}
    for key, (cart_name, gen_name, params) in TWINS.items():
        cart, gen = systems.catalog()[cart_name](**params), systems.catalog()[gen_name](**params)
        tc = jl.simulate(cart, cart.q0, cart.qdot0, dt=DT, steps=STEPS, save_every=SAVE)
        tg = jl.simulate(gen, gen.q0, gen.qdot0, dt=DT, steps=STEPS, save_every=SAVE)
        out[key] = (cart, gen, tc, tg)
    return out


def points_and_velocities(system, traj):
    """The drawn points p(q, t) and their velocities ∂p/∂q q̇ + ∂p/∂t along a trajectory."""
    one = lambda q, qd, t: jax.jvp(system.positions, (q, t), (qd, jnp.ones_like(t)))
    return jax.vmap(one)(traj.q, traj.qdot, traj.t)


@pytest.mark.parametrize("key", sorted(TWINS))
@pytest.mark.slow
def test_cartesian_twin_reproduces_generalized_coordinates(runs, key):
    # Same physics two ways: the multiplier system's points and velocities equal those of the solved-constraint
    # system (angles mapped to positions by q = F(s, t)) at equal times, to 1e-8.
    cart, gen, tc, tg = runs[key]
    pos_g, vel_g = points_and_velocities(gen, tg)
    pos_c, vel_c = points_and_velocities(cart, tc)
    np.testing.assert_allclose(tc.t, tg.t)
    assert np.max(np.abs(pos_g[-1] - pos_g[0])) > 0.1  # it moved
    np.testing.assert_allclose(pos_c, pos_g, rtol=0, atol=1e-8)
    np.testing.assert_allclose(vel_c, vel_g, rtol=0, atol=1e-8)


@pytest.mark.slow
def test_sliding_support_horizontal_momentum(runs):
    # No horizontal external force on the Cartesian sliding support: m₁ ẋ₁ + m₂ ẋ₂ is conserved (and equals the
    # twin's (m₁ + m₂) ẋ + m₂ l φ̇ cos φ).
    cart, _gen, tc, tg = runs["sliding"]
    p = cart.params
    P = p["m1"] * tc.qdot[:, 0] + p["m2"] * tc.qdot[:, 2]
    P_gen = (p["m1"] + p["m2"]) * tg.qdot[:, 0] + p["m2"] * p["l"] * tg.qdot[:, 1] * jnp.cos(tg.q[:, 1])
    np.testing.assert_allclose(P, P[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(P, P_gen, rtol=1e-9)


@pytest.mark.slow
def test_driven_support_follows_the_drive(runs):
    # The driven support sits on x₁ = A cos ωt, y₁ = 0 at every saved time, as the seed's x = A cos ωt.
    cart, _, tc, _ = runs["driven"]
    p = cart.params
    np.testing.assert_allclose(tc.q[:, 0], p["A"] * np.cos(p["omega"] * np.asarray(tc.t)), atol=1e-12)
    np.testing.assert_allclose(tc.q[:, 1], 0.0, atol=1e-12)


def test_plane_pendulum_multiplier_is_the_seeds():
    # Seed: λ = −(m/2l²)(ẋ² + ẏ² − g y) = (m/2l²)(x ẍ + y ÿ + g y), and the radial part of constraint force plus
    # gravity is the centripetal −m v²/l.
    m, l, g = 1.3, 0.7, 9.5
    system = systems.plane_pendulum_cartesian(m=m, l=l, g=g)
    phi, w = RNG.uniform(-np.pi, np.pi, 16), RNG.normal(size=16) * 3
    q = np.stack([l * np.sin(phi), -l * np.cos(phi)], -1)
    v = np.stack([l * np.cos(phi) * w, l * np.sin(phi) * w], -1)

    def one(q, v):
        return (
            jl.multipliers(system)(q, v, 0.0),
            jl.constraint_forces(system)(q, v, 0.0),
            jl.accelerations(system)(q, v, 0.0),
        )

    lam, F, a = jax.jit(jax.vmap(one))(q, v)
    v2 = np.sum(v**2, -1)
    np.testing.assert_allclose(lam[:, 0], -m / (2 * l**2) * (v2 - g * q[:, 1]), rtol=1e-12)
    np.testing.assert_allclose(lam[:, 0], m / (2 * l**2) * (np.sum(q * a, -1) + g * q[:, 1]), rtol=1e-10)
    np.testing.assert_allclose(F, 2 * lam * q, rtol=1e-12)  # F = λ ∇C = 2λ (x, y)
    radial = np.sum(q / l * (np.asarray(F) + np.array([0.0, -m * g])), -1)
    np.testing.assert_allclose(radial, -m * v2 / l, rtol=1e-11)


def test_spherical_pendulum_multiplier_closed_form():
    # m r̈ = −m g ẑ + 2λ r with r·r̈ = −v² gives λ = −(m/2l²)(v² − g z); the seed's velocity constraint r·ṙ = 0.
    m, l, g = 1.2, 0.9, 9.7
    system = systems.spherical_pendulum_cartesian(m=m, l=l, g=g)
    th, ph = RNG.uniform(0.2, np.pi - 0.2, 16), RNG.uniform(-np.pi, np.pi, 16)
    wt, wp = RNG.normal(size=16) * 2, RNG.normal(size=16) * 2
    st, ct, sp_, cp = np.sin(th), np.cos(th), np.sin(ph), np.cos(ph)
    q = l * np.stack([st * cp, st * sp_, ct], -1)
    v = l * np.stack([ct * cp * wt - st * sp_ * wp, ct * sp_ * wt + st * cp * wp, -st * wt], -1)
    np.testing.assert_allclose(np.sum(q * v, -1), 0.0, atol=1e-13)
    lam = np.asarray(jax.jit(jax.vmap(lambda q, v: jl.multipliers(system)(q, v, 0.0)))(q, v))[:, 0]
    np.testing.assert_allclose(lam, -m / (2 * l**2) * (np.sum(v**2, -1) - g * q[:, 2]), rtol=1e-12)
