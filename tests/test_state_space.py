"""``jl.state_space``: ``ẋ = A x + B u`` by autodiff, against closed forms of the linearized equations."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl
from jaxlagrange import systems


def test_cart_pole_upright_matches_the_closed_form():
    # about the top (θ = φ − π = 0): m_c ẍ = u + m_p g θ, m_c l θ̈ = (m_c + m_p) g θ + u
    mc, mp, l, g = 1.3, 0.4, 0.7, 9.6
    A, B = jl.state_space(systems.cart_pole(mc=mc, mp=mp, l=l, g=g), jnp.array([0.3, np.pi]), u_eq=jnp.zeros(1))
    A_ref = np.zeros((4, 4))
    A_ref[0, 2] = A_ref[1, 3] = 1.0
    A_ref[2, 1] = mp * g / mc
    A_ref[3, 1] = (mc + mp) * g / (mc * l)
    B_ref = np.array([[0.0], [0.0], [1 / mc], [1 / (mc * l)]])
    np.testing.assert_allclose(A, A_ref, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(B, B_ref, rtol=1e-13, atol=1e-13)
    # hanging down (φ = 0): m_c ẍ = u + m_p g φ and m_c l φ̈ = −(m_c + m_p) g φ − u, a stable oscillator
    A, B = jl.state_space(systems.cart_pole(mc=mc, mp=mp, l=l, g=g), jnp.zeros(2), u_eq=jnp.zeros(1))
    np.testing.assert_allclose(A[2:, 1], [mp * g / mc, -(mc + mp) * g / (mc * l)], rtol=1e-13)
    np.testing.assert_allclose(B[2:, 0], [1 / mc, -1 / (mc * l)], rtol=1e-13)


def test_damping_and_input_dependent_forces():
    # a damped oscillator pushed through a gain that depends on the state and the input: Q = −b q̇ + k(u) with
    # ∂Q/∂u = 3 u₀² + 1 at u₀ (and not the input's value): A = [[0, 1], [−ω², −b/m]], B = [[0], [(3u₀² + 1)/m]]
    m, w, b, u0 = 2.0, 1.5, 0.3, 0.5
    sys = jl.System(
        lambda q, v, t: 0.5 * m * v @ v - 0.5 * m * w**2 * q @ q,
        forces=lambda q, v, t, u: -b * v + (u[0] ** 3 + u[0]),
        q0=jnp.zeros(1),
    )
    A, B = jl.state_space(sys, jnp.zeros(1), u_eq=jnp.array([u0]))
    np.testing.assert_allclose(A, [[0, 1], [-(w**2), -b / m]], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(B, [[0], [(3 * u0**2 + 1) / m]], rtol=1e-13)


def test_constrained_system_works_in_the_tangent_basis():
    # the Cartesian plane pendulum at the bottom, pushed sideways: along the tangent s (δq = basis δs) it is
    # m s̈ = −(m g / l) s + (basis · e_x) u, so A = [[0, 1], [−g/l, 0]] and B = [[0], [(basis · e_x)/m]]
    m, l, g = 1.5, 0.8, 9.7
    sys = jl.System(
        lambda q, v, t: 0.5 * m * v @ v - m * g * q[1],
        constraints=lambda q, t: jnp.array([q @ q - l**2]),
        forces=lambda q, v, t, u: jnp.array([u[0], 0.0]),
        q0=jnp.array([0.0, -l]),
    )
    q_eq = jnp.array([0.0, -l])
    A, B = jl.state_space(sys, q_eq, u_eq=jnp.zeros(1))
    basis = jl.linearize(sys, q_eq, forces=lambda q, v, t: jnp.zeros(2)).basis
    assert A.shape == (2, 2) and B.shape == (2, 1)
    np.testing.assert_allclose(A, [[0, 1], [-g / l, 0]], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(B, [[0], [basis[0, 0] / m]], rtol=1e-12, atol=1e-15)


def test_state_space_refuses_mismatched_inputs():
    cp = systems.cart_pole()
    with pytest.raises(ValueError, match="pass u_eq"):
        jl.state_space(cp, jnp.array([0.0, np.pi]))  # the cart-pole's forces also accept no input: u_eq decides
    plain = jl.System(lambda q, v, t: 0.5 * v @ v - 0.5 * q @ q, forces=lambda q, v, t: -v, q0=jnp.zeros(1))
    with pytest.raises(ValueError, match="take no input"):
        jl.state_space(plain, jnp.zeros(1), u_eq=jnp.zeros(1))
    A, B = jl.state_space(plain, jnp.zeros(1))
    assert B.shape == (2, 0)
    np.testing.assert_allclose(A, [[0, 1], [-1, -1]], atol=1e-15)
