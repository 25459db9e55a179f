"""A research user's fit: a chirp-driven cart-pole from positions only, Levenberg–Marquardt (the default) against
L-BFGS at 50, 200 and 1000 shooting windows, and the default over 5 noise seeds.

System: cart mass M on a rail with viscous friction b, pole of point mass m at length l (angle θ from hanging
down), driven by a known chirp force F(t) on the cart:

    L = ½ (M + m) ẋ² + m l cos θ ẋ θ̇ + ½ m l² θ̇² + m g l cos θ,    Q = (F(t) − b ẋ, 0).

Data: SciPy ``solve_ivp`` (DOP853, tolerances 1e-12) of the hand-derived equations of motion
``[[M+m, m l cos θ], [m l cos θ, m l²]] (ẍ, θ̈) = (F − b ẋ + m l sin θ θ̇², −m g l sin θ)``, positions x and θ
sampled at 50 Hz with Gaussian noise σ = 2e-4 (m, rad: an encoder's resolution). The fit: ``jl.fit(model,
params0, observed, dt=0.005, window=10, positive=True, weights=(1/σ², 0))``, from params0 30–50 % off.

    python benchmarks/bench_fit_cartpole.py [--windows 50 200 1000] [--seeds 5]
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial
from scipy.integrate import solve_ivp

import jaxlagrange as jl

TRUE = {"M": 1.0, "m": 0.3, "l": 0.5, "b": 0.4}
START = {"M": 1.3, "m": 0.2, "l": 0.65, "b": 0.2}
G, SIGMA, DT_OBS, WINDOW = 9.81, 2e-4, 0.02, 10
# the chirp repeats every PERIOD s, sweeping F0 → F1 Hz; its phase at PERIOD is (F0 + F1)·PERIOD/2 = 11 cycles,
# so the force is smooth across repeats
AMPLITUDE, F0, F1, PERIOD = 2.0, 0.2, 2.0, 10.0


def chirp(t, xp=np):
    tau = xp.mod(t, PERIOD)
    return AMPLITUDE * xp.sin(2 * np.pi * (F0 * tau + 0.5 * (F1 - F0) * tau**2 / PERIOD))


def cart_pole(p, q, v, t):
    x, th = q
    xd, thd = v
    M, m, l = p["M"], p["m"], p["l"]
    return 0.5 * (M + m) * xd**2 + m * l * jnp.cos(th) * xd * thd + 0.5 * m * l**2 * thd**2 + m * G * l * jnp.cos(th)


def drive(p, force, q, v, t):
    return jnp.stack([force(t) - p["b"] * v[0], jnp.zeros_like(v[1])])


def model(p, force=lambda t: chirp(t, jnp)):
    return jl.System(Partial(cart_pole, p), forces=Partial(drive, p, force))


def rhs(p, force):
    M, m, l, b = (p[k] for k in ("M", "m", "l", "b"))

    def f(t, y):
        x, th, xd, thd = y
        A = np.array([[M + m, m * l * np.cos(th)], [m * l * np.cos(th), m * l**2]])
        r = np.array([force(t) - b * xd + m * l * np.sin(th) * thd**2, -m * G * l * np.sin(th)])
        return [xd, thd, *np.linalg.solve(A, r)]

    return f


def measure(n_windows, seed, force=chirp, y0=(0.0, 0.0, 0.0, 0.0), sigma=SIGMA):
    """Positions at 50 Hz over ``n_windows`` windows of 10 intervals, with noise ``σ``."""
    t = np.arange(n_windows * WINDOW + 1) * DT_OBS
    sol = solve_ivp(rhs(TRUE, force), (0, t[-1]), y0, t_eval=t, method="DOP853", rtol=1e-12, atol=1e-12)
    q = sol.y[:2].T + sigma * np.random.default_rng(seed).standard_normal((t.size, 2))
    return jl.Trajectory(jnp.asarray(t), jnp.asarray(q), None)


def run(obs, optimizer=None, steps=200, fit_model=model):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = jl.fit(
            fit_model, START, obs, dt=0.005, window=WINDOW, positive=True, weights=(1 / SIGMA**2, 0.0),
            optimizer=optimizer, steps=steps,
        )  # fmt: skip
    return res, [str(w.message) for w in caught]


def worst(res):
    """The largest |error| in standard errors and in percent over the four parameters."""
    z = max(abs(float(res.params[k]) - TRUE[k]) / float(res.stderr[k]) for k in TRUE)
    rel = max(abs(float(res.params[k]) / TRUE[k] - 1) for k in TRUE)
    return z, rel


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, nargs="+", default=[50, 200, 1000])
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    print(f"load {os.getloadavg()[0]:.2f}; cart-pole, positions only, σ = {SIGMA:g}, 50 Hz, windows of {WINDOW}")
    print(f"{'windows':>7} {'optimizer':>19} {'steps':>5} {'time s':>7} {'loss':>9} {'max |z|':>8} {'max rel':>8} conv")
    for W in args.windows:
        obs = measure(W, seed=0)
        for opt in (None, "lbfgs"):
            tic = time.perf_counter()
            res, _ = run(obs, opt)
            wall = time.perf_counter() - tic
            z, rel = worst(res)
            print(
                f"{W:>7} {res.optimizer:>19} {res.steps:>5} {wall:>7.1f} {res.loss:>9.4g} {z:>8.2f} {rel:>8.2%}"
                f" {res.converged}",
                flush=True,
            )
    print(f"\nthe default (Levenberg–Marquardt) over {args.seeds} noise seeds, 50 windows:")
    print(f"{'seed':>4} " + " ".join(f"{k + ' (z, %)':>16}" for k in TRUE) + "  conv  steps  time s")
    for seed in range(args.seeds):
        tic = time.perf_counter()
        res, _ = run(measure(50, seed=100 + seed))
        wall = time.perf_counter() - tic
        cells = []
        for k in TRUE:
            z = (float(res.params[k]) - TRUE[k]) / float(res.stderr[k])
            cells.append(f"{z:>+7.2f} {float(res.params[k]) / TRUE[k] - 1:>+8.2%}")
        tail = f"  {res.converged!s:>4}  {res.steps:>5}  {wall:6.1f}"
        print(f"{seed:>4} " + " ".join(f"{c:>16}" for c in cells) + tail)


if __name__ == "__main__":
    main()
