"""The second fuzzing pass (issue 20): each case as the fuzzer wrote it, now a clear ValueError or the correct
result. Grouped by module; compiled functions are shared and step counts tiny."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl
from tests.helpers import double_pendulum

pytestmark = pytest.mark.timeout(300)


# --- analysis: normal_modes, equilibria --------------------------------------------------------------------------


def singular_mass(q, v, t):
    return 0.5 * v[0] ** 2 - 0.5 * q @ q


def indefinite_mass(q, v, t):
    return 0.5 * (v[0] ** 2 - v[1] ** 2) - 0.5 * q @ q


def negative_mass(q, v, t):
    return -0.5 * v @ v - 0.5 * q @ q


@pytest.mark.parametrize(
    "L, method, match",
    [
        (singular_mass, "symmetric", "singular"),
        (indefinite_mass, "symmetric", "indefinite"),
        (negative_mass, "symmetric", "negative definite"),
        (singular_mass, "quadratic", "singular"),
    ],
)
def test_normal_modes_refuses_a_mass_matrix_it_cannot_use(L, method, match):
    # K v = ω² M v needs M positive definite (its Cholesky factor), the state matrix needs M⁻¹: NaN before
    with pytest.raises(ValueError, match=f"normal_modes: the mass matrix.*{match}"):
        jl.normal_modes(L, jnp.zeros(2), method=method)


def test_normal_modes_of_the_wrong_length_names_the_coordinate():
    # the double pendulum has 2 coordinates; a third one that L never reads gave NaN modes
    with pytest.raises(ValueError, match="normal_modes: L does not depend on coordinate 2 of q_eq"):
        jl.normal_modes(double_pendulum, jnp.zeros(3))
    with pytest.raises(ValueError, match="equilibria: L does not depend on coordinate 2 of q_guess"):
        jl.equilibria(double_pendulum, jnp.zeros(3))


def test_equilibria_without_a_root_is_not_converged():
    # L = ½q̇² + q: the force ∂L/∂q = 1 never vanishes, the Jacobian is zero, so pinv's step is zero; that was
    # reported as converged with residual 1
    eq = jl.equilibria(lambda q, v, t: 0.5 * v @ v + q[0], jnp.zeros(1))
    assert not bool(eq.converged)
    assert float(eq.residual) == 1.0
    # a degenerate root (V = q⁴, the Jacobian vanishing at the root) still converges
    eq = jl.equilibria(lambda q, v, t: 0.5 * v @ v - q[0] ** 4, jnp.array([0.3]))
    assert bool(eq.converged) and abs(float(eq.q[0])) < 1e-6


@pytest.mark.parametrize("kw, match", [({"max_steps": -1}, "max_steps"), ({"tol": -1.0}, "tol")])
def test_equilibria_options(kw, match):
    with pytest.raises(ValueError, match=f"equilibria: {match}"):
        jl.equilibria(double_pendulum, jnp.zeros(2), **kw)


def spring_pair(q, v, t):
    # two unit masses joined by a unit spring, free to translate together: ω² ∈ {0, 2}
    return 0.5 * v @ v - 0.5 * (q[0] - q[1]) ** 2


def test_neutral_mode_is_exactly_zero():
    # the translation has ω = 0 exactly; rounding gave ±1e-18, and a negative frequency reads as unstable
    w, _ = jl.normal_modes(spring_pair, jnp.array([0.3, -0.7]))
    assert float(w[0]) == 0.0
    np.testing.assert_allclose(w[1], np.sqrt(2.0), rtol=1e-12)
    wq, _ = jl.normal_modes(spring_pair, jnp.array([0.3, -0.7]), method="quadratic")
    assert np.all(wq[1:3] == 0)  # the double zero of M s² + K s⁰ (translation: δq = a + b t)
    np.testing.assert_allclose(wq[::3], [-np.sqrt(2.0), np.sqrt(2.0)], rtol=1e-12)


def test_quadratic_modes_sorted_by_imaginary_part_for_equal_real_parts():
    # two damped oscillators q̈ + c q̇ + k q = 0 with k − c²/4 = 3.69 for both: ω = ±√3.69 + i c/2 (c = 0.2, 0.6),
    # equal real parts but for rounding, which decided the order; now ties go by Im ω, as documented
    L = lambda q, v, t: 0.5 * v @ v - 0.5 * (3.7 * q[0] ** 2 + 3.78 * q[1] ** 2)
    Q = lambda q, v, t: -jnp.array([0.2, 0.6]) * v
    w, _ = jl.normal_modes(L, jnp.zeros(2), forces=Q, method="quadratic")
    np.testing.assert_allclose(w.real, np.sqrt(3.69) * np.array([-1, -1, 1, 1]), rtol=1e-12)
    np.testing.assert_allclose(w.imag, [0.1, 0.3, 0.1, 0.3], rtol=1e-12)
