"""The ``jaxlagrange`` command line: list, run, sweep, bad arguments, files, a user system file, subprocesses."""

import inspect
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import jaxlagrange as jl
from jaxlagrange.cli import main

REPO = Path(__file__).resolve().parents[1]
USER = REPO / "tests" / "data" / "user_systems.py"


def _catalog():
    from jaxlagrange import systems

    return systems.catalog()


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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
def test_cyclic_momentum_of_a_charged_particle(capsys):
    # Uniform B ẑ in the symmetric gauge: only z is cyclic, so only p_z = m ż = 0.3 is reported, and the magnetic
    # force does no work, so energy is conserved.
    rc, out, err = cli(capsys, "run", f"{USER}:charged_particle", "--steps", 200, "--dt", 1e-3)
    assert rc == 0, err
    assert re.search(r"p_z: 0\.3 → 0\.3", out)
    assert "p_x" not in out and "p_y" not in out
    assert _number(r"max \|E−E0\|/\|E0\| = ([0-9.e+-]+)", out) < 1e-12


@pytest.mark.slow
def test_time_dependent_lagrangian_reports_no_energy_law(capsys):
    # L = ½ m ẋ² − ½ k x² + F x cos(w t) depends on t explicitly: h is not conserved, and x is not cyclic.
    rc, out, err = cli(capsys, "run", f"{USER}:driven_oscillator", "--steps", 50, "--method", "variational")
    assert rc == 0, err
    assert "energy: not conserved (L depends on t)" in out and "cyclic" not in out
    assert "with variational" in out


@pytest.mark.slow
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
        (["run", "{USER}:double_pendulum", "--batch", "0"], "argument --batch: must be an integer >= 1"),
        (["run", "{USER}:double_pendulum", "--t0", "nan"], "argument --t0: must be finite"),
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


@pytest.mark.slow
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


def test_progress_bar_and_speed_come_from_the_library_meter(capsys):
    # --progress draws the library's tqdm meter on stderr up to steps/steps; the summary reads the compilation time
    # (the first chunk) and the speed after it from the meter's marks, so the first chunk fits inside the total.
    rc, out, err = cli(capsys, "run", f"{USER}:driven_oscillator", "--steps", 4000, "--progress")
    assert rc == 0, err
    assert "4000/4000" in err and "100%" in err
    speed = _number(r"speed: ([0-9.e+]+) steps/s after compilation", out)
    first = _number(r"first chunk with compilation ([0-9.]+) s", out)
    total = _number(r"total ([0-9.]+) s\)", out)
    assert 0 < first <= total and speed > 0


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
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


# ----------------------------------------------------------------------------------------------------------------
# Boundaries (issue 10): outputs checked before any work, pipes, signals, one-line errors, failed trajectories


