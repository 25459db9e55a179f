"""The cost of the runaway-step flag (``_simulate._GROWTH``): the double pendulum of ``run.py`` (batch 4096, 1000
RK4 steps) with the flag and compiled without it, side by side in one process, alternating, median of the
per-round ratio.

    python benchmarks/bench_runaway.py [--batch B] [--steps S] [--repeats R]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_num_cpu_devices", int(os.environ.get("JL_BENCH_DEVICES", os.cpu_count() or 1)))

import jax.numpy as jnp
import routes as R
from run import DT, side_by_side

import jaxlagrange as jl


@dataclasses.dataclass(frozen=True)
class Unflagged(jl.RK4):
    """RK4 under another name, so that its loop is compiled (and cached) apart: traced without the flag."""


def without_flag(run):
    """``run`` traced (on its first call) with ``_ran_away`` returning False: the loop as it was without it."""
    import jaxlagrange._simulate as sim

    def call(*args):
        keep = sim._ran_away
        sim._ran_away = lambda before, after, dt: jnp.zeros(jnp.shape(sim._amax(before[0])), bool)
        try:
            return run(*args)
        finally:
            sim._ran_away = keep

    return call


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=9)
    opts = ap.parse_args()
    q0, v0 = (jnp.asarray(x) for x in R.double_pendulum_state(opts.batch))
    fns = {
        "flagged": R.engine_route(R.double_pendulum_lagrangian, DT, opts.steps, method=jl.RK4()),
        "unflagged": without_flag(R.engine_route(R.double_pendulum_lagrangian, DT, opts.steps, method=Unflagged())),
    }
    res = side_by_side(fns, (q0, v0), opts.repeats)
    for name, r in res.items():
        rate = opts.batch * opts.steps / r["time"]
        print(f"{name:>10}: {r['time'] * 1e3:8.1f} ms  {rate:.3g} steps/s  ratio to flagged {r['ratio']:.3f}")


if __name__ == "__main__":
    main()
