"""``jl.sweep``: one run per parameter value, sharded over devices, equal to one-by-one ``jl.simulate`` calls."""

import json
import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl

pytestmark = pytest.mark.timeout(300)

SWEEP_CHILD = textwrap.dedent(
    """
    import json
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    import jaxlagrange as jl
    from jax.tree_util import Partial

    def L(p, q, v, t):  # double pendulum by angles, m1 = l1 = 1
        m1, l1, g, m2, l2 = 1.0, 1.0, 9.81, p["m2"], p["l2"]
        return (0.5 * (m1 + m2) * l1**2 * v[0] ** 2 + 0.5 * m2 * l2**2 * v[1] ** 2
                + m2 * l1 * l2 * jnp.cos(q[0] - q[1]) * v[0] * v[1]
                + (m1 + m2) * g * l1 * jnp.cos(q[0]) + m2 * g * l2 * jnp.cos(q[1]))

    def model(p):
        return Partial(L, p)

    out = {"devices": jax.device_count()}
    for P, shared, method in [(8, True, "rk4"), (6, False, "variational")]:
        params = {"m2": jnp.linspace(0.5, 2.0, P), "l2": jnp.linspace(0.6, 1.4, P)}
        if shared:
            q0, v0 = jnp.array([1.0, 2.0]), jnp.array([0.0, 0.5])
        else:
            q0 = jnp.stack([jnp.linspace(0.2, 1.5, P), -jnp.linspace(0.2, 1.0, P)], -1)
            v0 = jnp.zeros_like(q0)
        tr = jl.sweep(model, params, q0, v0, dt=0.01, steps=200, save_every=10, method=method)
        err = 0.0
        for i in range(P):
            ref = jl.simulate(model({k: x[i] for k, x in params.items()}), q0 if shared else q0[i],
                              v0 if shared else v0[i], dt=0.01, steps=200, save_every=10, method=method)
            err = max(err, float(jnp.max(jnp.abs(ref.q - tr.q[i]))), float(jnp.max(jnp.abs(ref.qdot - tr.qdot[i]))))
            assert np.array_equal(np.asarray(ref.t), np.asarray(tr.t))
        shards = {s.device.id for s in tr.q.addressable_shards}
        rows = [s.data.shape[0] for s in tr.q.addressable_shards]
        out[f"P{P}"] = {"shape": list(tr.q.shape), "err": err, "devices": len(shards),
                        "spec": list(tr.q.sharding.spec), "shard_rows": rows}
    print(json.dumps(out))
    """
)


@pytest.mark.slow
def test_sweep_sharded_over_four_devices_matches_one_by_one():
    # the same run per parameter value as jl.simulate, split over 4 (forced host) devices, P divisible by 4 or not
    env = {
        **os.environ,
        "XLA_FLAGS": "--xla_force_host_platform_device_count=4 --xla_cpu_enable_concurrency_optimized_scheduler=false",
    }
    out = subprocess.run(
        [sys.executable, "-c", SWEEP_CHILD], capture_output=True, text=True, env=env, timeout=240, check=False
    )
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["devices"] == 4
    even, padded = res["P8"], res["P6"]
    assert even["shape"] == [8, 21, 2] and padded["shape"] == [6, 21, 2]
    # P = 8: sharded along P, two rows on each of the 4 devices
    assert even["devices"] == 4 and even["spec"] == ["sweep"] and even["shard_rows"] == [2] * 4
    # P = 6: computed on 4 devices (padded to 8), the padding stripped; the result lives on all 4
    assert padded["devices"] == 4
    assert even["err"] <= 1e-12 and padded["err"] <= 1e-12


def harmonic(k, q, v, t):
    return 0.5 * jnp.dot(v, v) - 0.5 * k * jnp.dot(q, q)


def model(k):
    return lambda q, v, t: harmonic(k, q, v, t)


def test_sweep_single_device_closed_form():
    # harmonic oscillators x(t) = x0 cos(√k t), one per stiffness value, on whatever devices this process has
    ks = jnp.array([0.5, 1.0, 2.0])
    tr = jl.sweep(model, ks, jnp.array([1.0]), jnp.array([0.0]), dt=0.001, steps=1000, save_every=100)
    assert tr.q.shape == (3, 11, 1) and tr.t.shape == (11,)
    exact = np.cos(np.sqrt(np.asarray(ks))[:, None] * np.asarray(tr.t)[None, :])
    np.testing.assert_allclose(tr.q[..., 0], exact, atol=1e-10)


def test_sweep_bad_inputs():
    with pytest.raises(ValueError, match="leading size"):
        jl.sweep(
            lambda p: model(p["a"]), {"a": jnp.ones(3), "b": jnp.ones(2)}, jnp.ones(1), jnp.zeros(1), dt=0.01, steps=10
        )
    with pytest.raises(ValueError, match="scalar"):
        jl.sweep(model, jnp.asarray(1.0), jnp.ones(1), jnp.zeros(1), dt=0.01, steps=10)
    with pytest.raises(ValueError, match=r"\(P, n\)"):
        jl.sweep(model, jnp.ones(3), jnp.ones((2, 1)), jnp.zeros((2, 1)), dt=0.01, steps=10)
    with pytest.raises(ValueError, match="dt"):
        jl.sweep(model, jnp.ones(3), jnp.ones(1), jnp.zeros(1), dt=0.0, steps=10)