def _no_work(monkeypatch):
    # Any integration or fit would fail the test: the refusal must come first.
    import functools

    for name in ("simulate", "sweep", "fit"):

        @functools.wraps(getattr(jl, name))  # keeps the signature, which the parser reads for its defaults
        def refuse(*args, **kwargs):
            raise AssertionError("the command started working before refusing its arguments")

        monkeypatch.setattr(jl, name, refuse)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "{USER}:double_pendulum", "--out", "{T}/nodir/x.npz"], "the folder"),
        (["run", "{USER}:double_pendulum", "--out", "{T}/file.txt/x.npz"], "is not a folder"),
        (["run", "{USER}:double_pendulum", "--out", "{T}/dir.npz"], "it is a folder"),
        (["run", "{USER}:double_pendulum", "--out", "{T}/x.txt"], "name the file FILE.npz"),
        (["run", "{USER}:double_pendulum", "--plot", "{T}/p.xyz"], "unknown picture format '.xyz'"),
        (["run", "{USER}:double_pendulum", "--plot", "{T}/p"], "no extension"),
        (["run", "{USER}:double_pendulum", "--plot", "{T}/nodir/p.png"], "does not exist"),
        (["run", "{USER}:double_pendulum", "--animate", "{T}/a.mp4"], "GIF only"),
        (["run", "{USER}:double_pendulum", "--animate", "{T}/nodir/a.gif"], "does not exist"),
        (["sweep", "{USER}:driven_oscillator", "--param", "k=1,4", "--out", "{T}/nodir/s.npz"], "does not exist"),
        (["fit", "plane_pendulum", "--fit", "l", "--data", "{T}/d.npz", "--out", "{T}/nodir/f.json"], "not exist"),
        (["fit", "plane_pendulum", "--fit", "l", "--data", "{T}/d.npz", "--out", "{T}/f.npz"], "FILE.json"),
        (["fit", "plane_pendulum", "--fit", "l", "--data", "{T}/d.npz", "--plot", "{T}/f.xyz"], "'.xyz'"),
    ],
)
def test_every_output_is_checked_before_any_work(capsys, monkeypatch, tmp_path, argv, message):
    (tmp_path / "file.txt").write_text("")
    (tmp_path / "dir.npz").mkdir()
    jl.save_trajectory(tmp_path / "d.npz", jl.Trajectory(np.arange(3.0), np.zeros((3, 1)), np.zeros((3, 1))))
    before = sorted(os.listdir(tmp_path))
    _no_work(monkeypatch)
    argv = [a.replace("{USER}", str(USER)).replace("{T}", str(tmp_path)) for a in argv]
    rc, _out, err = cli(capsys, *argv)
    assert rc == 2
    assert err.startswith("jaxlagrange: error: argument --") and err.count("\n") == 1, err
    assert message in err
    assert sorted(os.listdir(tmp_path)) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_an_unwritable_folder_is_refused_before_any_work(capsys, monkeypatch, tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    _no_work(monkeypatch)
    rc, _out, err = cli(capsys, "run", f"{USER}:double_pendulum", "--out", locked / "x.npz")
    assert rc == 2 and "no permission" in err


@pytest.mark.slow
def test_files_are_written_when_stdout_has_no_reader(tmp_path):
    # `run ... --out f.npz | head -1` with the reader gone before the first line: every print meets a broken pipe,
    # and the trajectory file is still written, whole, with the run's own exit status and no traceback.
    out_file = tmp_path / "f.npz"
    read, write = os.pipe()
    os.close(read)
    try:
        r = subprocess.run(
            [sys.executable, "-m", "jaxlagrange", "run", f"{USER}:driven_oscillator", "--steps", "100",
             "--out", str(out_file)],
            stdout=write, stderr=subprocess.PIPE, text=True, env=_env(), cwd=tmp_path, timeout=240, check=False,
        )  # fmt: skip
    finally:
        os.close(write)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr, r.stderr
    traj, meta = jl.load_trajectory(out_file)
    # x(t) from the file: the driven oscillator's exact solution would be the oracle, the 101 states the shape
    assert traj.q.shape == (101, 1) and meta["steps"] == 100


_SLOW_WRITE = """
import os, sys, time
import numpy as np
import jaxlagrange._io as io
from jaxlagrange.cli import main

if sys.argv[2] == "named":
    io._write_unnamed = lambda directory, tmp, write: False  # the route of systems without O_TMPFILE

def slow_savez(f, **arrays):
    f.write(b"PK" + b"x" * 100_000)  # a partial archive
    f.flush()
    open(sys.argv[1], "w").close()  # tell the test that the write has begun
    time.sleep(120)

io.np.savez = slow_savez
sys.exit(main(sys.argv[3:]))
"""


def _wait_for(path, proc, timeout=200.0):
    import time

    start = time.monotonic()
    while not os.path.exists(path):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - start < timeout, "the command never got to writing"
        time.sleep(0.05)


@pytest.mark.parametrize("route", ["unnamed", "named"])
@pytest.mark.slow
def test_sigterm_while_writing_leaves_no_temporary_file(tmp_path, route):
    # SIGTERM in the middle of writing --out: one line, exit 143 (128 + 15), and the folder holds nothing at all:
    # neither the output nor a hidden .tmp-* file, whichever way the temporary file was made.
    import signal

    outdir = tmp_path / "out"
    outdir.mkdir()
    ready = tmp_path / "ready"
    argv = ["run", f"{USER}:driven_oscillator", "--steps", "10", "--out", str(outdir / "f.npz")]
    proc = subprocess.Popen(
        [sys.executable, "-c", _SLOW_WRITE, str(ready), route, *argv],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=tmp_path,
    )  # fmt: skip
    _wait_for(ready, proc)
    if route == "named":
        assert [f for f in os.listdir(outdir) if f.startswith(".tmp-")]  # the temporary file does exist meanwhile
    proc.send_signal(signal.SIGTERM)
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1] == "jaxlagrange: terminated" and "Traceback" not in err
    assert os.listdir(outdir) == []


