"""``jl.simulate`` splits a batch over several local devices: the per-trajectory results are those of one device
(each device runs the same per-element program; bitwise on the fast loop, to rounding on the (B, n) layout), with
padding for a batch the device count does not divide, constraints and failure flags included. Run in a subprocess, since the device count is fixed at start-up."""

import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.timeout(240)

SCRIPT = textwrap.dedent(
    """
    import jax

    jax.config.update("jax_num_cpu_devices", 2)
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import jaxlagrange as jl
    from jaxlagrange import systems

    assert len(jax.local_devices()) == 2
    dp = systems.catalog()["double_pendulum"]()
    q0 = jnp.stack([dp.q0 + 1e-2 * i for i in range(37)])  # 37: padded to 38 over 2 devices
    v0 = jnp.zeros_like(q0)
    one = jl.simulate(dp, q0, v0, dt=1e-2, steps=60, devices=False)
    two = jl.simulate(dp, q0, v0, dt=1e-2, steps=60, devices=jax.local_devices())
    assert len(two.q.sharding.device_set) == 2 or two.q.shape[0] == 37
    assert bool(jnp.all(one.q == two.q)) and bool(jnp.all(one.qdot == two.qdot)), "q differs"
    assert bool(jnp.all(one.ok == two.ok)) and two.ok.shape == (37,)

    pc = systems.catalog()["plane_pendulum_cartesian"]()
    qs = jnp.stack([pc.q0] * 40)
    one = jl.simulate(pc, qs, jnp.zeros_like(qs), dt=1e-2, steps=30, devices=False)
    auto = jl.simulate(pc, qs, jnp.zeros_like(qs), dt=1e-2, steps=30)  # 40 ≥ 16 per device: split by default
    assert len(auto.q.sharding.device_set) == 2
    # the Cartesian pendulum takes the scalar-entry route on the (B, n) layout, which XLA vectorizes differently for
    # 40 and for 20 rows (last-bit differences); its split is the same computation to rounding, not bitwise
    assert float(jnp.abs(one.q - auto.q).max()) <= 1e-14 * float(jnp.abs(one.q).max())
    lam = float(jnp.abs(one.multipliers).max())
    assert float(jnp.abs(one.multipliers - auto.multipliers).max()) <= 1e-13 * lam

    stiff = lambda q, v, t: 0.5 * v @ v - 0.5e6 * q @ q
    x0 = jnp.array([[0.0], [1.0], [0.0], [2.0]])
    tr = jl.simulate(stiff, x0, jnp.zeros_like(x0), dt=0.1, steps=100, devices=jax.local_devices())
    assert tr.ok.tolist() == [True, False, True, False], tr.ok
    print("OK")
    """
)


@pytest.mark.slow
def test_batch_split_over_two_devices_is_bitwise_the_same():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=220)
    assert out.returncode == 0 and "OK" in out.stdout, out.stdout[-2000:] + out.stderr[-3000:]
