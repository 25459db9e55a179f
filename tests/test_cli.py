"""The ``jaxlagrange`` command line: list, run, sweep, bad arguments, files, a user system file, subprocesses."""

import importlib.util
import inspect
import os
import re
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

import jaxlagrange as jl
from jaxlagrange._cli import integrate, main

REPO = Path(__file__).resolve().parents[1]
USER = REPO / "tests" / "data" / "user_systems.py"


def _catalog():
    systems = pytest.importorskip("systems")
    if not hasattr(systems, "catalog"):
        pytest.skip("the systems catalog is not available")
    return systems.catalog()


def _user_module():
    spec = importlib.util.spec_from_file_location("user_systems_for_tests", USER)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def cli(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _number(pattern, text):
    m = re.search(pattern, text)
    assert m, f"{pattern!r} not in:\n{text}"
    return float(m.group(1))


def _double_pendulum_energy(q, v, m1=1.0, m2=1.0, l1=1.0, l2=1.0, g=9.81):
    # Closed form of the seed's double pendulum: T + V in the angles from the downward vertical.
    a, b = q[..., 0], q[..., 1]
    da, db = v[..., 0], v[..., 1]
    T = 0.5 * (m1 + m2) * l1**2 * da**2 + 0.5 * m2 * l2**2 * db**2 + m2 * l1 * l2 * da * db * np.cos(a - b)
    V = -(m1 + m2) * g * l1 * np.cos(a) - m2 * g * l2 * np.cos(b)
    return T + V


def test_list_shows_every_catalog_system_with_its_parameters(capsys):
    # One line per catalog entry, naming every factory parameter with its default (from inspect.signature).
    cat = _catalog()
    rc, out, _ = cli(capsys, "list")
    assert rc == 0
    lines = {line.split()[0]: line for line in out.splitlines()}
    assert set(lines) == set(cat)
    for name, factory in cat.items():
        system = factory()
        for coord in system.coords:
            assert coord in lines[name]
        for p in inspect.signature(factory).parameters.values():
            assert f" {p.name}=" in lines[name]


def test_run_prints_energy_drift_and_writes_metadata(capsys, tmp_path):
    # The printed drift max|E−E0|/|E0| equals the drift of the closed-form double-pendulum energy along the saved run.
    out_file = tmp_path / "dp.npz"
    rc, out, err = cli(
        capsys, "run", f"{USER}:double_pendulum", "--steps", 400, "--dt", 2e-3, "--param", "g=3.7", "--out", out_file
    )
    assert rc == 0, err
    traj, meta = jl.load_trajectory(out_file)
    E = _double_pendulum_energy(traj.q, traj.qdot, g=3.7)
    drift = np.max(np.abs(E - E[0])) / abs(E[0])
    printed = _number(r"max \|E−E0\|/\|E0\| = ([0-9.e+-]+)", out)
    assert printed == pytest.approx(drift, rel=2e-2)
    assert 0 < drift < 1e-8  # RK4 at dt = 2e-3: O(dt⁴)
    assert traj.multipliers is None and traj.q.shape == (401, 2)
    np.testing.assert_array_equal(traj.q[0], [2.0, 2.5])
    assert meta["system"] == "user_double_pendulum" and meta["params"]["g"] == 3.7
    assert meta["dt"] == 2e-3 and meta["method"] == "rk4" and meta["steps"] == 400
    assert meta["version"] == jl.__version__ and meta["coords"] == ["theta1", "theta2"]
    assert f"wrote {out_file}" in out


def test_run_batch_projects_onto_the_constraint(capsys, tmp_path):
    # --batch spreads the initial state; for a Cartesian pendulum every element is put back on x² + y² = l² with
    # x ẋ + y ẏ = 0, and the multipliers come back with the trajectory.
    out_file = tmp_path / "b.npz"
    rc, out, err = cli(
        capsys,
        "run",
        f"{USER}:cartesian_pendulum",
        "--param",
        "l=0.8",
        "--batch",
        5,
        "--spread",
        0.05,
        "--steps",
        30,
        "--dt",
        1e-3,
        "--out",
        out_file,
    )
    assert rc == 0, err
    traj, meta = jl.load_trajectory(out_file)
    assert traj.q.shape == (5, 31, 2) and traj.multipliers.shape == (5, 31, 1)
    x, y = traj.q[:, 0, 0], traj.q[:, 0, 1]
    np.testing.assert_allclose(x**2 + y**2, 0.64, atol=1e-12)
    np.testing.assert_allclose(x * traj.qdot[:, 0, 0] + y * traj.qdot[:, 0, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(traj.q[0, 0], [0.8 * np.sin(0.5), -0.8 * np.cos(0.5)], atol=1e-15)
    assert np.all(np.abs(traj.q[1:, 0, 0] - traj.q[0, 0, 0]) > 0)
    assert _number(r"constraint residual: max \|C\| = ([0-9.e+-]+)", out) < 1e-10
    assert "batch of 5" in out and meta["batch"] == 5 and meta["spread"] == 0.05


def test_cyclic_momentum_of_a_charged_particle(capsys):
    # Uniform B ẑ in the symmetric gauge: only z is cyclic, so only p_z = m ż = 0.3 is reported, and the magnetic
    # force does no work, so energy is conserved.
    rc, out, err = cli(capsys, "run", f"{USER}:charged_particle", "--steps", 200, "--dt", 1e-3)
    assert rc == 0, err
    assert re.search(r"p_z: 0\.3 → 0\.3", out)
    assert "p_x" not in out and "p_y" not in out
    assert _number(r"max \|E−E0\|/\|E0\| = ([0-9.e+-]+)", out) < 1e-12


def test_time_dependent_lagrangian_reports_no_energy_law(capsys):
    # L = ½ m ẋ² − ½ k x² + F x cos(w t) depends on t explicitly: h is not conserved, and x is not cyclic.
    rc, out, err = cli(capsys, "run", f"{USER}:driven_oscillator", "--steps", 50, "--method", "variational")
    assert rc == 0, err
    assert "energy: not conserved (L depends on t)" in out and "cyclic" not in out
    assert "with variational" in out


def test_every_catalog_system_runs(capsys):
    # Every catalog system integrates from its defaults; conservative ones keep E to rounding over 20 tiny steps,
    # constrained ones stay on C = 0.
    cat = _catalog()
    for name in cat:
        rc, out, err = cli(capsys, "run", name, "--steps", 20, "--dt", 1e-4, "--no-progress")
        assert rc == 0, f"{name}: {err}"
        assert "integrated 20 steps" in out, name
        if "energy drift" in out:
            assert _number(r"= ([0-9.e+-]+)  \(E0", out) < 1e-10, name
        else:
            assert "energy: not conserved" in out, name
        if cat[name]().constraints is not None:
            assert _number(r"max \|C\| = ([0-9.e+-]+)", out) < 1e-10, name


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "double_pendulm"], "unknown system 'double_pendulm'; did you mean double_pendulum"),
        (["run", "{USER}:double_pendulum", "--param", "gg=1"], "unknown parameter 'gg'"),
        (["run", "{USER}:double_pendulum", "--param", "g=abc"], "g='abc' is not a valid float"),
        (["run", "{USER}:double_pendulum", "--param", "g"], "--param needs NAME=VALUE"),
        (["run", "{USER}:double_pendulum", "--dt", "0"], "argument --dt: must be positive"),
        (["run", "{USER}:double_pendulum", "--dt", "-0.001"], "argument --dt: must be positive"),
        (["run", "{USER}:double_pendulum", "--steps", "0"], "argument --steps: must be an integer >= 1"),
        (["run", "{USER}:double_pendulum", "--steps", "10", "--save-every", "3"], "--save-every 3 must divide"),
        (["run", "{USER}:double_pendulum", "--q0", "1", "2", "3"], "--q0 needs 2 numbers"),
        (["run", "{USER}:double_pendulum", "--method", "euler"], "invalid choice: 'euler'"),
        (["run", "{USER}:double_pendulum", "--batch", "0"], "--batch must be >= 1"),
        (["run", "{USER}:double_pendulum", "--param", "m1=-1"], "masses and lengths must be positive"),
        (["run", "{USER}:not_a_system"], "returned int, not a jl.System"),
        (["run", "{USER}:missing"], "has no factory function 'missing'"),
        (["run", "no/such/file.py:f"], "cannot read system file"),
        (["run", "{BROKEN}:f"], "cannot load system file"),
        (["run", "{USER}:cartesian_pendulum", "--q0", "1", "1"], "off the constraint surface"),
        (["sweep", "{USER}:driven_oscillator", "--param", "k=1"], "sweep needs one parameter with several values"),
        (["frobnicate"], "invalid choice: 'frobnicate'"),
        ([], "required: COMMAND"),
    ],
)
def test_bad_arguments_give_one_line_and_status_2(capsys, tmp_path, argv, message):
    broken = tmp_path / "broken.py"
    broken.write_text("def f(:\n")
    argv = [a.replace("{USER}", str(USER)).replace("{BROKEN}", str(broken)) for a in argv]
    rc, _out, err = cli(capsys, *argv)
    assert rc == 2
    assert err.startswith("jaxlagrange: error: ") and err.count("\n") == 1, err
    assert message in err and "Traceback" not in err


