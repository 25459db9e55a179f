"""One ``jl.sweep`` call spanning two processes on this machine (multi-controller JAX on CPU, gloo collectives),
against one-process ``jl.simulate`` runs of every parameter value: the same physics whichever process computed it."""

import os
import socket
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl
from jaxlagrange import systems

pytestmark = pytest.mark.timeout(240)

WORKER = textwrap.dedent(
    """
    import sys
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.config.update("jax_enable_x64", True)
    pid, port, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
    jax.distributed.initialize(f"localhost:{port}", num_processes=2, process_id=pid)

    import jax.numpy as jnp
    import numpy as np
    from jax.experimental import multihost_utils

    import jaxlagrange as jl
    from jaxlagrange import systems


    def model(p):
        return systems.catalog()["double_pendulum"](l2=p)


    assert jax.process_count() == 2 and len(jax.devices()) == 2, (jax.process_count(), jax.devices())
    values = jnp.linspace(0.5, 1.5, 5)
    tr = jl.sweep(model, values, jnp.array([1.0, -0.5]), jnp.zeros(2), dt=1e-2, steps=50, save_every=10)
    q = multihost_utils.process_allgather(tr.q, tiled=True)
    ok = multihost_utils.process_allgather(tr.ok, tiled=True)
    if pid == 0:
        np.savez(out, q=np.asarray(q), ok=np.asarray(ok), devices=len(jax.devices()))
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_sweep_across_two_processes(tmp_path):
    script = tmp_path / "worker.py"
    script.write_text(WORKER)
    out = tmp_path / "out.npz"
    port = str(_free_port())
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("XLA_FLAGS", None)
    procs = [
        subprocess.Popen(
            [sys.executable, str(script), str(i), port, str(out)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for i in range(2)
    ]
    logs = []
    try:
        for p in procs:
            logs.append(p.communicate(timeout=200)[0])
    finally:
        for p in procs:
            p.kill()
    assert all(p.returncode == 0 for p in procs), "\n---\n".join(logs)[-3000:]
    res = np.load(out)
    assert int(res["devices"]) == 2
    assert res["ok"].all()
    # the reference: each value alone, in this process
    values = np.linspace(0.5, 1.5, 5)
    for i, l2 in enumerate(values):
        dp = systems.catalog()["double_pendulum"](l2=float(l2))
        ref = jl.simulate(dp, jnp.array([1.0, -0.5]), jnp.zeros(2), dt=1e-2, steps=50, save_every=10)
        np.testing.assert_allclose(res["q"][i], np.asarray(ref.q), rtol=0, atol=1e-13)
