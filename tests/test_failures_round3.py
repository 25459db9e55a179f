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


# --- bugs 11, 12 and the weak spots of the command line ----------------------------------------------------------


def _cli(capsys, *argv):
    from jaxlagrange.cli import main

    rc = main([str(a) for a in argv])
    return rc, *capsys.readouterr()


def test_cli_refuses_two_outputs_in_one_file(capsys, tmp_path):
    # --plot x.gif --animate x.gif: the animation overwrote the figure with exit status 0
    rc, _, err = _cli(
        capsys, "run", "plane_pendulum", "--steps", 10, "--plot", tmp_path / "x.gif", "--animate", tmp_path / "x.gif"
    )
    assert rc == 2 and "--plot and --animate both name" in err and err.count("\n") == 1
    assert not (tmp_path / "x.gif").exists()


def test_cli_refuses_a_parameter_given_twice(capsys):
    # --param m=1 --param m=2 silently kept the last
    rc, _, err = _cli(capsys, "run", "plane_pendulum", "--steps", 10, "--param", "l=1", "--param", "l=2")
    assert rc == 2 and "l is given twice" in err


def _every(steps):
    from types import SimpleNamespace

    from jaxlagrange.cli._options import save_every

    return save_every(SimpleNamespace(steps=steps, save_every=None))


def test_default_save_every_of_huge_and_prime_steps(capsys):
    # 10**20 scanned for a divisor one by one, forever; it is past the int32 step counter, refused at once
    from jaxlagrange.cli._options import CLIError

    with pytest.raises(CLIError, match="--steps 100000000000000000000 is more than the 2147483646 steps"):
        _every(10**20)
    # a prime 10007 kept only its two ends (save_every 10007); now all 10008 states, the output still small
    assert _every(10_007) == 1
    # 3·10007: every 3rd step, 10008 states; 10⁴: every 10th, 1001 states (the divisor nearest above steps/1000)
    assert _every(30_021) == 3 and _every(10_000) == 10
    assert capsys.readouterr().err == ""
    # the prime 10⁹+7 has no divisor that keeps a sensible number: its two ends, with a one-line warning
    assert _every(1_000_000_007) == 1_000_000_007
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pass --save-every" in err


def test_cache_warnings_are_one_line_once_and_heal_the_cache(capsys, tmp_path, monkeypatch, recwarn):
    # JAX warns once per program for an unreadable entry (24–34 lines a run) and never replaces the entry
    from jaxlagrange.cli._cache import cache_dir, one_cache_warning

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    (tmp_path / "jaxlagrange").mkdir()
    bad = tmp_path / "jaxlagrange" / "jit__run-0123abcd-cache"
    bad.write_bytes(b"garbage")
    good = tmp_path / "jaxlagrange" / "jit__finish-4567-cache"
    good.write_bytes(b"fine")
    with one_cache_warning():
        for name in ("jit__run", "jit_add", "jit__run"):
            warnings.warn(
                f"Error reading persistent compilation cache entry for '{name}': error: Error -3 while decompressing",
                stacklevel=1,
            )
        warnings.warn("something else", stacklevel=1)
    err = capsys.readouterr().err
    assert err.count(f"the compile cache {cache_dir()} could not be used") == 1
    # other warnings pass through, to whatever showed them before (here pytest's recorder)
    assert "something else" in err or any("something else" in str(w.message) for w in recwarn)
    assert not bad.exists() and good.exists()


def test_fit_refuses_complex_data(capsys, tmp_path):
    data = tmp_path / "c.npz"
    np.savez(data, t=np.linspace(0, 1, 5), q=np.ones((5, 1)) * (1 + 1j))
    rc, _, err = _cli(capsys, "fit", "plane_pendulum", "--data", data, "--fit", "l")
    assert rc == 2 and "must be real numbers, not complex" in err


def test_npz_inflation_is_refused_from_the_headers(tmp_path, monkeypatch):
    # a small archive of zeros that unpacks hundreds of times larger (3 MB -> 3.3 GB RSS before) is refused before
    # anything is unpacked; the thresholds are lowered so that the test archive stays small
    import jaxlagrange._io as io

    monkeypatch.setattr(io, "_PLAIN_BYTES", 2**20)
    path = tmp_path / "bomb.npz"
    np.savez_compressed(path, t=np.arange(3.0), q=np.zeros((3, 2**19)))  # 12 MiB of zeros in ~12 kB
    with pytest.raises(ValueError, match=r"its arrays unpack to 12 MiB from 0\.0 MiB"):
        io.read_arrays(path)
    # a member whose .npy header claims more data than the member holds: np.load would allocate the claim first
    import io as pyio
    import zipfile

    header = pyio.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (10**9,)})
    with zipfile.ZipFile(tmp_path / "lie.npz", "w") as z:
        z.writestr("q.npy", header.getvalue() + bytes(80))
    with pytest.raises(ValueError, match="q.npy declares 8000000000 bytes of data and holds"):
        io.read_arrays(tmp_path / "lie.npz")


