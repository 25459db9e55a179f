"""Coverage of ``jl.fit``'s standard errors over many noise seeds: a statistical study, too long for the test suite
(``tests/test_fit.py::test_stderr_coverage_over_noise_seeds`` keeps a smaller one of the same property).

``P`` damped oscillators ``q̈ = −k q − c q̇``, each with its own ``(k, c)`` and its own noise (σ = 0.01 on q and q̇),
are fitted together as one ``P``-coordinate system: the Jacobian is block diagonal, so each block is the fit of one
noise seed (with σ² pooled), and one compiled fit stands for ``P``. Data: SciPy DOP853 at rtol 1e-12. If the
Gauss–Newton covariance ``σ²(JᵀJ)⁻¹`` is right, ``z = (fitted − true) / stderr`` is standard normal: about 68% of
``|z|`` below 1 and 99.7% below 3.

    python benchmarks/bench_stderr_coverage.py            # P = 100 (what the suite ran before it moved here)
    python benchmarks/bench_stderr_coverage.py --seeds 400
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


def coverage(P: int, sigma: float = 0.01, seed: int = 11, samples: int = 31):
    """Fit ``P`` noisy damped oscillators at once; returns ``(result, z_k, z_c)``."""
    rng = np.random.default_rng(seed)
    k_true, c_true = rng.uniform(1.5, 2.5, P), rng.uniform(0.2, 0.4, P)
    t = np.arange(samples) * 0.1
    sol = solve_ivp(
        lambda t, y: np.concatenate([y[P:], -k_true * y[:P] - c_true * y[P:]]),
        (0.0, t[-1]),
        np.concatenate([np.ones(P), np.zeros(P)]),
        t_eval=t,
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
    )
    y = sol.y.T + sigma * rng.standard_normal(sol.y.T.shape)
    y[0] = sol.y.T[0]  # released from rest at a known displacement
    obs = jl.Trajectory(jnp.asarray(t), jnp.asarray(y[:, :P]), jnp.asarray(y[:, P:]))

    def lagrangian(p, q, v, t):
        return 0.5 * jnp.sum(v**2) - 0.5 * jnp.sum(p["k"] * q**2)

    def damping(p, q, v, t):
        return -p["c"] * v

    def model(p):
        return jl.System(Partial(lagrangian, p), forces=Partial(damping, p))

    p0 = {"k": jnp.full(P, 2.0), "c": jnp.full(P, 0.3)}
    res = jl.fit(model, p0, obs, dt=0.1, window=None, optimizer="levenberg_marquardt", steps=30)
    z_k = (np.asarray(res.params["k"]) - k_true) / res.stderr["k"]
    z_c = (np.asarray(res.params["c"]) - c_true) / res.stderr["c"]
    return res, z_k, z_c


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=100, help="number of noise seeds P (default 100)")
    args = parser.parse_args()
    start = time.perf_counter()
    res, z_k, z_c = coverage(args.seeds)
    wall = time.perf_counter() - start
    print(f"{args.seeds} noise seeds, one fit of {2 * args.seeds} parameters: converged {res.converged}, {wall:.1f} s")
    print("| parameter | |z| < 1 (nominal 68.3%) | |z| < 2 (95.4%) | |z| < 3 (99.7%) |")
    print("|---|---|---|---|")
    for name, z in (("k", z_k), ("c", z_c), ("both", np.concatenate([z_k, z_c]))):
        cells = " | ".join(f"{100 * np.mean(np.abs(z) < s):.1f}%" for s in (1, 2, 3))
        print(f"| {name} | {cells} |")


if __name__ == "__main__":
    main()
