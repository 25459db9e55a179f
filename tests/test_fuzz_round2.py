"""The second fuzzing pass (issue 20): each case as the fuzzer wrote it, now a clear ValueError or the correct
result. Grouped by module; compiled functions are shared and step counts tiny."""

import os
import re
import subprocess
import sys
from pathlib import Path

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


@pytest.mark.slow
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


# --- dynamics and analysis entry points ---------------------------------------------------------------------------


def oscillator(q, v, t):
    return 0.5 * v @ v - 0.5 * q @ q


@pytest.mark.parametrize(
    "fn",
    [jl.mass_matrix(oscillator), jl.accelerations(oscillator), jl.momenta(oscillator), jl.energy(oscillator)],
    ids=["mass_matrix", "accelerations", "momenta", "energy"],
)
@pytest.mark.parametrize("q, v", [(np.ones(2), np.ones(3)), (1.0, 1.0)], ids=["lengths", "scalar"])
def test_state_shapes_are_checked(fn, q, v):
    # mass_matrix returned 2×2 for q (2,), q̇ (3,); accelerations gave an AttributeError / raw jvp TypeError
    with pytest.raises(ValueError, match=r"q and qdot must both have shape \(n,\)"):
        fn(q, v, 0.0)


def test_pinv_takes_a_singular_mass_matrix():
    # L = ½q̇₀² − ½|q|²: M = diag(1, 0) is singular; the least-squares accelerations are q̈ = (−q₀, 0), so q₀ = cos t
    # and q₁ stays. Both entry points refused it, although the README and the cholesky message recommend pinv
    q0 = jnp.array([1.0, 1.0])
    np.testing.assert_allclose(jl.accelerations(singular_mass, solver="pinv")(q0, jnp.ones(2), 0.0), [-1.0, 0.0])
    tr = jl.simulate(singular_mass, q0, jnp.zeros(2), dt=0.1, steps=3, solver="pinv")
    assert bool(tr.ok)
    np.testing.assert_allclose(tr.q[:, 0], np.cos(np.asarray(tr.t)), atol=1e-6)
    np.testing.assert_array_equal(tr.q[:, 1], 1.0)
    with pytest.raises(ValueError, match="singular.*solver='pinv'"):
        jl.accelerations(singular_mass)(q0, jnp.ones(2), 0.0)


def test_velocities_tolerance_is_checked():
    with pytest.raises(ValueError, match="velocities: tol must be a positive"):
        jl.velocities(oscillator, tol=-1)


def test_rayleigh_needs_a_scalar_dissipation():
    with pytest.raises(ValueError, match="rayleigh: the dissipation function F.*scalar.*shape \\(2,\\)"):
        jl.rayleigh(lambda q, v, t: v)(jnp.ones(2), jnp.ones(2), 0.0)


def test_vector_field_state_and_velocity_constraints():
    f = jl.vector_field(oscillator)
    for y in (jnp.ones(4), (jnp.ones(2),)):
        with pytest.raises(ValueError, match=r"vector_field: y must be the pair \(q, qdot\)"):
            f(0.0, y, None)
    # D = q̇₀ − q̇₁ = 0 on unit masses with unit springs at q = (1, 0): M q̈ = −q + Aᵀλ, A q̈ = 0 with A = (1, −1)
    # gives λ = ½ and q̈ = (−½, −½)
    D = lambda q, v, t: jnp.array([v[0] - v[1]])
    g = jl.vector_field(oscillator, velocity_constraints=D)
    _, a = g(0.0, (jnp.array([1.0, 0.0]), jnp.array([0.3, 0.3])), None)
    np.testing.assert_allclose(a, [-0.5, -0.5], rtol=1e-12)