def test_float32_run_leaves_the_callers_precision_alone(capsys, tmp_path):
    # --float32 computes in float32 (the saved arrays say so) and restores the caller's jax_enable_x64 afterwards;
    # the harmonic solution x = cos t (F = 0) is still met to float32 accuracy.
    import jax

    out_file = tmp_path / "f32.npz"
    before = jax.config.jax_enable_x64
    rc, _, err = cli(
        capsys,
        "run",
        f"{USER}:driven_oscillator",
        "--param",
        "F=0",
        "--steps",
        100,
        "--dt",
        1e-2,
        "--float32",
        "--out",
        out_file,
    )
    assert rc == 0, err
    assert jax.config.jax_enable_x64 == before
    traj, meta = jl.load_trajectory(out_file)
    assert traj.q.dtype == np.float32 and meta["dtype"] == "float32"
    np.testing.assert_allclose(traj.q[:, 0], np.cos(traj.t.astype(float)), atol=1e-5)


def test_help_exits_zero(capsys):
    rc, out, _ = cli(capsys, "run", "--help")
    assert rc == 0 and "--batch" in out and "--animate" in out


def test_user_can_project_a_given_state(capsys):
    # --project moves a hand-given (x, y) = (1, 1) onto the circle of radius l = 1.
    rc, out, err = cli(capsys, "run", f"{USER}:cartesian_pendulum", "--q0", "1,1", "--project", "--steps", 10)
    assert rc == 0, err
    assert _number(r"max \|C\| = ([0-9.e+-]+)", out) < 1e-12


