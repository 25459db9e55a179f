"""Trajectory files: exact round trips, plain-array layout, atomic writes."""

import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl
import jaxlagrange._io as jlio


def _random_traj(rng, batch=(), S=7, n=3, m=None, dtype=np.float64):
    t = np.linspace(0.0, 1.0, S).astype(dtype)
    q = rng.standard_normal((*batch, S, n)).astype(dtype)
    v = rng.standard_normal((*batch, S, n)).astype(dtype)
    lam = None if m is None else rng.standard_normal((*batch, S, m)).astype(dtype)
    return jl.Trajectory(t, q, v, lam)


@pytest.mark.parametrize(
    "batch, m, dtype", [((), None, np.float64), ((4,), 2, np.float64), ((2, 3), None, np.float32), ((), 1, np.float32)]
)
def test_round_trip_is_exact(tmp_path, batch, m, dtype):
    # Bit-exact round trip of every field, dtype and shape; multipliers None stays None.
    traj = _random_traj(np.random.default_rng(1), batch=batch, m=m, dtype=dtype)
    meta = {
        "system": "double_pendulum",
        "params": {"g": 9.81, "m1": 1.0, "n": 3},
        "dt": 1e-3,
        "method": "rk4",
        "version": jl.__version__,
        "coords": ["theta1", "theta2"],
        "flag": True,
        "nothing": None,
        "scalar": np.float64(0.1),
        "jax_scalar": jnp.asarray(2.5),
        "values": np.array([0.5, 1.0, 2.0]),
    }
    path = tmp_path / "traj.npz"
    jl.save_trajectory(path, traj, **meta)
    back, got = jl.load_trajectory(path)
    for name in ("t", "q", "qdot"):
        a, b = getattr(traj, name), getattr(back, name)
        assert b.dtype == a.dtype and b.shape == a.shape and np.array_equal(a, b)
    if m is None:
        assert back.multipliers is None
    else:
        assert back.multipliers.dtype == traj.multipliers.dtype and np.array_equal(back.multipliers, traj.multipliers)
    assert np.array_equal(got.pop("values"), meta.pop("values"))
    meta["scalar"], meta["jax_scalar"] = 0.1, 2.5
    assert got == meta


def test_file_is_plain_arrays_readable_without_pickle(tmp_path):
    # Any npz reader can use the file: numeric arrays plus one JSON string, nothing pickled.
    traj = _random_traj(np.random.default_rng(2), m=1)
    path = tmp_path / "plain.npz"
    jl.save_trajectory(path, traj, system="plane_pendulum_cartesian", params={"l": 1.0}, dt=0.01)
    with np.load(path, allow_pickle=False) as f:
        assert set(f.files) == {"t", "q", "qdot", "multipliers", "metadata"}
        assert all(f[k].dtype != object for k in f.files)
        header = json.loads(str(f["metadata"]))
        np.testing.assert_array_equal(f["q"], traj.q)
    assert header["metadata"] == {"system": "plane_pendulum_cartesian", "params": {"l": 1.0}, "dt": 0.01}