@pytest.mark.parametrize("D", [lambda q, v, t: v[:1] ** 2, lambda q, v, t: v[:1] ** 2 - 1.0], ids=["at0", "at1"])
def test_non_affine_velocity_constraint_names_affinity(D):
    # D = q̇₀² is not of the form A(q, t) q̇ + a(q, t): refused as such, not as a rank-deficient ∂C/∂q (or accepted)
    v0 = jnp.array([1.0, 0.0]) if D(None, jnp.ones(1), 0)[0] == 0 else jnp.zeros(2)
    with pytest.raises(ValueError, match="must be affine in qdot"):
        jl.simulate(oscillator, jnp.ones(2), v0, dt=0.1, steps=2, velocity_constraints=D)
    with pytest.raises(ValueError, match="accelerations: the velocity constraints.*affine"):
        jl.accelerations(oscillator, velocity_constraints=D)(jnp.ones(2), v0, 0.0)


# --- jl.neural ----------------------------------------------------------------------------------------------------

KEY = jax.random.PRNGKey(0)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: jl.neural.init_mlp_lagrangian(KEY, 0), "n .*must be an integer >= 1, got 0"),
        (lambda: jl.neural.init_mlp_lagrangian(KEY, -1), "n .*must be an integer >= 1, got -1"),
        (lambda: jl.neural.init_mlp_lagrangian(KEY, 2, hidden=(0,)), r"hidden must be layer widths.*\(0,\)"),
        (lambda: jl.neural.init_structured(KEY, 0), "init_structured: n "),
        (lambda: jl.neural.init_mlp(KEY, [2]), r"init_mlp: sizes must be .*\(2,\)"),
    ],
    ids=["n0", "n-1", "hidden0", "structured_n0", "one_size"],
)
def test_neural_init_sizes(make, match):
    # n = 0 was accepted, n = −1 gave an MLIRError, hidden=(0,) a reshape error, init_mlp(key, [2]) returned []
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.slow
def test_neural_network_of_another_n_is_named():
    # a network made for n = 2 (input 2n = 4) called with n = 3 gave a raw dot_general error
    L = jl.neural.mlp_lagrangian(jl.neural.init_mlp_lagrangian(KEY, 2, hidden=(4,)))
    S = jl.neural.structured_lagrangian(jl.neural.init_structured(KEY, 2, hidden=(4,)))
    for model, name in ((L, "mlp_lagrangian"), (S, "structured_lagrangian")):
        assert jnp.shape(model(jnp.ones(2), jnp.ones(2), 0.0)) == ()
        with pytest.raises(ValueError, match=f"{name}: the network takes inputs of size .*another number of coord"):
            model(jnp.ones(3), jnp.ones(3), 0.0)