def test_fit_json_is_strict_json():
    # an undetermined parameter's stderr and interval are infinite: json.dumps wrote Infinity, which strict
    # parsers (JSON.parse, jq) reject; they are written as null
    import json

    from jaxlagrange.cli._output import strict_json as _strict

    record = {"stderr": {"l": [float("inf")]}, "interval95": {"l": [[-float("inf"), float("nan")]]}, "loss": 0.5}
    text = json.dumps(_strict(record), allow_nan=False)
    assert json.loads(text) == {"stderr": {"l": [None]}, "interval95": {"l": [[None, None]]}, "loss": 0.5}


# --- save_from, the lazy namespace -------------------------------------------------------------------------------


@pytest.mark.parametrize("save_from", ["0.5", True, np.bool_(True), b"1"])
def test_save_from_refuses_strings_and_switches(save_from):
    # float('0.5') and float(True) made them times 0.5 and 1.0
    with pytest.raises(ValueError, match="^save_from must be a finite real number"):
        jl.simulate(ho, jnp.ones(1), jnp.zeros(1), dt=0.1, steps=10, save_from=save_from)


def test_jl_systems_resolves_lazily_like_multibody():
    # jl.systems was an AttributeError ("Did you mean: System?") until jaxlagrange.systems was imported: the
    # package's __getattr__ (what a fresh `jl.systems` reaches) now resolves it as it does jl.multibody
    import jaxlagrange.systems as systems

    assert jl.__getattr__("systems") is systems and callable(jl.systems.catalog)
    assert "systems" in jl.__all__


def test_dir_lists_only_public_names():
    names = set(dir(jl))
    assert {"TYPE_CHECKING", "annotations", "importlib"}.isdisjoint(names)
    assert {"simulate", "systems", "multibody", "__version__"} <= names
    assert not [n for n in names if n.startswith("_") and not n.startswith("__")]


# --- the cost of an eager simulate ------------------------------------------------------------------------------


def test_a_second_eager_simulate_does_not_trace_the_lagrangian_again():
    # program_facts traced L on every call to choose the route (13–29 ms of an eager call on a small system): the
    # facts are now kept per structure, as the compiled program is, so a second call with the same L and shapes
    # runs without calling L from Python at all (benchmarks/bench_eager.py times what is left)
    traces = []

    def counted(q, v, t):
        traces.append(1)
        return ho(q, v, t)

    run = lambda: jl.simulate(counted, jnp.ones(2), jnp.zeros(2), dt=0.1, steps=4)  # noqa: E731
    first = run()
    before = len(traces)
    second = run()
    assert len(traces) == before
    np.testing.assert_array_equal(first.q, second.q)
    # with controls too (the held input is part of the structure)
    system = jl.System(counted, forces=lambda q, v, t, u: u)
    jl.simulate(system, jnp.ones(2), jnp.zeros(2), dt=0.1, steps=4, controls=jnp.zeros((2, 2)))
    before = len(traces)
    jl.simulate(system, jnp.ones(2), jnp.zeros(2), dt=0.1, steps=4, controls=jnp.ones((2, 2)))
    assert len(traces) == before


def test_program_facts_are_kept_per_closure_not_per_code():
    # two closures of one function over different Python values are different programs: their facts must differ
    from jaxlagrange._problem import make_problem, program_facts

    def make(trig):
        return lambda q, v, t: 0.5 * v @ v - (jnp.cos(q[0]) if trig else 0.5 * q @ q)

    q = np.zeros(2)
    facts = [program_facts(make_problem(make(trig)), q, q, 0.0) for trig in (False, True, False)]
    assert [f[1] for f in facts] == [False, True, False]


def test_controls_with_columns_the_forces_never_read_are_refused():
    # Q = (u₀, 0) given three columns: u₁ and u₂ were silently ignored; the walk of the forces' program finds
    # which columns reach the output (a matrix product reads every column, a static index one)
    system = jl.System(ho, forces=lambda q, v, t, u: jnp.array([u[0], 0.0]))
    with pytest.raises(ValueError, match=r"^controls has 3 input column\(s\), but .* never read column\(s\) \[1, 2\]"):
        jl.simulate(system, jnp.ones(2), jnp.zeros(2), dt=0.1, steps=4, controls=jnp.ones((2, 3)))
    # the same forces with one column run, and equal the closed form of ẍ = −x + u, x(0) = 1, u = 1: x(t) = 1
    traj = jl.simulate(system, jnp.ones(2), jnp.zeros(2), dt=0.1, steps=4, controls=jnp.ones((2, 1)))
    np.testing.assert_allclose(traj.q[-1, 0], 1.0, atol=1e-12)
