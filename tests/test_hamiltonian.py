"""The Hamiltonian side: jl.velocities, jl.hamiltonian, jl.hamilton_equations, jl.poisson_bracket.

Oracles: the charged particle's H = (p − qA/c)²/2m + qφ, the relativistic particle's H = √(p²c² + m²c⁴) + V,
the canonical brackets {qᵢ, pⱼ} = δᵢⱼ and the angular momentum algebra {L_x, L_y} = L_z.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.tree_util import Partial
from jaxlagrange.systems.em import uniform_field_potentials

import jaxlagrange as jl
from jaxlagrange import systems

KEY = jax.random.PRNGKey(7)


def random_states(n, k=8, scale=1.0):
    kq, kp = jax.random.split(KEY)
    return scale * jax.random.normal(kq, (k, n)), scale * jax.random.normal(kp, (k, n))


@pytest.mark.slow
def test_charged_particle_hamiltonian():
    # H = (p − qA/c)²/2m + qφ with the uniform-field potentials φ = −E·r, A = ½ B × r; q̇ = (p − qA/c)/m is
    # reached in one Newton step (L is quadratic in q̇): two steps, the second one below the tolerance, suffice
    params = {"m": 1.7, "q": -0.8, "c": 2.0, "B": (0.3, -0.2, 1.1), "E": (0.2, 0.5, -0.1)}
    s = systems.catalog()["charged_particle"](**params)
    m, e, c = params["m"], params["q"], params["c"]

    def H_exact(r, p, t):
        phi, A = uniform_field_potentials(params, r, t)
        k = p - e * A / c
        return k @ k / (2 * m) + e * phi

    qs, ps = random_states(3)
    H = jax.vmap(jl.hamiltonian(s), in_axes=(0, 0, None))(qs, ps, 0.0)
    np.testing.assert_allclose(H, jax.vmap(H_exact, in_axes=(0, 0, None))(qs, ps, 0.0), rtol=1e-13)
    v1 = jax.vmap(jl.velocities(s, max_steps=2), in_axes=(0, 0, None))(qs, ps, 0.0)
    v_exact = jax.vmap(lambda r, p: (p - e * uniform_field_potentials(params, r, 0.0)[1] / c) / m)(qs, ps)
    np.testing.assert_allclose(v1, v_exact, rtol=1e-14, atol=1e-15)
    # Hamilton's equations against the gradient of the closed-form H: q̇ = ∂H/∂p, ṗ = −∂H/∂q
    qdot, pdot = jl.hamilton_equations(s)(qs[0], ps[0], 0.0)
    dHq, dHp = jax.grad(H_exact, argnums=(0, 1))(qs[0], ps[0], 0.0)
    np.testing.assert_allclose(qdot, dHp, rtol=1e-14)
    np.testing.assert_allclose(pdot, -dHq, rtol=1e-13, atol=1e-15)


def relativistic_lagrangian(m, c, k, q, v, t):
    """L = −m c² √(1 − v²/c²) − ½ k r²; p = γ m v is nonlinear in v."""
    return -m * c**2 * jnp.sqrt(1 - v @ v / c**2) - 0.5 * k * q @ q


def relativistic(m, c, k):
    # a Partial: the parameters are data, so every value (and every tracer) reuses one compiled solve
    return Partial(relativistic_lagrangian, m, c, k)


@pytest.mark.parametrize("scale", [0.3, 3.0, 100.0])
@pytest.mark.slow
def test_relativistic_particle(scale):
    # H = √(p²c² + m²c⁴) + V and q̇ = p c²/E, to rounding, from slow (γ ≈ 1) to ultrarelativistic (γ ≈ 100)
    m, c, k = 1.3, 2.0, 0.7
    L = relativistic(m, c, k)
    qs, ps = random_states(3, scale=scale)
    E = jnp.sqrt(jnp.sum(ps**2, axis=1) * c**2 + m**2 * c**4)
    v = jax.vmap(jl.velocities(L), in_axes=(0, 0, None))(qs, ps, 0.0)
    np.testing.assert_allclose(v, ps * c**2 / E[:, None], rtol=1e-14)
    H = jax.vmap(jl.hamiltonian(L), in_axes=(0, 0, None))(qs, ps, 0.0)
    np.testing.assert_allclose(H, E + 0.5 * k * jnp.sum(qs**2, axis=1), rtol=1e-14)
    if scale > 1:
        # nonlinear: where the quadratic case stops after two steps, this one needs more (NaN: not converged)
        assert bool(jnp.all(jnp.isnan(jl.velocities(L, max_steps=2)(qs[0], ps[0], 0.0))))


@pytest.mark.slow
def test_relativistic_derivatives_are_exact():
    # derivatives through the Newton solve: ∂H/∂p = q̇ = p c²/E, the derivative in a parameter of L,
    # ∂H/∂m = m c⁴/E, and the Hessian ∂²H/∂p² = (c²/E)(I − c² p pᵀ/E²)
    c, k, m = 2.0, 0.7, 1.3
    q, p = jnp.array([0.1, -0.4, 0.3]), jnp.array([2.0, -1.0, 3.5])

    def H(p_, m_):
        return jl.hamiltonian(relativistic(m_, c, k))(q, p_, 0.0)

    E = jnp.sqrt(p @ p * c**2 + m**2 * c**4)
    dH_dp, dH_dm = jax.grad(H, argnums=(0, 1))(p, m)
    np.testing.assert_allclose(dH_dp, p * c**2 / E, rtol=1e-14)
    np.testing.assert_allclose(dH_dm, m * c**4 / E, rtol=1e-13)
    hess = jax.hessian(H, argnums=0)(p, m)
    np.testing.assert_allclose(hess, c**2 / E * (jnp.eye(3) - c**2 * jnp.outer(p, p) / E**2), rtol=1e-12, atol=1e-15)


def test_canonical_brackets_and_angular_momentum_algebra():
    # {qᵢ, pⱼ} = δᵢⱼ, {qᵢ, qⱼ} = {pᵢ, pⱼ} = 0; L = r × p obeys {L_x, L_y} = L_z (and cyclic); in a central
    # potential {L, H} = 0 (angular momentum is conserved)
    qs, ps = random_states(3)
    Q, P = (lambda q, p, t: q), (lambda q, p, t: p)
    np.testing.assert_allclose(jl.poisson_bracket(Q, P)(qs[0], ps[0], 0.0), np.eye(3), atol=0)
    np.testing.assert_allclose(jl.poisson_bracket(Q, Q)(qs[0], ps[0], 0.0), 0.0, atol=0)
    np.testing.assert_allclose(jl.poisson_bracket(P, P)(qs[0], ps[0], 0.0), 0.0, atol=0)
    Lvec = lambda q, p, t: jnp.cross(q, p)
    comp = [Partial(lambda i, q, p, t: jnp.cross(q, p)[i], i) for i in range(3)]
    for i, j, k in [(0, 1, 2), (1, 2, 0), (2, 0, 1)]:
        br = jax.vmap(jl.poisson_bracket(comp[i], comp[j]), in_axes=(0, 0, None))(qs, ps, 0.0)
        np.testing.assert_allclose(br, jnp.cross(qs, ps)[:, k], rtol=1e-14, atol=1e-14)
    central = lambda q, v, t: 0.5 * v @ v + 1.0 / jnp.sqrt(q @ q)
    LH = jl.poisson_bracket(Lvec, jl.hamiltonian(central))(qs[0], ps[0], 0.0)
    np.testing.assert_allclose(LH, 0.0, atol=1e-14)


@pytest.mark.slow
def test_hamilton_equations_agree_with_euler_lagrange():
    # for the double pendulum, (q̇, ṗ) at p = ∂L/∂q̇: q̇ back, and ṗ = d/dt ∂L/∂q̇ along the EL motion (q̈ from
    # jl.accelerations); {f, H} = df/dt for f = pᵢ
    dp = systems.catalog()["double_pendulum"]()
    qs, vs = random_states(2)
    ps = jax.vmap(jl.momenta(dp), in_axes=(0, 0, None))(qs, vs, 0.0)
    qdot, pdot = jax.jit(jax.vmap(jl.hamilton_equations(dp), in_axes=(0, 0, None)))(qs, ps, 0.0)
    np.testing.assert_allclose(qdot, vs, rtol=1e-12, atol=1e-13)
    acc = jax.vmap(jl.accelerations(dp), in_axes=(0, 0, None))(qs, vs, 0.0)
    p_of = jl.momenta(dp)
    dpdt = jax.vmap(lambda q, v, a: jax.jvp(lambda x, y: p_of(x, y, 0.0), (q, v), (v, a))[1])(qs, vs, acc)
    np.testing.assert_allclose(pdot, dpdt, rtol=1e-11, atol=1e-12)
    bracket = jl.poisson_bracket(lambda q, p, t: p, jl.hamiltonian(dp))(qs[0], ps[0], 0.0)
    np.testing.assert_allclose(bracket, pdot[0], rtol=1e-11, atol=1e-12)


def test_bad_inputs_and_constrained_systems():
    dp = systems.catalog()["double_pendulum"]()
    with pytest.raises(ValueError, match="shape"):
        jl.hamiltonian(dp)(jnp.zeros(2), jnp.zeros(3), 0.0)
    with pytest.raises(ValueError, match="constraints"):
        jl.hamilton_equations(systems.catalog()["plane_pendulum_cartesian"]())


def test_float32_in_float32_out():
    # the Newton tolerance follows the dtype (√eps of float32), and the result keeps it
    L = relativistic(1.0, 1.0, 0.5)
    q, p = jnp.array([0.1, 0.2], jnp.float32), jnp.array([3.0, -1.0], jnp.float32)
    v = jl.velocities(L)(q, p, 0.0)
    assert v.dtype == jnp.float32 and jl.hamiltonian(L)(q, p, 0.0).dtype == jnp.float32
    np.testing.assert_allclose(v, p / jnp.sqrt(p @ p + 1.0), rtol=1e-6)
