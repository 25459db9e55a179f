"""Holonomic constraints by Lagrange multipliers: closed forms, no drift over long coarse runs, errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl

G, M_, L_ = 9.81, 1.3, 0.9


def cart_pendulum(q, v, t):
    # the seed's plane pendulum in Cartesian coordinates: L = ½ m (ẋ² + ẏ²) − m g y
    return 0.5 * M_ * v @ v - M_ * G * q[1]


def rod(q, t):
    return jnp.array([q @ q - L_**2])


def _on_circle(theta, omega):
    q = jnp.array([L_ * jnp.sin(theta), -L_ * jnp.cos(theta)])
    v = jnp.array([L_ * jnp.cos(theta), L_ * jnp.sin(theta)]) * omega
    return q, v


def test_multiplier_and_radial_force_match_seed():
    # λ = −(m/2l²)(ẋ² + ẏ² − g y); the constraint force plus gravity has radial component −m v²/l.
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, v = _on_circle(rng.uniform(-3, 3), rng.normal())
        lam = jl.multipliers(cart_pendulum, rod)(q, v, 0.0)
        np.testing.assert_allclose(lam, [-(M_ / (2 * L_**2)) * (v @ v - G * q[1])], rtol=1e-12)
        F = jl.constraint_forces(cart_pendulum, rod)(q, v, 0.0)
        np.testing.assert_allclose(F, 2 * lam[0] * q, rtol=1e-12)
        radial = (q / L_) @ (F + jnp.array([0.0, -M_ * G]))
        np.testing.assert_allclose(radial, -M_ * (v @ v) / L_, rtol=1e-12)
        # and the seed's constrained EOM m ẍ = −(m/l²)(v² − g y) x
        a = jl.accelerations(cart_pendulum, rod)(q, v, 0.0)
        np.testing.assert_allclose(a, -(v @ v - G * q[1]) * q / L_**2 - jnp.array([0.0, G]), rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("method", ["rk4", "variational"])
@pytest.mark.slow
def test_no_drift_over_1e5_coarse_steps(method):
    # dt = 1e-2 over 10⁵ steps: |C| ≤ 1e-10, |dC/dt| ≤ 1e-8; variational energy bounded with no secular drift.
    q0, v0 = _on_circle(1.0, 0.0)  # released at 1 rad (57°)
    tr = jl.simulate(cart_pendulum, q0, v0, dt=1e-2, steps=100_000, method=method, constraints=rod, save_every=50)
    C = np.asarray(jax.vmap(rod, (0, None))(tr.q, 0.0))
    Cdot = np.asarray(2 * jnp.sum(tr.q * tr.qdot, axis=-1))
    E = np.asarray(jax.vmap(jl.energy(cart_pendulum), (0, 0, None))(tr.q, tr.qdot, 0.0))
    rel = np.abs(E - E[0]) / np.abs(E[0])
    print(f"{method}: max|C| {np.abs(C).max():.2e}, max|dC/dt| {np.abs(Cdot).max():.2e}, energy err {rel.max():.2e}")
    assert np.abs(C).max() <= 1e-10
    assert np.abs(Cdot).max() <= 1e-8
    assert tr.multipliers.shape == (tr.t.shape[0], 1)
    if method == "variational":
        assert rel.max() <= 1e-3
        half = len(rel) // 2
        assert rel[half:].max() < 1.5 * rel[:half].max()


@pytest.mark.parametrize("method", ["rk4", "variational"])
@pytest.mark.slow
def test_rheonomic_bead_on_rotating_rod(method):
    # Bead on a rod rotating at ω, C = x sin ωt − y cos ωt: r(t) = r₀ cosh ωt (∂C/∂t and ∂²C/∂t² terms).
    w = 1.5
    L = lambda q, v, t: 0.5 * v @ v  # noqa: E731
    C = lambda q, t: jnp.array([q[0] * jnp.sin(w * t) - q[1] * jnp.cos(w * t)])  # noqa: E731
    r0 = 0.5
    q0, v0 = jnp.array([r0, 0.0]), jnp.array([0.0, r0 * w])
    tr = jl.simulate(L, q0, v0, dt=1e-3, steps=1000, method=method, constraints=C, save_every=100)
    r = np.linalg.norm(np.asarray(tr.q), axis=-1)
    tol = 1e-10 if method == "rk4" else 1e-5
    np.testing.assert_allclose(r, r0 * np.cosh(w * np.asarray(tr.t)), rtol=tol)
    # the rod pushes the bead sideways: constraint force ⊥ rod, of size 2 m ω ṙ (Coriolis)
    F = jax.vmap(jl.constraint_forces(L, C))(tr.q, tr.qdot, tr.t)
    rdot = r0 * w * np.sinh(w * np.asarray(tr.t))
    np.testing.assert_allclose(np.linalg.norm(np.asarray(F), axis=-1), 2 * w * rdot, rtol=1e-4, atol=1e-12)


@pytest.mark.slow
def test_constrained_batch_equals_loop():
    # a vmapped constrained batch equals one-by-one runs
    states = [_on_circle(th, om) for th, om in [(0.3, 1.0), (2.0, -0.5), (-1.0, 0.0)]]
    q0 = jnp.stack([s[0] for s in states])
    v0 = jnp.stack([s[1] for s in states])
    for method in ("rk4", "variational"):
        tr = jl.simulate(cart_pendulum, q0, v0, dt=1e-2, steps=20, constraints=rod, method=method)
        for i in range(3):
            one = jl.simulate(cart_pendulum, q0[i], v0[i], dt=1e-2, steps=20, constraints=rod, method=method)
            np.testing.assert_allclose(tr.q[i], one.q, atol=1e-13)
            np.testing.assert_allclose(tr.multipliers[i], one.multipliers, rtol=1e-11)


@pytest.mark.slow
def test_project_puts_state_on_surface():
    # project moves an off-surface state onto C = 0 and J q̇ = 0 (mass-weighted: radial correction for a circle)
    q, v = jnp.array([0.5, -0.6]), jnp.array([0.3, 0.4])
    qp, vp = jl.project(cart_pendulum, rod, q, v)
    np.testing.assert_allclose(qp @ qp, L_**2, rtol=1e-14)
    np.testing.assert_allclose(qp @ vp, 0.0, atol=1e-14)
    np.testing.assert_allclose(qp / jnp.linalg.norm(qp), q / jnp.linalg.norm(q), rtol=1e-14)
    # batched, and then accepted by simulate
    qb, vb = jl.project(cart_pendulum, rod, jnp.stack([q, 2 * q]), jnp.stack([v, v]))
    jl.simulate(cart_pendulum, qb, vb, dt=0.01, steps=2, constraints=rod)


@pytest.mark.parametrize(
    "q0,v0,C,match",
    [
        (jnp.array([0.5, -0.6]), jnp.zeros(2), rod, r"off the constraint surface: max \|C\(q0, t0\)\| = 0\.2"),
        (jnp.array([0.0, -L_]), jnp.array([0.0, 0.5]), rod, "initial velocity violates the constraints"),
        (jnp.array([0.0, -L_]), jnp.zeros(2), lambda q, t: q @ q - L_**2, r"must return shape \(m,\)"),
        (jnp.array([0.0, -L_]), jnp.zeros(2), lambda q, t: jnp.array([q[0], q[1] + L_]), "leave no freedom"),
    ],
)
def test_bad_constraints_raise(q0, v0, C, match):
    with pytest.raises(ValueError, match=match):
        jl.simulate(cart_pendulum, q0, v0, dt=0.01, steps=2, constraints=C)


def test_redundant_constraints_raise():
    # the same rod constraint twice on a spherical pendulum: J has rank 1 < m = 2
    L3 = lambda q, v, t: 0.5 * v @ v - G * q[2]  # noqa: E731
    C2 = lambda q, t: jnp.array([q @ q - L_**2, 2 * (q @ q - L_**2)])  # noqa: E731
    with pytest.raises(ValueError, match="constraints are not independent"):
        jl.simulate(L3, jnp.array([0.0, 0.0, -L_]), jnp.zeros(3), dt=0.01, steps=2, constraints=C2)


def test_multipliers_need_constraints():
    with pytest.raises(ValueError, match="needs constraints"):
        jl.multipliers(cart_pendulum)
