"""The Lagrangian Neural Network workload: the engine's accelerations against the LNN paper's formula.

An MLP Lagrangian ``L(q, q̇)`` (4 → 128 → 128 → 1, softplus, random init, float32), a batch of 4096 random states of
a 2-coordinate system. Two routes to ``q̈``:

- the engine, ``jl.accelerations(L, solver="pinv")`` (least squares, as the MLP's ``∂²L/∂q̇²`` is indefinite);
- the formula of Cranmer et al. (2020), eq. (5), written as they do, with ``jax.hessian`` and
  ``jnp.linalg.pinv``: ``q̈ = pinv(∇²_q̇ L) (∇_q L − ∇_q∇_q̇ L q̇)``.

Timed: the forward pass (accelerations of the batch) and one training step (optax Adam on the mean squared error
of the accelerations against a target). Medians of ``--repeat`` runs after compilation. Where this jaxlagrange
has no ``solver=`` option, the engine runs its default (Cholesky) solve on the structured model
``jl.neural.structured_lagrangian`` (always SPD) of the same widths, and the formula is timed on that model too.

    python benchmarks/bench_lnn.py [--batch 4096] [--repeat 5]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

import jaxlagrange as jl


def lnn_formula(L):
    """Cranmer et al. 2020, eq. (5), as written there: ``pinv(∇²_q̇ L) (∇_q L − ∇_q∇_q̇ L q̇)``."""

    def acc(q, v):
        H = jax.hessian(L, 1)(q, v, 0.0)
        mixed = jax.jacfwd(jax.grad(L, 1), 0)(q, v, 0.0)  # [i, j] = ∂²L/∂q̇_i∂q_j
        return jnp.linalg.pinv(H) @ (jax.grad(L, 0)(q, v, 0.0) - mixed @ v)

    return acc


def engine(L, solver):
    f = jl.accelerations(L) if solver is None else jl.accelerations(L, solver=solver)
    return lambda q, v: f(q, v, 0.0)


def median_ms(fn, *args, repeat: int) -> float:
    jax.block_until_ready(fn(*args))  # compile
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()

    n, dtype = 2, jnp.float32
    key_p, key_q, key_v, key_a = jax.random.split(jax.random.key(0), 4)
    q = jax.random.uniform(key_q, (args.batch, n), dtype, -np.pi, np.pi)
    v = jax.random.normal(key_v, (args.batch, n), dtype)
    target = jax.random.normal(key_a, (args.batch, n), dtype)

    try:
        params = jl.neural.init_mlp_lagrangian(key_p, n, (128, 128), dtype=dtype)
        make = jl.neural.mlp_lagrangian
        jl.accelerations(make(params), solver="pinv")
        solver, model = "pinv", "MLP Lagrangian 4→128→128→1, engine solver='pinv'"
    except TypeError:  # no solver= option in this jaxlagrange: the always-SPD structured model instead
        params = jl.neural.init_structured(key_p, n, (128, 128), dtype=dtype)
        make = jl.neural.structured_lagrangian
        solver, model = None, "structured Lagrangian (M = CCᵀ + εI), 2→128→128→(3, 1), engine default solve"

    opt = optax.adam(1e-3)
    print(f"{model}; batch {args.batch}, float32, {jax.devices()[0].platform}")
    rows = {}
    for name, route in (("engine", lambda L: engine(L, solver)), ("LNN formula", lnn_formula)):

        @jax.jit
        def forward(p, q, v, route=route):
            return jax.vmap(route(make(p)))(q, v)

        @jax.jit
        def train_step(p, state, q, v, route=route):
            def loss(p):
                return jnp.mean((jax.vmap(route(make(p)))(q, v) - target) ** 2)

            value, g = jax.value_and_grad(loss)(p)
            updates, state = opt.update(g, state, p)
            return optax.apply_updates(p, updates), state, value

        acc = forward(params, q, v)
        state = opt.init(params)
        _, _, value = train_step(params, state, q, v)
        rows[name] = (
            median_ms(forward, params, q, v, repeat=args.repeat),
            median_ms(train_step, params, state, q, v, repeat=args.repeat),
            bool(jnp.all(jnp.isfinite(acc))) and bool(jnp.isfinite(value)),
            acc,
        )
    for name, (fwd, step, finite, _) in rows.items():
        print(f"{name:<12} accelerations {fwd:8.1f} ms   train step {step:8.1f} ms   finite: {finite}")
    (fe, se, _, ae), (ff, sf, _, af) = rows["engine"], rows["LNN formula"]
    print(f"ratio (formula / engine): accelerations {ff / fe:.2f}×, train step {sf / se:.2f}×")
    scale = float(jnp.max(jnp.abs(af)))
    print(f"max |engine − formula| / max |formula| = {float(jnp.max(jnp.abs(ae - af))) / scale:.2e}")


if __name__ == "__main__":
    main()