def test_sweep_matches_harmonic_closed_form(capsys, tmp_path):
    # With F = 0 the oscillator is harmonic: x(t) = cos(√(k/m) t) from x = 1 at rest, for each swept k.
    out_file = tmp_path / "sweep.npz"
    ks = [1.0, 4.0, 9.0]
    rc, out, err = cli(
        capsys,
        "sweep",
        f"{USER}:driven_oscillator",
        "--param",
        "F=0",
        "--param",
        "k=1,4,9",
        "--steps",
        500,
        "--dt",
        2e-3,
        "--out",
        out_file,
    )
    assert rc == 0, err
    traj, meta = jl.load_trajectory(out_file)
    assert traj.q.shape == (3, 501, 1)
    np.testing.assert_allclose(traj.q[:, -1, 0], np.cos(np.sqrt(ks) * 1.0), rtol=1e-9)
    np.testing.assert_array_equal(meta["values"], ks)
    assert meta["swept"] == "k" and meta["params"]["F"] == 0.0
    for k in ks:
        assert re.search(rf"^\s+{k:g}\s+{np.cos(np.sqrt(k)):.6g}\b", out, re.MULTILINE), out


def test_chunked_run_equals_one_simulate_and_shows_progress(capsys):
    # Integrating in chunks from the last state (t0 advanced) reproduces one simulate call: the driven oscillator's
    # explicit t checks that each chunk starts at the right time.
    system = _user_module().driven_oscillator()
    q0, v0 = jnp.asarray([[1.0], [0.5]]), jnp.asarray([[0.0], [0.2]])
    traj, timing = integrate(system, q0, v0, dt=1e-3, steps=2000, t0=0.3, method="rk4", save_every=10, progress=True)
    ref = jl.simulate(system, q0, v0, dt=1e-3, steps=2000, t0=0.3, save_every=10)
    assert timing.compiled_once
    np.testing.assert_allclose(traj.t, ref.t, rtol=1e-13)
    np.testing.assert_allclose(traj.q, ref.q, rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(traj.qdot, ref.qdot, rtol=1e-11, atol=1e-13)
    err = capsys.readouterr().err
    assert "100% 2000/2000 steps" in err


def test_plot_and_animation_from_the_command_line(capsys, tmp_path):
    png, gif = tmp_path / "dp.png", tmp_path / "dp.gif"
    rc, out, err = cli(
        capsys,
        "run",
        f"{USER}:double_pendulum",
        "--steps",
        300,
        "--dt",
        1e-2,
        "--plot",
        png,
        "--animate",
        gif,
        "--frames",
        12,
    )
    assert rc == 0, err
    assert png.stat().st_size > 30_000
    with Image.open(png) as im:
        assert im.format == "PNG" and im.width > 800
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames == 12
    assert f"wrote {gif} (12 frames)" in out


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    env.setdefault("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=false")
    return env


def test_python_dash_m_runs_a_user_file(tmp_path):
    # A fresh process: `python -m jaxlagrange` on a user file, writing a file that loads back with its metadata.
    out_file = tmp_path / "p.npz"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "jaxlagrange",
            "run",
            f"{USER}:cartesian_pendulum",
            "--steps",
            "10",
            "--out",
            str(out_file),
        ],
        check=False,
        capture_output=True,
        text=True,
        env=_env(),
        cwd=tmp_path,
        timeout=240,
    )
    assert r.returncode == 0, r.stderr
    assert "constraint residual" in r.stdout
    traj, meta = jl.load_trajectory(out_file)
    assert traj.q.shape == (11, 2) and meta["system"] == "user_cartesian_pendulum"


def test_console_script_bad_argument_has_no_traceback(tmp_path):
    script = Path(sys.executable).with_name("jaxlagrange")
    if not script.exists():
        pytest.skip("console script not installed next to this Python")
    r = subprocess.run(
        [str(script), "run", "double_pendulm"],
        check=False,
        capture_output=True,
        text=True,
        env=_env(),
        cwd=REPO,
        timeout=240,
    )
    assert r.returncode == 2
    assert r.stderr.startswith("jaxlagrange: error: unknown system") and "Traceback" not in r.stderr
    r = subprocess.run([str(script), "--version"], check=False, capture_output=True, text=True, env=_env(), timeout=240)
    assert r.returncode == 0 and r.stdout.strip() == f"jaxlagrange {jl.__version__}"