def test_simulated_multipliers_survive_the_file(tmp_path):
    # Plane pendulum in Cartesian coordinates: the stored λ still equals the seed's λ = −(m/2l²)(ẋ² + ẏ² − g y).
    m, l, g = 1.3, 0.7, 9.81
    L = lambda q, v, t: 0.5 * m * jnp.sum(v**2) - m * g * q[1]
    C = lambda q, t: jnp.array([q[0] ** 2 + q[1] ** 2 - l**2])
    q0 = jnp.array([l * np.sin(0.4), -l * np.cos(0.4)])
    traj = jl.simulate(L, q0, jnp.zeros(2), dt=1e-3, steps=50, constraints=C, save_every=5)
    path = tmp_path / "pend.npz"
    jl.save_trajectory(path, traj, system="pendulum")
    back, meta = jl.load_trajectory(path)
    x, y = back.q[:, 0], back.q[:, 1]
    lam = -(m / (2 * l**2)) * (back.qdot[:, 0] ** 2 + back.qdot[:, 1] ** 2 - g * y)
    np.testing.assert_allclose(back.multipliers[:, 0], lam, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(x**2 + y**2, l**2, atol=1e-9)
    assert meta == {"system": "pendulum"}


def test_write_is_atomic(tmp_path, monkeypatch):
    # A failure while writing leaves the previous file intact and no temporary file behind.
    path = tmp_path / "keep.npz"
    old = _random_traj(np.random.default_rng(3))
    jl.save_trajectory(path, old, run=1)
    before = path.read_bytes()

    def broken_savez(f, **arrays):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(jlio.np, "savez", broken_savez)
    with pytest.raises(OSError, match="disk full"):
        jl.save_trajectory(path, _random_traj(np.random.default_rng(4)), run=2)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["keep.npz"]
    # The file has the permissions of any file the user creates (0o666 less the umask), not mkstemp's 0o600.
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask
    # Overwriting succeeds and replaces the content.
    new = _random_traj(np.random.default_rng(5))
    jl.save_trajectory(path, new, run=3)
    back, meta = jl.load_trajectory(path)
    assert np.array_equal(back.q, new.q) and meta == {"run": 3}
    assert os.listdir(tmp_path) == ["keep.npz"]


def test_bad_inputs_are_value_errors(tmp_path):
    traj = _random_traj(np.random.default_rng(6))
    with pytest.raises(ValueError, match="metadata 'bad' has type object"):
        jl.save_trajectory(tmp_path / "x.npz", traj, bad=object())
    with pytest.raises(ValueError, match="needs a jl.Trajectory"):
        jl.save_trajectory(tmp_path / "x.npz", (traj.t, traj.q))
    with pytest.raises(ValueError, match="cannot read trajectory file"):
        jl.load_trajectory(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a jaxlagrange trajectory file"):
        jl.load_trajectory(tmp_path / "other.npz")
    assert not (tmp_path / "x.npz").exists()


def test_damaged_files_are_one_value_error(tmp_path):
    # A real file cut short, or with bytes overwritten inside its arrays, fails to read with a ValueError that
    # names it (never a zipfile or zlib error from deep inside numpy); so does metadata that is not a JSON object.
    path = tmp_path / "whole.npz"
    jl.save_trajectory(path, _random_traj(np.random.default_rng(7), S=50), system="x")
    raw = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    (tmp_path / "noise.npz").write_bytes(raw[:300] + bytes(range(256)) * 2 + raw[812:])
    for name in ("cut.npz", "noise.npz"):
        with pytest.raises(ValueError, match=rf"cannot read trajectory file .*{name}.*truncated or corrupted"):
            jl.load_trajectory(tmp_path / name)
    np.save(tmp_path / "one.npy", np.zeros(3))
    with pytest.raises(ValueError, match="holds a single array"):
        jl.load_trajectory(tmp_path / "one.npy")
    arrays = dict(np.load(path))
    for text in ("[1, 2]", '{"metadata": 3}', "not json"):
        np.savez(tmp_path / "meta.npz", **{**arrays, "metadata": np.asarray(text)})
        with pytest.raises(ValueError, match="metadata"):
            jl.load_trajectory(tmp_path / "meta.npz")


def test_check_writable_names_the_problem(tmp_path):
    (tmp_path / "file.txt").write_text("")
    (tmp_path / "folder.npz").mkdir()
    jlio.check_writable(tmp_path / "ok.npz")
    for path, message in [
        (tmp_path / "missing" / "x.npz", "does not exist"),
        (tmp_path / "file.txt" / "x.npz", "is not a folder"),
        (tmp_path / "folder.npz", "it is a folder"),
    ]:
        with pytest.raises(ValueError, match=message):
            jlio.check_writable(path)
    assert sorted(os.listdir(tmp_path)) == ["file.txt", "folder.npz"]


_KILLED_MID_WRITE = """
import os, signal, sys
import numpy as np
import jaxlagrange as jl
import jaxlagrange._io as io

def savez(f, **arrays):
    f.write(b"x" * 1_000_000)
    f.flush()
    os.kill(os.getpid(), signal.SIGKILL)

io.np.savez = savez
jl.save_trajectory(sys.argv[1], jl.Trajectory(np.zeros(2), np.zeros((2, 1)), np.zeros((2, 1))))
"""


@pytest.mark.skipif(not hasattr(os, "O_TMPFILE"), reason="needs O_TMPFILE (Linux)")
def test_sigkill_mid_write_leaves_nothing_behind(tmp_path):
    # SIGKILL cannot be caught, so nothing can clean up: with O_TMPFILE the half-written file never had a name, and
    # the kernel frees it with the process. The folder is as empty as before (a 1 MB .tmp-* would be left otherwise).
    import subprocess
    import sys

    out = tmp_path / "out"
    out.mkdir()
    r = subprocess.run([sys.executable, "-c", _KILLED_MID_WRITE, str(out / "f.npz")], check=False, timeout=240)
    assert r.returncode == -9
    assert os.listdir(out) == []


def test_pending_named_temporaries_are_discarded(tmp_path, monkeypatch):
    # The named route (no O_TMPFILE): while write() runs, the hidden file exists and is registered, and
    # discard_partial_writes (what the command's signal exit calls) removes it.
    monkeypatch.setattr(jlio, "_write_unnamed", lambda directory, tmp, write: False)
    seen = []

    def write(f):
        f.write(b"partial")
        seen.extend(os.listdir(tmp_path))
        jlio.discard_partial_writes()
        seen.append(len(os.listdir(tmp_path)))
        raise OSError("stop here")

    with pytest.raises(OSError, match="stop here"):
        jlio.atomic_write(tmp_path / "f.npz", write)
    assert len(seen) == 2 and seen[0].startswith(".tmp-") and seen[0].endswith(".npz") and seen[1] == 0
    assert os.listdir(tmp_path) == []


def test_failure_report_survives_the_file(tmp_path):
    # Trajectory.ok and failed_at go into the file as arrays and come back with their dtypes; a trajectory without
    # them (measured data) comes back with None, as it went in.
    traj = _random_traj(np.random.default_rng(8), batch=(3,))
    ok, at = np.array([True, False, True]), np.array([-1, 4, -1], np.int32)
    jl.save_trajectory(tmp_path / "f.npz", traj._replace(ok=ok, failed_at=at))
    back, _ = jl.load_trajectory(tmp_path / "f.npz")
    assert back.ok.dtype == bool and np.array_equal(back.ok, ok)
    assert back.failed_at.dtype == np.int32 and np.array_equal(back.failed_at, at)
    jl.save_trajectory(tmp_path / "g.npz", traj)
    back, _ = jl.load_trajectory(tmp_path / "g.npz")
    assert back.ok is None and back.failed_at is None
