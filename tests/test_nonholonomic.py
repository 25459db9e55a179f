"""Velocity (nonholonomic) constraints A(q, t) q̇ + a(q, t) = 0 with the same multiplier machinery, against
closed-form solutions and a SymPy derivation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sp

import jaxlagrange as jl
from jaxlagrange import systems


def test_knife_edge_on_inclined_plane():
    # A knife edge on a plane inclined at α, no sideways slip: ẋ sin θ − ẏ cos θ = 0. With θ = ωt from rest at the
    # origin: x = (g sin α / 2ω²) sin² ωt, y = (g sin α / 2ω²)(ωt − ½ sin 2ωt).
    g, alpha, w = 9.81, 0.4, 1.7
    sk = systems.catalog()["knife_edge"](alpha=alpha, g=g, qdot0=(0.0, 0.0, w))
    tr = jl.simulate(sk, sk.q0, sk.qdot0, dt=1e-3, steps=3000, save_every=100)
    t = np.asarray(tr.t)
    k = g * np.sin(alpha) / (2 * w**2)
    np.testing.assert_allclose(tr.q[:, 0], k * np.sin(w * t) ** 2, atol=1e-9)
    np.testing.assert_allclose(tr.q[:, 1], k * (w * t - 0.5 * np.sin(2 * w * t)), atol=1e-9)
    np.testing.assert_allclose(tr.q[:, 2], w * t, atol=1e-10)
    assert tr.multipliers.shape == (t.size, 1)
    np.testing.assert_allclose(np.asarray(sk.velocity_constraints(tr.q[-1], tr.qdot[-1], 0.0)), 0.0, atol=1e-13)


@pytest.mark.slow
def test_rolling_disk_rolls_on_a_circle():
    # Vertical disk rolling without slipping: θ̇ and φ̇ stay constant and the contact point runs on a circle of
    # radius R φ̇ / θ̇ (closed form); the constraint does no work, so the energy is conserved.
    R, thd, phid = 0.3, 0.8, 2.0
    disk = systems.catalog()["rolling_disk"](R=R, thetadot0=thd, phidot0=phid)
    tr = jl.simulate(disk, disk.q0, disk.qdot0, dt=1e-2, steps=800, save_every=100)
    t = np.asarray(tr.t)
    rho = R * phid / thd
    np.testing.assert_allclose(tr.q[:, 0], rho * np.sin(thd * t), atol=1e-8)
    np.testing.assert_allclose(tr.q[:, 1], rho * (1 - np.cos(thd * t)), atol=1e-8)
    np.testing.assert_allclose(tr.qdot[:, 2:], np.broadcast_to([thd, phid], (t.size, 2)), atol=1e-10)
    E = np.asarray(jax.vmap(jl.energy(disk), (0, 0, None))(tr.q, tr.qdot, 0.0))
    np.testing.assert_allclose(E, E[0], rtol=1e-10)


def _sympy_rolling_disk(m, R):
    q = sp.symbols("q0:4", real=True)
    v = sp.symbols("v0:4", real=True)
    L = (
        sp.Rational(1, 2) * m * (v[0] ** 2 + v[1] ** 2)
        + sp.Rational(1, 8) * m * R**2 * v[2] ** 2
        + sp.Rational(1, 4) * m * R**2 * v[3] ** 2
    )
    D = [v[0] - R * v[3] * sp.cos(q[2]), v[1] - R * v[3] * sp.sin(q[2])]
    return q, v, L, D


def _sympy_knife_edge(m, I, g, alpha):
    q = sp.symbols("q0:3", real=True)
    v = sp.symbols("v0:3", real=True)
    L = (
        sp.Rational(1, 2) * m * (v[0] ** 2 + v[1] ** 2)
        + sp.Rational(1, 2) * I * v[2] ** 2
        + m * g * sp.sin(alpha) * q[0]
    )
    D = [v[0] * sp.sin(q[2]) - v[1] * sp.cos(q[2])]
    return q, v, L, D


@pytest.mark.parametrize(
    "name,params,builder",
    [
        ("rolling_disk", {"m": 1.3, "R": 0.4}, lambda p: _sympy_rolling_disk(p["m"], p["R"])),
        (
            "knife_edge",
            {"m": 0.9, "I": 0.3, "g": 9.7, "alpha": 0.35},
            lambda p: _sympy_knife_edge(p["m"], p["I"], p["g"], p["alpha"]),
        ),
    ],
)
def test_velocity_constrained_catalog_matches_sympy(name, params, builder):
    # M q̈ = f + Aᵀλ, A q̈ + (∂D/∂q) q̇ = 0 solved symbolically (A = ∂D/∂q̇): accelerations and multipliers.
    q, v, L, D = builder(params)
    qv, vv = sp.Matrix(q), sp.Matrix(v)
    Lv = sp.Matrix([L]).jacobian(vv).T
    M = Lv.jacobian(vv)
    f = sp.Matrix([L]).jacobian(qv).T - Lv.jacobian(qv) * vv
    Dm = sp.Matrix(D)
    A = Dm.jacobian(vv)
    b = Dm.jacobian(qv) * vv
    num = sp.lambdify((q, v), [M, f, A, b], "numpy")
    sysm = systems.catalog()[name](**params)
    rng = np.random.default_rng(5)
    n = len(q)
    for _ in range(4):
        qs, vs = rng.normal(size=n), rng.normal(size=n)
        Mn, fn, An, bn = (np.array(x, dtype=float) for x in num(qs, vs))
        k = An.shape[0]
        K = np.block([[Mn, -An.T], [An, np.zeros((k, k))]])
        sol = np.linalg.solve(K, np.concatenate([fn.ravel(), -bn.ravel()]))
        a = jl.accelerations(sysm)(jnp.array(qs), jnp.array(vs), 0.0)
        lam = jl.multipliers(sysm)(jnp.array(qs), jnp.array(vs), 0.0)
        np.testing.assert_allclose(a, sol[:n], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(lam, sol[n:], rtol=1e-10, atol=1e-12)


def test_velocity_constraint_errors():
    L = lambda q, v, t: 0.5 * v @ v  # noqa: E731
    D = lambda q, v, t: jnp.array([v[0] - v[1]])  # noqa: E731
    with pytest.raises(ValueError, match="initial velocity violates"):
        jl.simulate(L, jnp.zeros(2), jnp.array([1.0, 0.0]), dt=0.01, steps=2, velocity_constraints=D)
    with pytest.raises(ValueError, match="need method='rk4'"):
        jl.simulate(L, jnp.zeros(2), jnp.ones(2), dt=0.01, steps=2, velocity_constraints=D, method="variational")
    with pytest.raises(ValueError, match=r"velocity_constraints D\(q, qdot, t\) must return shape \(k,\)"):
        jl.simulate(L, jnp.zeros(2), jnp.ones(2), dt=0.01, steps=2, velocity_constraints=lambda q, v, t: v[0] - v[1])
    qp, vp = jl.project(L, None, jnp.zeros(2), jnp.array([1.0, 0.0]), velocity_constraints=D)
    np.testing.assert_allclose(vp, [0.5, 0.5], rtol=1e-14)  # the nearest admissible velocity in the kinetic metric
