"""The cost of an eager ``jl.simulate`` call beyond its compiled run (issue 30): a sampled-data controller written in
Python calls ``simulate`` once per control period, so what a call costs outside the integration loop is its inner
loop's overhead.

Two figures, for the seed's double pendulum (n = 2) and 20 RK4 steps, after one warm-up call of each:

- ``eager``: ``jl.simulate(L, q0, qdot0, dt=..., steps=...)`` called from Python, until its result is ready;
- ``compiled``: the same call inside one ``jax.jit`` (checks, route decision and tracing all done once).

The overhead is their difference (median, and 10th percentile, of ``--repeats`` calls); the target is at most
2 ms.

    python benchmarks/bench_eager.py [--repeats 200]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from helpers import double_pendulum  # noqa: E402

import jaxlagrange as jl  # noqa: E402

STEPS, DT = 20, 1e-3


def _times_ms(f, repeats: int) -> tuple[float, float]:
    """The median and the 10th percentile of ``repeats`` calls, in ms: on a shared machine the median moves with
    the other processes' bursts, the low percentile much less."""
    times = []
    for _ in range(repeats):
        tic = time.perf_counter()
        jax.block_until_ready(f())
        times.append(time.perf_counter() - tic)
    return 1e3 * statistics.median(times), 1e3 * statistics.quantiles(times, n=10)[0]


def measure(repeats: int = 200, controls: bool = False) -> dict[str, float]:
    q0, v0 = jnp.array([0.3, -0.2]), jnp.zeros(2)
    if controls:
        L = jl.System(double_pendulum, forces=lambda q, v, t, u: u)
        kw = dict(controls=jnp.zeros((STEPS, 2)))
    else:
        L, kw = double_pendulum, {}
    eager = lambda: jl.simulate(L, q0, v0, dt=DT, steps=STEPS, **kw).q  # noqa: E731
    compiled = jax.jit(lambda a, b: jl.simulate(L, a, b, dt=DT, steps=STEPS, **kw).q)
    for _ in range(3):  # the first calls compile (and fill the caches)
        jax.block_until_ready(eager())
        jax.block_until_ready(compiled(q0, v0))
    (e, e10), (c, c10) = _times_ms(eager, repeats), _times_ms(lambda: compiled(q0, v0), repeats)
    return {"eager_ms": e, "compiled_ms": c, "overhead_ms": e - c, "overhead_p10_ms": e10 - c10}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=200)
    args = p.parse_args()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    for controls in (False, True):
        r = measure(args.repeats, controls)
        what = "with controls=" if controls else "no input"
        print(
            f"eager simulate, double pendulum, {STEPS} RK4 steps, {what}: {r['eager_ms']:.2f} ms per call, compiled "
            f"{r['compiled_ms']:.2f} ms: overhead {r['overhead_ms']:.2f} ms (10th percentile "
            f"{r['overhead_p10_ms']:.2f} ms; target <= 2 ms; load {load:.1f})"
        )


if __name__ == "__main__":
    main()
