"""Throughput of ``jl.simulate`` on whatever device JAX finds first (a GPU when jax[cuda] is installed), float32 and
float64, at batch 10⁴, 10⁵ and 10⁶, on the catalog's double pendulum and 16-link chain; and the compile time.

    python benchmarks/gpu.py            # on a GPU machine: needs only jax (with CUDA), numpy and jaxlagrange
    python benchmarks/gpu.py --quick    # small batches and few steps: proves the script on a CPU

Each row is one (system, dtype, batch): the first call (trace + compile + run), then the median of three steady runs
of ``steps`` classical RK4 steps with only the final state kept. "compile" is the first call minus a steady run.
M steps/s = batch × steps / second. Initial conditions: the system's defaults plus uniform noise of ±0.3, so the
batch spreads over regular and chaotic motion.
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)  # float64 rows need it; float32 rows pass float32 q0

import numpy as np

import jaxlagrange as jl
from jaxlagrange import systems

DT = 1e-3


def initial_states(system, batch: int, dtype, seed: int = 0):
    """``(q0, qdot0)`` of shape ``(batch, n)`` in ``dtype``: the system's defaults plus uniform noise of ±0.3."""
    rng = np.random.default_rng(seed)
    q0, v0 = np.asarray(system.q0), np.asarray(system.qdot0)
    q = q0 + rng.uniform(-0.3, 0.3, (batch, q0.size))
    v = v0 + rng.uniform(-0.3, 0.3, (batch, v0.size))
    return jax.device_put(q.astype(dtype)), jax.device_put(v.astype(dtype))


def measure(system, batch: int, dtype, steps: int, repeats: int = 3) -> dict:
    """First-call and steady times of ``jl.simulate`` on one batch, final state only."""
    q0, v0 = initial_states(system, batch, dtype)

    def run():
        tr = jl.simulate(system, q0, v0, dt=DT, steps=steps, save_every=steps, check=False)
        return jax.block_until_ready(tr.q)

    t = time.perf_counter()
    q = run()
    first = time.perf_counter() - t
    assert q.dtype == dtype, f"simulate returned {q.dtype} for {dtype} input"
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        q = run()
        ts.append(time.perf_counter() - t)
    steady = float(np.median(ts))
    finite = float(np.mean(np.all(np.isfinite(np.asarray(q)), axis=(-2, -1))))
    return {"first": first, "run": steady, "msteps": batch * steps / steady / 1e6, "finite": finite}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="batch 64 and 256, few steps: a check that runs on a CPU")
    opts = ap.parse_args()
    batches = [64, 256] if opts.quick else [10_000, 100_000, 1_000_000]
    cat = systems.catalog()
    cases = [
        ("double pendulum", cat["double_pendulum"](), 50 if opts.quick else 1000),
        ("chain N = 16", cat["chain"](N=16), 10 if opts.quick else 100),
    ]
    dev = jax.devices()[0]
    print(f"jax {jax.__version__}, device {dev.platform}: {dev.device_kind} (×{jax.device_count()}); dt = {DT}")
    head = f"{'system':16s} {'dtype':8s} {'batch':>9s} {'steps':>6s} {'M steps/s':>11s} {'run s':>8s}"
    head += f" {'first s':>8s} {'compile s':>10s} {'finite':>7s}"
    print(head)
    print("-" * len(head))
    for name, system, steps in cases:
        for dtype in (np.float32, np.float64):
            for batch in batches:
                r = measure(system, batch, dtype, steps)
                print(
                    f"{name:16s} {np.dtype(dtype).name:8s} {batch:>9d} {steps:>6d} {r['msteps']:>11.3g} "
                    f"{r['run']:>8.3f} {r['first']:>8.2f} {r['first'] - r['run']:>10.2f} {r['finite']:>7.0%}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
