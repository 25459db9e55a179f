"""Parameter recovery by ``jl.fit`` for the two double-pendulum targets, on data made independently.

Data: SciPy ``solve_ivp`` (DOP853, tolerances 1e-12) of the hand-derived double-pendulum equations, sampled every
0.01 s, with Gaussian noise σ = 1e-3 on q and q̇. True m2 = 0.8, l2 = 1.3 (m1 = l1 = 1, g = 9.81 known); the
fit starts 25% off (m2 = 1.0, l2 = 0.975).

    python benchmarks/bench_fit.py
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial
from scipy.integrate import solve_ivp

import jaxlagrange as jl

TRUE = {"m1": 1.0, "m2": 0.8, "l1": 1.0, "l2": 1.3, "g": 9.81}
START = {"m2": 1.25 * TRUE["m2"], "l2": 0.75 * TRUE["l2"]}


def rhs(t, y):
    # M q̈ = r for the double pendulum by angles
    m1, m2, l1, l2, g = (TRUE[k] for k in ("m1", "m2", "l1", "l2", "g"))
    a, b, va, vb = y
    s, c = np.sin(a - b), np.cos(a - b)
    M = np.array([[(m1 + m2) * l1**2, m2 * l1 * l2 * c], [m2 * l1 * l2 * c, m2 * l2**2]])
    r = np.array(
        [-m2 * l1 * l2 * s * vb**2 - (m1 + m2) * g * l1 * np.sin(a), m2 * l1 * l2 * s * va**2 - m2 * g * l2 * np.sin(b)]
    )
    return [va, vb, *np.linalg.solve(M, r)]


def measure(y0, T, seed, sigma=1e-3, dt_obs=0.01):
    t = np.arange(round(T / dt_obs) + 1) * dt_obs
    sol = solve_ivp(rhs, (0, t[-1]), y0, t_eval=t, rtol=1e-12, atol=1e-12, method="DOP853")
    y = sol.y.T + sigma * np.random.default_rng(seed).standard_normal(sol.y.T.shape)
    return t, y[:, :2], y[:, 2:]


def lagrangian(p, q, v, t):
    m1, l1, g, m2, l2 = 1.0, 1.0, 9.81, p["m2"], p["l2"]
    return (
        0.5 * (m1 + m2) * l1**2 * v[0] ** 2
        + 0.5 * m2 * l2**2 * v[1] ** 2
        + m2 * l1 * l2 * jnp.cos(q[0] - q[1]) * v[0] * v[1]
        + (m1 + m2) * g * l1 * jnp.cos(q[0])
        + m2 * g * l2 * jnp.cos(q[1])
    )


def model(p):
    return Partial(lagrangian, p)


def report(name, res, wall):
    err = {k: float(res.params[k]) / TRUE[k] - 1 for k in ("m2", "l2")}
    print(
        f"{name:<44} m2 err {err['m2']:+.2e}  l2 err {err['l2']:+.2e}  loss {res.loss:.3e}  "
        f"steps {res.steps}  wall {wall:.1f} s"
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=50, help="L-BFGS steps")
    args = ap.parse_args()

    t, q, v = measure([1.2, -0.6, 0.0, 0.0], 3.0, seed=0)
    obs = jl.Trajectory(jnp.asarray(t), jnp.asarray(q), jnp.asarray(v))
    start = time.perf_counter()
    res = jl.fit(model, START, obs, dt=0.01, steps=args.steps, positive=True)
    report("3 s, 301 samples, q and q̇", res, time.perf_counter() - start)

    y0s = [[2.0, 2.5, 0.0, 0.0], [2.5, -1.0, 0.0, 1.0], [3.0, 0.5, -1.0, 0.0], [1.5, 3.0, 0.5, 0.5]]
    runs = [measure(y0, 10.0, seed=i + 1) for i, y0 in enumerate(y0s)]
    obs = jl.Trajectory(
        jnp.asarray(runs[0][0]),
        jnp.asarray(np.stack([r[1] for r in runs])),
        jnp.asarray(np.stack([r[2] for r in runs])),
    )
    start = time.perf_counter()
    res = jl.fit(model, START, obs, dt=0.01, steps=args.steps, positive=True)
    report("4 chaotic runs x 10 s (4 x 1001 samples)", res, time.perf_counter() - start)

    obs = jl.Trajectory(jnp.asarray(t), jnp.asarray(q), None)
    start = time.perf_counter()
    res = jl.fit(model, START, obs, dt=0.01, steps=2 * args.steps, window=30, positive=True)
    report("3 s, q only (window states fitted)", res, time.perf_counter() - start)

    start = time.perf_counter()
    res = jl.fit(
        model,
        START,
        jl.Trajectory(jnp.asarray(t), jnp.asarray(runs[0][1][:301]), jnp.asarray(runs[0][2][:301])),
        dt=0.01,
        steps=1000,
        optimizer="adam",
        positive=True,
    )
    report("3 s chaotic, Adam (1000 steps) for comparison", res, time.perf_counter() - start)


if __name__ == "__main__":
    main()
