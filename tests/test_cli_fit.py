"""``jaxlagrange fit``: parameters recovered from trajectory files, its outputs, and bad arguments."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.stats
from PIL import Image
from scipy.special import ellipj, ellipk

import jaxlagrange as jl
from jaxlagrange.cli import main

REPO = Path(__file__).resolve().parents[1]
USER = REPO / "tests" / "data" / "user_systems.py"


def cli(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _fitted(name, out):
    m = re.search(rf"^{re.escape(name)}\s+\S+\s+(\S+)", out, re.MULTILINE)
    assert m, f"no row for {name} in:\n{out}"
    return float(m.group(1))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A plane pendulum with l = 1.3 integrated by the command line itself, 300 steps of dt = 0.01."""
    path = tmp_path_factory.mktemp("fit") / "data.npz"
    rc = main(["run", "plane_pendulum", "--param", "l=1.3", "--steps", "300", "--dt", "0.01", "--out", str(path)])
    assert rc == 0
    return path


@pytest.mark.slow
def test_fit_recovers_the_length_that_made_the_data(capsys, tmp_path, data):
    # The data were integrated with l = 1.3 and the fit starts from l = 1: g/l sets φ̈ = −(g/l) sin φ, so with g
    # fixed the fit must land on the generator's l. The JSON, the table and a rerun of the refitted model agree.
    import matplotlib.pyplot as plt

    figures = plt.get_fignums()
    out_json, png = tmp_path / "fit.json", tmp_path / "fit.png"
    rc, out, err = cli(
        capsys, "fit", "plane_pendulum", "--data", data, "--fit", "l", "--param", "l=1.0", "--steps", 150,
        "--out", out_json, "--plot", png,
    )  # fmt: skip
    assert rc == 0, err
    assert abs(_fitted("l", out) - 1.3) < 1e-3
    record = json.loads(out_json.read_text())
    assert abs(record["fitted"]["l"] - 1.3) < 1e-3 and record["start"] == {"l": 1.0}
    assert record["fixed"] == {"m": 1.0, "g": 9.81} and record["dt"] == 0.01 and record["method"] == "rk4"
    assert record["steps"] <= 150 and len(record["losses"]) == record["steps"]
    assert record["loss"] < 1e-6 * record["losses"][0]
    assert float(re.search(r"as options: --param l=(\S+)", out).group(1)) == pytest.approx(_fitted("l", out))
    # one run of the refitted model from the first observed state retraces the data
    dev = float(re.search(r"max \|q − q_observed\| = (\S+)", out).group(1))
    assert dev < 1e-3
    assert re.search(r"fit: step +\d+/150  loss", err)
    with Image.open(png) as im:
        assert im.format == "PNG" and im.width > 800
    assert plt.get_fignums() == figures  # drawn on its own Figure, never through pyplot


@pytest.mark.slow
def test_fit_of_the_closed_form_pendulum_from_a_plain_npz(capsys, tmp_path):
    # Exact pendulum released from rest at φ0: sin(φ/2) = k sn(K + ωt | k²), k = sin(φ0/2), ω = √(g/l), and
    # φ̇ = 2kω cn dn / cos(φ/2). A bare .npz (t, q, qdot, no metadata) fits l = 1.3 with dt = the spacing of t.
    l, g, phi0 = 1.3, 9.81, 2.0
    t = np.linspace(0.0, 3.0, 301)
    k, w = np.sin(phi0 / 2), np.sqrt(g / l)
    sn, cn, dn, _ = ellipj(ellipk(k**2) + w * t, k**2)
    phi = 2 * np.arcsin(k * sn)
    phidot = 2 * k * w * cn * dn / np.cos(phi / 2)
    path = tmp_path / "exact.npz"
    np.savez(path, t=t, q=phi[:, None], qdot=phidot[:, None])
    rc, out, err = cli(capsys, "fit", "plane_pendulum", "--data", path, "--fit", "l", "--steps", 100, "--positive")
    assert rc == 0, err
    assert "dt = 0.01," in out and "warning" not in err
    assert abs(_fitted("l", out) - l) < 1e-3


