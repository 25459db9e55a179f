"""Peak memory of reverse mode through ``jl.simulate``: gradient of a loss on the final state of a batch of double
pendulums, at several step counts, with and without checkpointing.

Each configuration runs in its own subprocess, so its peak resident set size (``resource.getrusage``) is its own.

    python benchmarks/bench_memory.py                      # 64 pendulums, 1e3 and 1e5 steps, default checkpointing
    python benchmarks/bench_memory.py --steps 1000 10000 --checkpoint off auto --save-every final 1
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import jaxlagrange as jl

steps, batch, ckpt, save = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
checkpoint = {"auto": None, "off": False}.get(ckpt, None if ckpt == "auto" else ckpt)
if isinstance(checkpoint, str):
    checkpoint = int(checkpoint)
save_every = steps if save == "final" else int(save)


def L(p, q, v, t):
    # double pendulum by angles
    m1, m2, l1, l2, g = p
    return (0.5 * (m1 + m2) * l1**2 * v[0] ** 2 + 0.5 * m2 * l2**2 * v[1] ** 2
            + m2 * l1 * l2 * jnp.cos(q[0] - q[1]) * v[0] * v[1]
            + (m1 + m2) * g * l1 * jnp.cos(q[0]) + m2 * g * l2 * jnp.cos(q[1]))


def loss(p, q0, v0):
    tr = jl.simulate(jax.tree_util.Partial(L, p), q0, v0, dt=1e-3, steps=steps, save_every=save_every,
                     checkpoint=checkpoint)
    return jnp.sum(tr.q[:, -1] ** 2) + jnp.sum(tr.qdot[:, -1] ** 2)


p = jnp.array([1.0, 1.0, 1.0, 1.0, 9.81])
q0 = jnp.stack([jnp.linspace(0.5, 2.0, batch), jnp.linspace(-1.0, 1.0, batch)], -1)
v0 = jnp.zeros_like(q0)
t = time.perf_counter()
f = jax.jit(jax.value_and_grad(loss)).lower(p, q0, v0).compile()
compile_s = time.perf_counter() - t
temp_mb = f.memory_analysis().temp_size_in_bytes / 2**20
t = time.perf_counter()
val, g = f(p, q0, v0)
jax.block_until_ready(g)
wall = time.perf_counter() - t
ok = bool(jnp.all(jnp.isfinite(g)))
print(json.dumps({"peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "wall_s": wall,
                  "compile_s": compile_s, "temp_mb": temp_mb, "finite": ok}))
"""


def measure(steps: int, batch: int, checkpoint: str, save: str) -> dict:
    env = dict(os.environ)
    env.setdefault("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=false")
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(steps), str(batch), checkpoint, save],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, nargs="+", default=[1000, 100000])
    ap.add_argument("--checkpoint", nargs="+", default=["auto"], help="auto, off, or a segment length in steps")
    ap.add_argument("--save-every", nargs="+", default=["final"], help="'final' (save_every = steps) or an int")
    args = ap.parse_args()
    print(f"gradient of a final-state loss, {args.batch} double pendulums, RK4, float64")
    print(
        f"{'checkpoint':>10} {'save_every':>10} {'steps':>8} {'peak RSS MB':>12} {'XLA temp MB':>12} "
        f"{'compile s':>10} {'run s':>8}"
    )
    peaks = {}
    for ck in args.checkpoint:
        for save in args.save_every:
            for steps in args.steps:
                r = measure(steps, args.batch, ck, save)
                peaks[(ck, save, steps)] = r["peak_rss_mb"]
                flag = "" if r["finite"] else "  (non-finite gradient!)"
                print(
                    f"{ck:>10} {save:>10} {steps:>8} {r['peak_rss_mb']:>12.0f} {r['temp_mb']:>12.1f} "
                    f"{r['compile_s']:>10.1f} {r['wall_s']:>8.2f}{flag}"
                )
            lo, hi = min(args.steps), max(args.steps)
            if lo != hi:
                ratio = peaks[(ck, save, hi)] / peaks[(ck, save, lo)]
                print(f"{'':>10} {'':>10} ratio peak({hi}) / peak({lo}) = {ratio:.2f}")


if __name__ == "__main__":
    main()
