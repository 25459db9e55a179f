"""The third fuzzing pass (issue 30), the parts outside the robot files, the section and the fit: input widths,
``state_space``'s refusals, the command line, ``controls``/``save_from`` types, the lazy namespace and the cost of an
eager ``simulate``. Each case as the fuzzer wrote it, now a named refusal or the right result; compiled functions
are shared through module fixtures and runs are a few steps long."""

import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl

pytestmark = pytest.mark.timeout(300)


def ho(q, v, t):
    return 0.5 * v @ v - 0.5 * q @ q


@pytest.fixture(scope="module")
def robot():
    from jaxlagrange import multibody as mb

    return mb.from_urdf(mb.bundled_urdf("double_pendulum"))


# --- bug 9: the input width of actuated robots -------------------------------------------------------------------


@pytest.mark.parametrize("k", [1, 3])
def test_controls_of_the_wrong_width_on_two_actuators_are_refused(robot, k):
    # S u with S (2, k): a (K, 1) input broadcast onto both joints, a (K, 3) one was a raw broadcasting error
    with pytest.raises(ValueError, match=f"controls has {k} input column.*forces take 2"):
        jl.simulate(robot.with_actuators(), jnp.zeros(2), jnp.zeros(2), dt=0.01, steps=4, controls=jnp.ones((2, k)))


def test_sweep_checks_the_input_width(robot):
    with pytest.raises(ValueError, match="controls has 1 input column.*forces take 2"):
        jl.sweep(
            lambda p: robot.with_actuators(),
            jnp.ones(2),
            jnp.zeros(2),
            jnp.zeros(2),
            dt=0.01,
            steps=4,
            controls=jnp.ones((2, 1)),
        )


def test_state_space_checks_the_input_width(robot):
    # B is (2n, k) with k the actuated joints: a (1,) u_eq on two actuators gave B (4, 1)
    with pytest.raises(ValueError, match="u_eq has 1 input column.*forces take 2"):
        jl.state_space(robot.with_actuators(), jnp.zeros(2), u_eq=jnp.zeros(1))


def test_with_actuators_refuses_no_joints_and_repeated_joints(robot):
    # with_actuators([]) plus controls ran unforced; a joint named twice added its two inputs
    with pytest.raises(ValueError, match="with_actuators: joints is empty"):
        robot.with_actuators([])
    with pytest.raises(ValueError, match=r"with_actuators: joints names \['joint1'\] more than once"):
        robot.with_actuators(["joint1", "joint1"])


def test_controls_too_wide_for_a_users_forces_is_a_named_refusal():
    # forces without a declared width: their own trial trace on the input row, as one line naming controls
    system = jl.System(ho, forces=lambda q, v, t, u: jnp.eye(2) @ u)
    with pytest.raises(ValueError, match=r"^controls: the forces Q\(q, qdot, t, u\) failed on an input row of 3"):
        jl.simulate(system, jnp.ones(2), jnp.zeros(2), dt=0.1, steps=4, controls=jnp.ones((2, 3)))


def test_ragged_controls_are_a_named_refusal():
    with pytest.raises(ValueError, match="^controls must be an array of numbers"):
        jl.simulate(
            jl.System(ho, forces=lambda q, v, t, u: u),
            jnp.ones(1),
            jnp.zeros(1),
            dt=0.1,
            steps=2,
            controls=[[1.0], [2.0, 3.0]],
        )


# --- bug 10 and the weak spots of state_space -------------------------------------------------------------------


@pytest.mark.parametrize(
    "u_eq, match",
    [
        ([np.nan, 0.0], "u_eq must be finite"),
        ([np.inf, 0.0], "u_eq must be finite"),
        ([1j, 0.0], "u_eq must be .*real"),
    ],
)
def test_state_space_refuses_a_nonfinite_or_complex_input(robot, u_eq, match):
    # NaN/inf gave NaN/inf in B silently; a complex u_eq was cast to its real part
    with pytest.raises(ValueError, match=f"state_space: {match}"):
        jl.state_space(robot.with_actuators(), jnp.zeros(2), u_eq=u_eq)


def test_state_space_refuses_a_string_state():
    with pytest.raises(ValueError, match="state_space: q_eq must be an array of real numbers"):
        jl.state_space(ho, "0.1")


def test_state_space_refuses_a_singular_mass_matrix():
    # M = diag(1, 0): no q̈ for the second coordinate, A came back NaN; jl.accelerations refuses the same M
    with pytest.raises(ValueError, match="state_space: the mass matrix .* singular at q_eq"):
        jl.state_space(lambda q, v, t: 0.5 * v[0] ** 2 - 0.5 * q @ q, jnp.zeros(2))


def test_state_space_warns_that_the_drift_is_dropped_away_from_an_equilibrium():
    # the harmonic oscillator at q = 0.5 has q̈₀ = −0.5: ẋ ≈ ẋ₀ + A δx, and A alone misses ẋ₀
    with pytest.warns(UserWarning, match="state_space: the reference is not an equilibrium"):
        A, _ = jl.state_space(ho, jnp.array([0.5]))
    # A is still the exact Jacobian [[0, 1], [−1, 0]] of (q̇, −q)
    np.testing.assert_allclose(A, [[0.0, 1.0], [-1.0, 0.0]], atol=1e-14)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jl.state_space(ho, jnp.array([0.0]))  # at the equilibrium: no warning
