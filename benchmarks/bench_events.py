"""The cost of events: a double pendulum, batch 4096, 1000 RK4 steps (``--quick``: 1024 × 300).

Prints, side by side in one process (ratios are what to read; say the load beside them):
- the run without events, with a guard that never fires (``θ₁ = 10``), and with the elbow stop
  (``systems.double_pendulum_stop``, which fires in many steps of the batch);
- the gradient of a final-state loss against the forward run, without and with the never-firing guard.

The targets of issue 28: never-firing ≤ 1.3×, the joint stop ≤ 2×, gradient/forward within 1.2× of the ratio
without events.

    python benchmarks/bench_events.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jaxlagrange as jl  # noqa: E402
from jaxlagrange import systems  # noqa: E402


def median_times(fs, reps):
    """Median seconds of each of ``fs``, measured in turn (round robin after one warm-up call of each), so that a
    burst of load on the shared machine falls on all of them rather than on one."""
    for f in fs:
        jax.block_until_ready(f())
    ts = [[] for _ in fs]
    for _ in range(reps):
        for f, out in zip(fs, ts):
            t = time.perf_counter()
            jax.block_until_ready(f())
            out.append(time.perf_counter() - t)
    return [float(np.median(t)) for t in ts]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    opts = ap.parse_args()
    B, S, reps = (1024, 300, 3) if opts.quick else (4096, 1000, 5)
    dp = systems.double_pendulum()
    stop = systems.double_pendulum_stop()
    key = jax.random.PRNGKey(0)
    q0 = jnp.array([0.6, -0.2]) + 0.3 * jax.random.normal(key, (B, 2))
    v0 = jnp.array([0.0, 6.0]) + jax.random.normal(jax.random.PRNGKey(1), (B, 2))
    never = [jl.Event(lambda q, v, t: 10.0 - q[0], restitution=1.0)]
    kw = dict(dt=1e-3, steps=S, save_every=S)

    def run(sys, events=None):
        return lambda: jl.simulate(sys, q0, v0, events=events, **kw).q

    t_plain, t_never, t_stop = median_times([run(dp), run(dp, never), run(stop)], reps)
    fired = jl.simulate(stop, q0, v0, **kw).events.count
    print(f"load {os.getloadavg()[0]:.2f}; batch {B}, {S} RK4 steps, double pendulum, float64")
    print(f"no events          {t_plain:8.3f} s  {B * S / t_plain / 1e6:6.2f} M steps/s")
    print(f"never-firing guard {t_never:8.3f} s  {t_never / t_plain:6.2f} x")
    print(f"elbow stop         {t_stop:8.3f} s  {t_stop / t_plain:6.2f} x  ({float(jnp.mean(fired)):.1f} events each)")

    def loss(events):
        def f(v0):
            return jnp.sum(jl.simulate(dp, q0, v0, events=events, **kw).q[..., -1, :] ** 2)

        return f

    for name, events in (("no events", None), ("never-firing guard", never)):
        f = jax.jit(loss(events))
        g = jax.jit(jax.grad(loss(events)))
        tf, tg = median_times([lambda f=f: f(v0), lambda g=g: g(v0)], reps)
        print(f"gradient/forward, {name:18s} {tg / tf:6.2f}  (forward {tf:.3f} s, gradient {tg:.3f} s)")


if __name__ == "__main__":
    main()