def test_project_on_an_unreachable_surface_without_numpy_warnings():
    # C = q₀² + 1 has no real zero: Newton diverges to NaN; the refusal came with NumPy's "All-NaN axis" warning
    import warnings

    C = lambda q, t: jnp.array([q[0] ** 2 + 1.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(ValueError, match="project: the constraint surface was not reached.*not finite"):
            jl.project(oscillator, C, jnp.array([1.0, 0.0]), jnp.zeros(2))


# --- the command line ---------------------------------------------------------------------------------------------


def cli(capsys, *argv):
    from jaxlagrange.cli import main

    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize(
    "argv, match",
    [
        # the noise for 10¹² initial states was drawn before any size check: a 16-line _ArrayMemoryError traceback
        (["run", "plane_pendulum", "--batch", "1000000000000", "--steps", "10"], "the output would take .* TB"),
        (["run", "plane_pendulum", "--batch", "2", "--seed", "-1", "--steps", "10"], "argument --seed: must be"),
        (["sweep", "planets", "--param", "masses=1,2", "--steps", "10"], "cannot sweep masses: it is a tuple"),
        (["run", "plane_pendulum", "--steps", "10", "--out", "/proc/x.npz"], "argument --out: cannot write"),
    ],
    ids=["batch", "seed", "tuple", "proc"],
)
def test_cli_refuses_before_the_run(capsys, argv, match):
    rc, out, err = cli(capsys, *argv)
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1, err
    assert re.search(match, err), err
    if argv[0] == "run" and "--batch" in argv and "1000000000000" in argv:
        # the CLI has --save-every, not the library's max_output_bytes
        assert "max_output_bytes" not in err and "--save-every" in err


def test_cli_output_size_refusal_names_cli_options(capsys):
    # 10⁵ trajectories × 10⁸ saved states: refused by the library inside the run; the message named max_output_bytes
    rc, _, err = cli(capsys, "run", "plane_pendulum", "--batch", "100000", "--steps", "100000000", "--save-every", "1")
    assert rc == 2 and "max_output_bytes" not in err and "--save-every" in err, err


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
@pytest.mark.slow
def test_cli_stdout_on_a_full_device_still_writes_the_file(tmp_path):
    # `> /dev/full` made the first print raise OSError (ENOSPC): a traceback, and f.npz never written
    out = tmp_path / "f.npz"
    with open("/dev/full", "w") as full:
        run = subprocess.run(
            [sys.executable, "-m", "jaxlagrange", "run", "plane_pendulum", "--steps", "10", "--out", str(out)],
            stdout=full, stderr=subprocess.PIPE, text=True, timeout=120, cwd=Path(__file__).resolve().parents[1],
        )  # fmt: skip
    assert run.returncode == 0 and "Traceback" not in run.stderr, run.stderr
    assert "cannot write to stdout" in run.stderr
    assert jl.load_trajectory(out)[0].q.shape == (11, 1)


# --- simulate and its checks --------------------------------------------------------------------------------------


def run_oscillator(**kw):
    kw = {"dt": 0.1, "steps": 2, **kw}
    return jl.simulate(oscillator, jnp.ones(2), jnp.zeros(2), **kw)


@pytest.mark.parametrize("t0", ["abc", None, 1j], ids=["str", "None", "complex"])
def test_t0_of_the_wrong_type_names_t0(t0):
    # a NumPy TypeError that did not name t0
    with pytest.raises(ValueError, match="t0 must be a finite real scalar"):
        run_oscillator(t0=t0)


def test_t0_too_large_for_dt_is_refused():
    # 1e20 + 0.1 == 1e20 in float64: the time never advanced, and a time-dependent L would see one instant
    with pytest.raises(ValueError, match="t0 = 1e\\+20 is too large for dt = 0.1"):
        run_oscillator(t0=1e20)
    assert bool(run_oscillator(t0=1e6).ok)  # spacing 1e-10 ≪ dt: fine


@pytest.mark.parametrize("limit", [-1, "x"])
def test_max_output_bytes_is_checked(limit):
    with pytest.raises(ValueError, match="max_output_bytes must be a positive number"):
        run_oscillator(max_output_bytes=limit)


def test_steps_beyond_the_int32_counter_are_refused():
    # the loop counts steps in int32: t = t0 + k dt wrapped after 2³¹ steps
    with pytest.raises(ValueError, match="steps = 2147483648 is more than"):
        run_oscillator(steps=2**31, save_every=2**31)  # (refused before any step runs)


def test_raise_if_failed_on_a_hand_made_trajectory():
    # failed_at out of range gave an IndexError
    tr = run_oscillator()
    for at in (7, -1):
        with pytest.raises(ValueError, match="raise_if_failed: failed_at must have the batch shape"):
            jl.raise_if_failed(tr._replace(ok=jnp.array(False), failed_at=jnp.array(at)))


def test_variational_failure_says_the_state_was_finite():
    # a stiff quartic well at dt = 0.1: the first implicit step does not converge while the state is still finite;
    # the report said only "failed"
    L = lambda q, v, t: 0.5 * v @ v - 0.25e4 * jnp.sum(q**4)
    tr = jl.simulate(L, jnp.array([1.0]), jnp.array([0.0]), dt=0.1, steps=3, method="variational")
    assert not bool(tr.ok) and int(tr.failed_at) == 1 and np.all(np.isfinite(np.asarray(tr.q[1])))
    with pytest.raises(jl.SimulationError, match="saved index 1; the state was still finite"):
        jl.raise_if_failed(tr)


@pytest.mark.slow
def test_variational_flag_does_not_depend_on_an_unrelated_coordinate():
    # a free coordinate x beside a stiff quartic y (L = ½|q̇|² − 25 y⁴, dt = 0.1): y's Newton iteration diverges
    # whatever x is; the convergence test was relative to max|q|, so x = 10⁶ hid it
    L = lambda q, v, t: 0.5 * v @ v - 25.0 * q[1] ** 4
    q0 = jnp.array([[0.0, 1.0], [1e6, 1.0]])
    tr = jl.simulate(L, q0, jnp.zeros_like(q0), dt=0.1, steps=3, method="variational")
    np.testing.assert_array_equal(np.asarray(tr.ok), [False, False])
    np.testing.assert_array_equal(np.asarray(tr.failed_at), [1, 1])


# --- RK4: runaway steps and a route-independent failure flag ------------------------------------------------------


def test_rk4_blow_up_is_flagged_before_it_overflows():
    # L = ½q̇² − ½·10⁶q², dt = 0.1: ω dt = 100, RK4's amplification |R(100i)| ≈ 100⁴/24 = 4.2·10⁶ per step. This
    # gave ok=True with q = 1.4e66 after 10 steps; the first step is now flagged, its state still finite
    tr = jl.simulate(lambda q, v, t: 0.5 * v @ v - 0.5e6 * q @ q, jnp.ones(1), jnp.zeros(1), dt=0.1, steps=10)
    assert not bool(tr.ok) and int(tr.failed_at) == 1
    assert np.all(np.isfinite(np.asarray(tr.q)))
    z = 100j
    np.testing.assert_allclose(tr.q[1, 0], (1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24).real, rtol=1e-12)


def test_no_runaway_false_alarms_on_driven_damped_and_unstable_motion():
    # a force switched on from exact rest (Q = sin 3t: zero state, zero force at t = 0), a damped oscillator, an
    # inverted pendulum growing as e^{t} (λ dt = 0.1) and a time-dependent stiffness: none is a runaway
    cases = [
        (lambda q, v, t: 0.5 * v @ v - 0.5 * q @ q + q[0] * jnp.sin(3.0 * t), None),
        (oscillator, jl.rayleigh(lambda q, v, t: 0.5 * 0.8 * v @ v)),
        (lambda q, v, t: 0.5 * v @ v + 0.5 * q @ q, None),
        (lambda q, v, t: 0.5 * v @ v - 0.5 * (2 + jnp.cos(t)) * q @ q, None),
    ]
    for L, Q in cases:
        q0 = jnp.array([[0.0], [1e-3], [1.0]])
        tr = jl.simulate(L, q0, jnp.zeros_like(q0), dt=0.1, steps=60, forces=Q, save_every=60)
        assert np.all(np.asarray(tr.ok)), L


@pytest.mark.slow
def test_failure_flag_does_not_depend_on_the_route():
    # L = ½(1 − q²)q̇² from q = 0, q̇ = 0.5: the energy ½(1 − q²)q̇² = 1/8 gives θ/2 + sin 2θ/4 = t/2 for
    # q = sin θ, so q reaches 1, where M = 1 − q² stops being positive definite, at t = π/2: the step ending at
    # saved index 158 (dt = 0.01). The scalar-entry route's LDLᵀ solved on through M < 0 and flagged at 209; the
    # array route (the same physics with 7 extra free coordinates) at 158
    dt, expected = 0.01, int(np.ceil(np.pi / 2 / 0.01))
    L1 = lambda q, v, t: 0.5 * (1 - q[0] ** 2) * v[0] ** 2
    L8 = lambda q, v, t: 0.5 * (1 - q[0] ** 2) * v[0] ** 2 + 0.5 * v[1:] @ v[1:]
    one = jl.simulate(L1, jnp.zeros(1), jnp.array([0.5]), dt=dt, steps=200)
    eight = jl.simulate(L8, jnp.zeros(8), jnp.array([0.5] + [0.0] * 7), dt=dt, steps=200)
    assert int(one.failed_at) == int(eight.failed_at) == expected
    np.testing.assert_allclose(one.q[: expected - 1, 0], eight.q[: expected - 1, 0], rtol=1e-12)