@pytest.mark.slow
def test_fit_with_the_damped_model_finds_no_friction(capsys, data):
    # Frictionless data fitted with m l² φ̈ + m g l sin φ = −b φ̇: the misfit vanishes only at b = 0, l = 1.3. The
    # file says another system made it, which is allowed but said on stderr.
    rc, out, err = cli(capsys, "fit", "damped_pendulum", "--data", data, "--fit", "b,l", "--steps", 60, "--no-progress")
    assert rc == 0, err
    assert err.startswith("jaxlagrange: warning:") and "made by 'plane_pendulum'" in err and "fit: step" not in err
    assert abs(_fitted("b", out)) < 1e-3
    assert abs(_fitted("l", out) - 1.3) < 1e-3


@pytest.mark.slow
def test_only_g_over_l_is_identifiable_from_a_batch(capsys, tmp_path):
    # φ̈ = −(g/l) sin φ: three pendulums made with g = 3.7, l = 1.3, refitted with g kept at 9.81, give the same
    # g/l, so l = 1.3 · 9.81/3.7; the file's g differs from the fixed one, which is said on stderr.
    path = tmp_path / "batch.npz"
    rc, _, err = cli(
        capsys, "run", "plane_pendulum", "--param", "g=3.7", "--param", "l=1.3", "--steps", 100, "--dt", 0.01,
        "--batch", 3, "--spread", 0.2, "--out", path,
    )  # fmt: skip
    assert rc == 0, err
    rc, out, err = cli(capsys, "fit", "plane_pendulum", "--data", path, "--fit", "l", "--steps", 60, "--no-progress")
    assert rc == 0, err
    assert "× 3 trajectories" in out
    assert "the data were made with g=3.7 but the fit keeps g=9.81 fixed" in err
    assert abs(_fitted("l", out) - 1.3 * 9.81 / 3.7) < 1e-3


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    t = np.arange(5) * 0.1
    np.savez(d / "noq.npz", t=t)
    (d / "junk.npz").write_text("not an archive\n")
    np.save(d / "one.npy", t)
    two = jl.Trajectory(t, np.zeros((5, 2)), np.zeros((5, 2)))
    jl.save_trajectory(d / "two.npz", two, system="double_pendulum", dt=0.1)
    jl.save_trajectory(d / "sweep.npz", jl.Trajectory(t, np.zeros((2, 5, 1)), np.zeros((2, 5, 1))), swept="l")
    jl.save_trajectory(d / "dp.npz", two, system="user_double_pendulum", dt=0.1)
    (d / "broken.py").write_text("def f(:\n")
    # damaged copies of a real run file: cut in half, and with bytes overwritten in the middle of the arrays
    whole = jl.Trajectory(t, np.sin(t)[:, None], np.cos(t)[:, None])
    jl.save_trajectory(d / "whole.npz", whole, system="plane_pendulum", dt=0.1)
    raw = (d / "whole.npz").read_bytes()
    (d / "truncated.npz").write_bytes(raw[: len(raw) // 2])
    (d / "corrupted.npz").write_bytes(raw[:200] + b"\xff" * 200 + raw[400:])
    # metadata that is not a JSON object, and a 'params' entry that is not a dict
    arrays = dict(np.load(d / "whole.npz"))
    np.savez(d / "meta_list.npz", **{**arrays, "metadata": np.asarray("[1, 2]")})
    np.savez(d / "params_list.npz", **{**arrays, "metadata": np.asarray('{"format": 1, "metadata": {"params": [1]}}')})
    return d


@pytest.mark.parametrize(
    "argv, message",
    [
        (["plane_pendulum", "--fit", "l", "--data", "{D}/none.npz"], "cannot read data file"),
        (["plane_pendulum", "--fit", "l", "--data", "{D}/noq.npz"], "has no array q (it holds t)"),
        (["plane_pendulum", "--fit", "l", "--data", "{D}/junk.npz"], "not an .npz archive"),
        (["plane_pendulum", "--fit", "l", "--data", "{D}/one.npy"], "holds a single array"),
        (["plane_pendulum", "--fit", "l", "--data", "{D}/truncated.npz"], "truncated or corrupted"),
        (["plane_pendulum", "--fit", "l", "--data", "{D}/corrupted.npz"], "truncated or corrupted"),
        (["plane_pendulum", "--fit", "l", "--data", "{D}/meta_list.npz"], "metadata must be a JSON object"),
        (["plane_pendulum", "--fit", "l", "--data", "{D}/params_list.npz"], "'params' is a list"),
        (
            ["plane_pendulum", "--fit", "l", "--data", "{D}/two.npz"],
            "has 2 coordinates per state, plane_pendulum has 1",
        ),
        (["plane_pendulum", "--fit", "l", "--data", "{D}/sweep.npz"], "is a sweep over l"),
        (["plane_pendulum", "--data", "{DATA}"], "fit needs --fit NAME[,NAME...]"),
        (["plane_pendulum", "--fit", "l"], "the following arguments are required: --data"),
        (["plane_pendulum", "--fit", "ll", "--data", "{DATA}"], "unknown parameter 'll' for plane_pendulum"),
        (["plane_pendulum", "--fit", "l", "--param", "gg=1", "--data", "{DATA}"], "unknown parameter 'gg'"),
        (["plane_pendulum", "--fit", "l", "--param", "l=-1", "--data", "{DATA}"], "parameter l must be positive"),
        (["chain", "--fit", "N", "--data", "{DATA}"], "cannot fit N: it is an integer parameter"),
        (
            ["plane_pendulum", "--fit", "l", "--dt", "0.003", "--data", "{DATA}"],
            "on the integration grid t[0] + k·dt (dt = 0.003)",
        ),
        (["plane_pendulum", "--fit", "l", "--out", "p.npz", "--data", "{DATA}"], "the fitted parameters as JSON"),
        (["plane_pendulum", "--fit", "l", "--learning-rate", "0.1", "--data", "{DATA}"], "add --optimizer adam"),
        (["plane_pendulum", "--fit", "l", "--steps", "0", "--data", "{DATA}"], "argument --steps: must be an integer"),
        (["{USER}:double_pendulum", "--fit", "l2", "--data", "{D}/dp.npz"], "its factory looks at their values"),
        (["{D}/broken.py:f", "--fit", "l", "--data", "{DATA}"], "cannot load system file"),
    ],
)
def test_bad_fit_arguments_give_one_line_and_status_2(capsys, data, bad_files, argv, message):
    argv = [a.replace("{DATA}", str(data)).replace("{D}", str(bad_files)).replace("{USER}", str(USER)) for a in argv]
    rc, _out, err = cli(capsys, "fit", *argv)
    assert rc == 2
    *warned, last = err.rstrip("\n").split("\n")
    assert last.startswith("jaxlagrange: error: ") and message in last, err
    assert all(line.startswith("jaxlagrange: warning: ") for line in warned), err
    assert "Traceback" not in err and "fit: step" not in err


@pytest.mark.slow
def test_fit_table_has_stderr_and_flags_the_mass(capsys, data, tmp_path):
    # the plane pendulum's mass cancels from the motion (φ̈ = −(g/l) sin φ): fitting m and l together, the table's
    # ± column gives l a finite standard error and m "undetermined", and the library's warning names params['m']
    rc, out, err = cli(
        capsys, "fit", "plane_pendulum", "--data", data, "--fit", "l,m", "--param", "l=1.0", "--steps", 50,
        "--out", out_json := tmp_path / "fit.json",
    )  # fmt: skip
    assert rc == 0, err
    assert "± stderr" in out
    row_l = re.search(r"^l\s+\S+\s+\S+\s+(\S+)", out, re.MULTILINE).group(1)
    assert 0 < float(row_l) < 1e-3
    assert re.search(r"^m\s+\S+\s+\S+\s+undetermined", out, re.MULTILINE)
    assert "params['m']" in out + err
    # the status column says which parameter the data determine; the JSON's 95 % interval is θ ∓ t_{0.975, ν}·stderr
    # with SciPy's quantile
    assert re.search(r"^l\s+\S+\s+\S+\s+\S+\s+\[\S+, \S+\]\s+determined", out, re.MULTILINE), out
    record = json.loads(out_json.read_text())
    lo, hi = record["interval95"]["l"]
    q = scipy.stats.t.ppf(0.975, record["dof"])
    np.testing.assert_allclose(
        [lo, hi], record["fitted"]["l"] + q * np.array([-1, 1]) * record["stderr"]["l"], rtol=1e-12
    )
    assert record["identifiability"] == {"l": "determined", "m": "undetermined"} and record["converged"]
    assert re.search(r"^m\s+\S+\s+\S+\s+undetermined\s+-\s+undetermined", out, re.MULTILINE)
    assert re.search(r"^converged: the Gauss–Newton step left", out, re.MULTILINE)
