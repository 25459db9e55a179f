"""Cost and accuracy of the higher-order variational integrators: ``jl.Variational(order=2 | 4 | 6)`` and ``jl.RK4()``
on the double pendulum by angles (unit masses and rods, ``g = 9.81``), float64.

1. Cost per step: batch 1024, 500 steps, final state only, compilation excluded (each route is called once before it
   is timed), routes alternated in one process, median over repeats; ratio to ``order=2`` per round.
2. Error after ``T = 1`` against SciPy DOP853 (``rtol = atol = 1e-13``) at several ``dt``, the max over 16
   trajectories of ``|q − q_ref|`` and ``|q̇ − q̇_ref|``, and the cost of reaching ``T = 1`` (steps × the measured
   cost per trajectory-step). From these, the cost at which each method reaches an error of ``1e-8`` (log-log
   interpolation between the bracketing ``dt``) and which method gets there cheapest. Every point counts, whatever
   its ``ok`` flag: the error is measured. (On jaxlagrange at 3c9bfb0 the flag of ``order=4 | 6`` is also raised on
   converged steps: the Newton test's scale ``|q| + h|q̇|`` turns negative on the backward substep, ``h < 0``.)

    python benchmarks/bench_variational.py            # 5 to 10 minutes on 2 shared cores
    python benchmarks/bench_variational.py --quick    # batch 256, 200 steps, fewer dt: about 2 minutes

The machine these figures come from is shared: absolute times move by tens of percent between runs, the ratios
measured side by side in one process by a few percent.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import routes as R
from run import machine, side_by_side

import jaxlagrange as jl

METHODS = {
    "Variational(order=2)": jl.Variational(order=2),
    "Variational(order=4)": jl.Variational(order=4),
    "Variational(order=6)": jl.Variational(order=6),
    "RK4()": jl.RK4(),
}
TARGET = 1e-8


def final_state(method, dt: float, steps: int):
    """``(q0, v0) -> (q, v, ok)`` after ``steps`` steps: the engine's own loop, value checks off (a fixed cost per
    call, not per step)."""

    def run(q0, v0):
        tr = jl.simulate(
            R.double_pendulum_lagrangian, q0, v0, dt=dt, steps=steps, save_every=steps, method=method, check=False
        )
        return tr.q[:, -1], tr.qdot[:, -1], tr.ok

    return run


def cost_per_step(batch: int, steps: int, repeats: int) -> dict:
    """Median seconds per batch step of each method, and the per-round ratio to the first (order 2)."""
    q0, v0 = (jnp.asarray(x) for x in R.double_pendulum_state(batch))
    fns = {name: final_state(m, 1e-3, steps) for name, m in METHODS.items()}
    res = side_by_side(fns, (q0, v0), repeats)
    return {name: {"step": r["time"] / steps, "ratio": r["ratio"]} for name, r in res.items()}


def errors(step_counts: list[int], batch: int = 16, T: float = 1.0) -> tuple[dict, list[float]]:
    """``{name: [(dt, error, all ok)]}`` after ``T`` against DOP853, for ``dt = T / steps``."""
    q0, v0 = R.double_pendulum_state(batch, seed=1)
    q_ref, v_ref = R.scipy_double_pendulum(q0, v0, T, rtol=1e-13, atol=1e-13, method="DOP853")
    out = {}
    for name, method in METHODS.items():
        rows = []
        for n in step_counts:
            q, v, ok = final_state(method, T / n, n)(jnp.asarray(q0), jnp.asarray(v0))
            err = max(np.abs(np.asarray(q) - q_ref).max(), np.abs(np.asarray(v) - v_ref).max())
            rows.append((T / n, float(err), bool(np.all(ok))))
        out[name] = rows
    return out, [T / n for n in step_counts]


def fitted_order(rows) -> float:
    """Slope of log error against log dt over the errors between 1e-10 and 1e-3: above the round-off floor, which
    the 9 substeps of order 6 reach near 1e-11, and below the pre-asymptotic range."""
    pts = [(math.log(dt), math.log(err)) for dt, err, _ in rows if 1e-10 < err < 1e-3]
    return float(np.polyfit(*zip(*pts), 1)[0]) if len(pts) >= 2 else math.nan


def cost_to_reach(rows, per_traj_step: float, target: float, T: float = 1.0) -> tuple[float, bool]:
    """``(seconds per trajectory to reach T with an error of target, extrapolated)``: log-log interpolation between
    the first ``dt`` (from the largest down) whose error is at or below ``target`` and the one before it; beyond
    the smallest ``dt``, extrapolated from it with the fitted order. The error is measured against the reference,
    so a point counts whatever its ``ok`` flag says."""
    pts = [(T / dt * per_traj_step, err) for dt, err, _ in rows if np.isfinite(err) and err > 0]
    if pts and pts[0][1] <= target:
        return pts[0][0], False
    for (c0, e0), (c1, e1) in zip(pts, pts[1:]):
        if e0 > target >= e1:
            s = math.log(target / e0) / math.log(e1 / e0)
            return math.exp(math.log(c0) + s * math.log(c1 / c0)), False
    p = fitted_order(rows)
    if not pts or not math.isfinite(p):
        return math.nan, True
    c, e = pts[-1]
    return c * (e / target) ** (1.0 / p), True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="batch 256, 200 steps, fewer dt")
    ap.add_argument("--repeats", type=int, default=7)
    opts = ap.parse_args()
    batch, steps = (256, 200) if opts.quick else (1024, 500)
    counts = [10, 20, 40, 80, 160, 320] if opts.quick else [10, 20, 40, 80, 160, 320, 640, 1280, 2560, 5120]

    print(f"machine (shared with other jobs): {machine()}")
    print(f"{len(jax.local_devices())} device(s), float64, double pendulum by angles\n")

    cost = cost_per_step(batch, steps, opts.repeats)
    print(f"cost per step: batch {batch}, {steps} steps, final state only, compile excluded, median of {opts.repeats}")
    print(f"{'method':<22} {'µs / batch step':>16} {'ns / traj-step':>15} {'× order 2':>10}")
    for name, c in cost.items():
        print(f"{name:<22} {c['step'] * 1e6:16.1f} {c['step'] / batch * 1e9:15.1f} {c['ratio']:10.2f}")

    errs, dts = errors(counts)
    print("\nmax error after T = 1 against SciPy DOP853 (rtol = atol = 1e-13), 16 trajectories")
    print("('!': some trajectory has ok = False; for order 4 and 6 it can be spurious, see the docstring)")
    print(f"{'dt':>10} " + " ".join(f"{name:>22}" for name in METHODS))
    for i, dt in enumerate(dts):
        cells = []
        for name in METHODS:
            _, err, ok = errs[name][i]
            cells.append(f"{err:21.2e}{' ' if ok else '!'}")
        print(f"{dt:10.3g} " + " ".join(cells))
    print("\nfitted order (slope of log error against log dt, errors between 1e-10 and 1e-3):")
    for name in METHODS:
        print(f"  {name:<22} {fitted_order(errs[name]):5.2f}")

    print(f"\ncost to reach T = 1 with max error {TARGET:g} (per trajectory, from the measured cost per step):")
    reach = {}
    for name in METHODS:
        c, extrapolated = cost_to_reach(errs[name], cost[name]["step"] / batch, TARGET)
        reach[name] = c
        steps_needed = c / (cost[name]["step"] / batch)
        note = ", extrapolated beyond the smallest dt" if extrapolated else ""
        print(f"  {name:<22} {c * 1e6:9.1f} µs  (about {steps_needed:,.0f} steps{note})")
    finite = {k: v for k, v in reach.items() if math.isfinite(v)}
    if finite:
        best = min(finite, key=finite.get)
        print(f"cheapest to {TARGET:g}: {best}")


if __name__ == "__main__":
    main()
