"""Issue 20's fit cases (the fuzzing pass), for whoever owns jaxlagrange/_fit.py and cli/fit.py: each case as
written, with the clear ValueError or the correct result. They failed when written (the fit helper's rewrite was
under way, so _fit.py was left alone here)."""

import os
import subprocess
import sys
import warnings
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from jax.tree_util import Partial

import jaxlagrange as jl

pytestmark = pytest.mark.timeout(300)
REPO = Path(__file__).resolve().parents[1]


def oscillator(p, q, v, t):
    return 0.5 * v[0] ** 2 - 0.5 * p["k"] * q[0] ** 2


def oscillator_data(k=2.0, n=21, dt=0.05):
    # closed form x = cos(ω t), ω = √k
    t = np.arange(n) * dt
    w = np.sqrt(k)
    return jl.Trajectory(jnp.asarray(t), jnp.asarray(np.cos(w * t))[:, None], jnp.asarray(-w * np.sin(w * t))[:, None])


def model(p):
    return Partial(oscillator, p)


@pytest.mark.parametrize("leaf", ["abc", 1.5 + 0.5j], ids=["string", "complex"])
def test_fit_refuses_non_real_parameter_leaves(leaf):
    # a string leaf was accepted and "fitted"; a complex one gave a raw TypeError
    with pytest.raises(ValueError, match="params.*(real|float)"):
        jl.fit(model, {"k": leaf}, oscillator_data(), dt=0.05, steps=3)


def test_fit_weights_all_zero_without_numpy_warnings():
    # weights=(0, 0) make the loss identically 0: either refused by name or fitted silently, never NumPy's
    # RuntimeWarnings (0/0 in the scaled loss or the covariance)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        try:
            jl.fit(model, {"k": 1.8}, oscillator_data(), dt=0.05, steps=3, weights=(0.0, 0.0))
        except ValueError as e:
            assert "weights" in str(e)


_PEAK = """
import resource, sys
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, numpy as np
from jax.tree_util import Partial
import jaxlagrange as jl
sys.path.insert(0, {tests!r})
from test_fuzz_fit import model, oscillator_data
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
res = jl.fit(model, {{"k": 1.8}}, oscillator_data(), dt=0.05, steps={steps})
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(res.steps, (after - before) // 1024)
"""


@pytest.mark.slow
def test_fit_memory_does_not_grow_with_the_steps_cap():
    # the loss history was preallocated to the cap: steps = 3e8 peaked at 2.75 GB for a fit that converges in ~8.
    # 5e7 steps (400 MB of float64 if preallocated) must cost no more memory than 50 steps do
    code = _PEAK.format(tests=str(REPO / "tests"), steps=50_000_000)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=240, cwd=REPO)
    assert out.returncode == 0, out.stderr[-2000:]
    steps, grown_mb = map(int, out.stdout.split()[-2:])
    assert steps < 50 and grown_mb < 150, (steps, grown_mb)


@pytest.mark.slow
def test_cli_fit_with_a_huge_steps_cap_finishes(tmp_path):
    # `jaxlagrange fit … --steps 100000000000` (1e11) hung (the history preallocated); a fit that converges stops
    # by itself
    data = tmp_path / "run.npz"
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    run = [sys.executable, "-m", "jaxlagrange"]
    subprocess.run(
        [*run, "run", "plane_pendulum", "--param", "l=1.3", "--steps", "100", "--dt", "0.01", "--out", str(data)],
        check=True, capture_output=True, timeout=120, env=env, cwd=tmp_path,
    )  # fmt: skip
    out = subprocess.run(
        [*run, "fit", "plane_pendulum", "--data", str(data), "--fit", "l", "--param", "l=1", "--steps", "100000000000"],
        capture_output=True, text=True, timeout=180, env=env, cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert "final loss" in out.stdout
