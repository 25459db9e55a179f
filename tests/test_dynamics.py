"""Unconstrained dynamics by autodiff against independent derivations (SymPy, closed forms, the seed)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sp

import jaxlagrange as jl

RNG = np.random.default_rng(0)


def _generic_sympy():
    """A non-separable, explicitly time-dependent Lagrangian with a velocity-dependent (magnetic-like) term."""
    q1, q2, v1, v2, t = sp.symbols("q1 q2 v1 v2 t")
    T = (
        sp.Rational(1, 2) * ((2 + sp.cos(q2)) * v1**2 + (1 + q1**2 / 4) * v2**2)
        + sp.Rational(3, 10) * sp.sin(q1 - q2) * v1 * v2
    )
    A = q1 * q2 * v2 * sp.cos(t) + sp.sin(q2) * v1 * t
    V = q1**2 * (1 + sp.Rational(1, 2) * sp.sin(2 * t)) + sp.cos(q2) * q1
    return (q1, q2), (v1, v2), t, T + A - V


def _generic_jax(q, v, t):
    q1, q2 = q
    v1, v2 = v
    T = 0.5 * ((2 + jnp.cos(q2)) * v1**2 + (1 + q1**2 / 4) * v2**2) + 0.3 * jnp.sin(q1 - q2) * v1 * v2
    A = q1 * q2 * v2 * jnp.cos(t) + jnp.sin(q2) * v1 * t
    V = q1**2 * (1 + 0.5 * jnp.sin(2 * t)) + jnp.cos(q2) * q1
    return T + A - V


@pytest.fixture(scope="module")
def sympy_eom():
    qs, vs, t, L = _generic_sympy()
    n = len(qs)
    a = sp.symbols(f"a0:{n}")
    # d/dt ∂L/∂v along the curve, with q̈ = a
    p = [sp.diff(L, v) for v in vs]
    dp = [
        sum(sp.diff(pi, qj) * vj + sp.diff(pi, vj) * aj for qj, vj, aj in zip(qs, vs, a)) + sp.diff(pi, t) for pi in p
    ]
    eqs = [dpi - sp.diff(L, qi) for dpi, qi in zip(dp, qs)]
    sol = sp.solve(eqs, a, dict=True)[0]
    acc = sp.lambdify((qs, vs, t), [sol[ai] for ai in a], "numpy")
    M = sp.lambdify((qs, vs, t), sp.hessian(L, vs), "numpy")
    E = sp.lambdify((qs, vs, t), sum(v * pi for v, pi in zip(vs, p)) - L, "numpy")
    return acc, M, E


@pytest.mark.slow
def test_generic_lagrangian_matches_sympy(sympy_eom):
    # EL accelerations, mass matrix and energy function of a time- and velocity-dependent L match SymPy to rounding.
    acc, M, E = sympy_eom
    worst = 0.0
    for _ in range(10):
        q, v, t = RNG.normal(size=2), RNG.normal(size=2), RNG.normal()
        a_ref = np.array(acc(q, v, t))
        a = np.asarray(jl.accelerations(_generic_jax)(jnp.array(q), jnp.array(v), t))
        worst = max(worst, np.max(np.abs(a - a_ref)) / np.max(np.abs(a_ref)))
        np.testing.assert_allclose(jl.mass_matrix(_generic_jax)(q, v, t), np.array(M(q, v, t), float), rtol=1e-12)
        np.testing.assert_allclose(jl.energy(_generic_jax)(q, v, t), E(q, v, t), rtol=1e-12)
    assert worst < 1e-10


def test_residual_vanishes_on_accelerations_and_forces_enter_with_sign():
    # d/dt ∂L/∂q̇ − ∂L/∂q − Q = 0 at q̈ from accelerations; a damped oscillator m ẍ = −k x − c ẋ.
    q, v, t = jnp.array([0.3, -0.2]), jnp.array([0.5, 0.1]), 0.7
    a = jl.accelerations(_generic_jax)(q, v, t)
    np.testing.assert_allclose(jl.euler_lagrange_residual(_generic_jax)(q, v, a, t), 0.0, atol=1e-12)
    m, k, c = 2.0, 3.0, 0.4
    L = lambda x, xd, t: 0.5 * m * xd @ xd - 0.5 * k * x @ x  # noqa: E731
    Q = lambda x, xd, t: -c * xd  # noqa: E731
    x, xd = jnp.array([0.7]), jnp.array([-1.1])
    np.testing.assert_allclose(jl.accelerations(L, forces=Q)(x, xd, 0.0), (-k * x - c * xd) / m, rtol=1e-14)
    np.testing.assert_allclose(
        jl.euler_lagrange_residual(L, forces=Q)(x, xd, (-k * x - c * xd) / m, 0.0), 0.0, atol=1e-14
    )


@pytest.mark.slow
def test_gauge_transformation_leaves_eom_unchanged():
    # L → L + dΛ/dt = L + ∇Λ·q̇ + ∂Λ/∂t changes no Euler–Lagrange equation.
    Lam = lambda q, t: jnp.sin(q[0] * q[1]) * jnp.cos(t) + q[0] ** 3 * t  # noqa: E731

    def Lg(q, v, t):
        dLam = jax.grad(Lam, argnums=0)(q, t) @ v + jax.grad(Lam, argnums=1)(q, t)
        return _generic_jax(q, v, t) + dLam

    for _ in range(5):
        q, v, t = jnp.array(RNG.normal(size=2)), jnp.array(RNG.normal(size=2)), float(RNG.normal())
        np.testing.assert_allclose(
            jl.accelerations(Lg)(q, v, t), jl.accelerations(_generic_jax)(q, v, t), rtol=1e-11, atol=1e-12
        )


def test_point_transform_cylindrical_matches_seed():
    # T = ½ m (ρ̇² + ρ² θ̇² + ż²) from the Cartesian L under x = ρ cos θ, y = ρ sin θ (the seed).
    m = 1.7
    Lc = lambda r, v, t: 0.5 * m * v @ v - r[2] ** 2 * t  # noqa: E731
    F = lambda s, t: jnp.array([s[0] * jnp.cos(s[1]), s[0] * jnp.sin(s[1]), s[2]])  # noqa: E731
    Ls = jl.point_transform(Lc, F)
    s, sd, t = jnp.array([1.3, 0.4, -0.2]), jnp.array([0.2, -0.7, 0.5]), 0.9
    expected = 0.5 * m * (sd[0] ** 2 + s[0] ** 2 * sd[1] ** 2 + sd[2] ** 2) - s[2] ** 2 * t
    np.testing.assert_allclose(Ls(s, sd, t), expected, rtol=1e-14)


def test_time_dependent_point_transform_rotating_frame():
    # Free particle seen from a frame rotating at ω: r̈ = ω² r − 2 ω × ṙ (centrifugal + Coriolis), closed form.
    w = 0.8
    Lc = lambda r, v, t: 0.5 * v @ v  # noqa: E731

    def F(s, t):
        c, sn = jnp.cos(w * t), jnp.sin(w * t)
        return jnp.array([c * s[0] - sn * s[1], sn * s[0] + c * s[1]])

    Ls = jl.point_transform(Lc, F)
    s, sd = jnp.array([0.6, -0.3]), jnp.array([0.4, 0.9])
    expected = jnp.array([w**2 * s[0] + 2 * w * sd[1], w**2 * s[1] - 2 * w * sd[0]])
    np.testing.assert_allclose(jl.accelerations(Ls)(s, sd, 1.234), expected, rtol=1e-13)


def test_compose_sums_parts_and_coupling_couples():
    # L = L₁ + L₂ − V: without V each part moves on its own; V adds exactly −∇V/m to the accelerations.
    L1 = lambda q, v, t: 0.5 * 2.0 * v @ v - q @ q  # noqa: E731
    L2 = lambda q, v, t: 0.5 * 3.0 * v @ v - jnp.cos(q[0])  # noqa: E731
    V = lambda q, v, t: 0.5 * (q[0] - q[2]) ** 2  # noqa: E731
    q, v = jnp.array([0.3, -0.4, 1.1]), jnp.array([0.2, 0.0, -0.5])
    L0 = jl.compose([L1, L2], sizes=[2, 1])
    a0 = jl.accelerations(L0)(q, v, 0.0)
    np.testing.assert_allclose(a0[:2], jl.accelerations(L1)(q[:2], v[:2], 0.0), rtol=1e-14)
    np.testing.assert_allclose(a0[2:], jl.accelerations(L2)(q[2:], v[2:], 0.0), rtol=1e-14)
    a = jl.accelerations(jl.compose([L1, L2], sizes=[2, 1], coupling=V))(q, v, 0.0)
    gradV = jnp.array([q[0] - q[2], 0.0, -(q[0] - q[2])])
    np.testing.assert_allclose(a - a0, -gradV / jnp.array([2.0, 2.0, 3.0]), rtol=1e-13)
    with pytest.raises(ValueError, match="sizes"):
        jl.compose([L1, L2], sizes=[2])


def test_system_is_a_lagrangian_and_brings_its_forces():
    # A System's own forces are used by default; an explicit argument replaces them.
    L = lambda q, v, t: 0.5 * v @ v - 0.5 * q @ q  # noqa: E731
    sys_ = jl.System(L, forces=lambda q, v, t: -0.5 * v, q0=jnp.array([1.0]), qdot0=jnp.array([0.0]))
    q, v = jnp.array([1.0]), jnp.array([2.0])
    np.testing.assert_allclose(jl.accelerations(sys_)(q, v, 0.0), -q - 0.5 * v)
    np.testing.assert_allclose(jl.accelerations(sys_, forces=lambda q, v, t: 0 * v)(q, v, 0.0), -q)
    np.testing.assert_allclose(jl.momenta(sys_)(q, v, 0.0), v)