def _handlers_set(pid: int) -> bool:
    # main() has started once SIGTERM is caught (Python leaves SIGTERM at its default until then)
    with open(f"/proc/{pid}/status") as f:
        caught = next(line for line in f if line.startswith("SigCgt:")).split()[1]
    return bool(int(caught, 16) & (1 << (15 - 1)))


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc to see when the handlers are set")
@pytest.mark.parametrize("delay", [0.0, 4.0])
@pytest.mark.slow
def test_ctrl_c_at_any_moment_is_interrupted_130(tmp_path, delay):
    # Ctrl-C as soon as the command starts (loading, tracing, compiling) and in the middle of a long run: one line
    # "interrupted", exit status 130, promptly, and never swallowed (the run would take minutes).
    import signal
    import time

    proc = subprocess.Popen(
        [sys.executable, "-m", "jaxlagrange", "run", "double_pendulum", "--steps", "400000000", "--save-every",
         "400000"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=tmp_path,
    )  # fmt: skip
    start = time.monotonic()
    while not _handlers_set(proc.pid):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - start < 200
        time.sleep(0.01)
    time.sleep(delay)
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "jaxlagrange: interrupted" and "Traceback" not in err
    assert time.monotonic() - sent < 10


def _loaded(pid: int, library: str) -> bool:
    with open(f"/proc/{pid}/maps") as f:
        return library in f.read()


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc to see when jax starts loading")
def test_ctrl_c_while_jax_is_imported_is_interrupted_130(tmp_path):
    # Ctrl-C during `import jax` (about 1 s of the first 1.5 s of every command): the command's handlers must
    # already be set, so the run ends with "interrupted", status 130 and no output file; it used to be swallowed and
    # the 10-step run went on to write its file and exit 0 (issue 20, bug 10). The signal is sent the moment the
    # process maps ml_dtypes' extension, whose loading takes most of jax's import (about 0.6 s): in the middle of
    # `import jax` on a machine under any load, where a fixed delay (~0.2 s) would race the interpreter's start.
    import signal
    import time

    out_file = tmp_path / "f.npz"
    proc = subprocess.Popen(
        [sys.executable, "-m", "jaxlagrange", "run", f"{USER}:driven_oscillator", "--steps", "10", "--out",
         str(out_file)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=tmp_path,
    )  # fmt: skip
    start = time.monotonic()
    while not _loaded(proc.pid, "ml_dtypes"):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - start < 200
        time.sleep(0.002)
    proc.send_signal(signal.SIGINT)
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "jaxlagrange: interrupted" and "Traceback" not in err, err
    assert os.listdir(tmp_path) == []  # neither the output nor a temporary file


def test_a_write_error_is_one_line_and_leaves_nothing(capsys, monkeypatch, tmp_path):
    # The disk fills while --out is written: one line naming the file, exit 1, and no partial or hidden file.
    import errno

    import jaxlagrange._io as jlio

    def full(f, **arrays):
        f.write(b"partial")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(jlio.np, "savez", full)
    rc, _out, err = cli(capsys, "run", f"{USER}:driven_oscillator", "--steps", 10, "--out", tmp_path / "f.npz")
    assert rc == 1
    assert err == f"jaxlagrange: error: cannot write '{tmp_path / 'f.npz'}': No space left on device\n"
    assert os.listdir(tmp_path) == []


_BAD_USER_FILES = {
    "raises": ("def f():\n    raise RuntimeError('boom')\n", "cannot build raises:f(): RuntimeError: boom"),
    "exits": ("import sys\ndef f():\n    sys.exit(3)\n", "it called sys.exit(3)"),
    "exits_on_import": ("import sys\nsys.exit('bye')\ndef f(): pass\n", "cannot load system file"),
    "params_list": (
        "import jax.numpy as jnp, jaxlagrange as jl\n"
        "def f():\n    return jl.System(lambda q, v, t: v[0] ** 2, q0=jnp.zeros(1), params=[1, 2])\n",
        "params is a list, not a dict",
    ),
    "bad_lagrangian": (
        "import jax.numpy as jnp, jaxlagrange as jl\n"
        "def L(q, v, t):\n    raise RuntimeError('no physics here')\n"
        "def f():\n    return jl.System(L, q0=jnp.zeros(1))\n",
        "bad_lagrangian.py:3: RuntimeError: no physics here",
    ),
}


@pytest.mark.parametrize("name", sorted(_BAD_USER_FILES))
def test_errors_in_user_files_are_one_line_and_status_2(capsys, tmp_path, name):
    code, message = _BAD_USER_FILES[name]
    path = tmp_path / f"{name}.py"
    path.write_text(code)
    rc, _out, err = cli(capsys, "run", f"{path}:f", "--steps", 5)
    assert rc == 2
    assert err.startswith("jaxlagrange: error: ") and err.count("\n") == 1, err
    assert message in err and "Traceback" not in err


@pytest.mark.slow
def test_list_never_imports_a_systems_py_in_the_working_folder(tmp_path):
    # A folder that holds its own systems.py (which would leave a marker, then fail): list shows the catalog.
    marker = tmp_path / "imported"
    (tmp_path / "systems.py").write_text(f"open({str(marker)!r}, 'w').close()\nraise RuntimeError('wrong systems')\n")
    r = subprocess.run(
        [sys.executable, "-m", "jaxlagrange", "list"],
        capture_output=True, text=True, env=_env(), cwd=tmp_path, timeout=240, check=False,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert not marker.exists()
    assert {line.split()[0] for line in r.stdout.splitlines()} == set(_catalog())


STIFF = REPO / "tests" / "data" / "stiff_spring.py"


def test_diverged_trajectories_are_reported_and_the_status_is_3(capsys, tmp_path):
    # Stiff spring k = 1e6, dt = 0.1, rk4, batch of 4 around the equilibrium: element 0 is the equilibrium itself
    # and stays there; the 3 others grow by the RK4 amplification |R(iω dt)|, R(z) = Σ_{j≤4} z^j/j!, per step, so
    # they overflow after about log(1.8e308 / (ω |x0|))/log|R| steps. The summary names exactly those 3, the file
    # keeps all 4, and the exit status is 3.
    out_file = tmp_path / "stiff.npz"
    rc, out, err = cli(
        capsys, "run", f"{STIFF}:spring", "--batch", 4, "--spread", 0.01, "--dt", 0.1, "--steps", 100,
        "--save-every", 1, "--out", out_file,
    )  # fmt: skip
    assert rc == 3, err
    assert "FAILED: 3 of 4 trajectories stopped being finite or valid: batch elements 1, 2, 3\n" in out
    assert "3 of 4 trajectories failed" in err
    traj, _ = jl.load_trajectory(out_file)
    assert traj.q.shape == (4, 101, 1)
    np.testing.assert_array_equal(traj.q[0], 0.0)
    z = 1j * 1000.0 * 0.1
    R = abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)
    # in (x, ẋ/ω) the RK4 map is a rotation times |R|; ẋ, ω times larger than x, overflows first
    amplitude = np.hypot(traj.q[1:, 0, 0], traj.qdot[1:, 0, 0] / 1000.0)
    predicted = np.log(np.finfo(np.float64).max / (1000.0 * amplitude)) / np.log(R)
    first = int(np.floor(predicted.min()))
    t_first = _number(r"first failure at t = ([0-9.e+-]+)", out)
    # the first step already grows each state |R| ≈ 4·10⁶-fold: flagged as a runaway step (rk4._GROWTH) at t = dt,
    # long before the overflow
    assert first > 10 and t_first == pytest.approx(0.1), (t_first, first)
    # what was computed before the failure is kept: finite states up to there
    assert np.all(np.isfinite(traj.q[1:, : first - 2]))


@pytest.mark.slow
def test_readme_command_line_examples_run(capsys, monkeypatch, tmp_path):
    # Every command of the README's command-line blocks runs as written (from a scratch folder; the repository's
    # own files by absolute path), with the exit status the README gives: 3 for the stiff spring, 0 otherwise.
    import shlex

    text = (REPO / "README.md").read_text()
    blocks = re.findall(r"<!-- readme:cli -->\n```bash\n(.*?)```", text, flags=re.S)
    lines = [line for block in blocks for line in block.splitlines() if line.startswith("jaxlagrange ")]
    assert len(lines) >= 3
    monkeypatch.chdir(tmp_path)
    for line in lines:
        argv = [a.replace("tests/data/", f"{REPO}/tests/data/") for a in shlex.split(line)[1:]]
        rc, out, err = cli(capsys, *argv)
        assert rc == (3 if "stiff_spring" in line else 0), f"{line}\n{out}\n{err}"
    assert {"run.npz", "fit.json", "fit.png"} <= set(os.listdir(tmp_path))
