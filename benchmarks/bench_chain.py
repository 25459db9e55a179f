"""Many coordinates: the N-link chain by angles, ``jl.simulate`` against naive autodiff and a closed form.

For each ``N`` in ``4 8 16 32 64`` (or those on the command line), in one process, on
``systems.catalog()["chain"](N=N)`` (unit masses and rods), batch 256, classical RK4, final state only:

- ``engine``: ``jl.simulate(system, q0, q̇0, dt=…, steps=…, save_every=steps)``;
- ``naive``: ``jax.hessian`` of ``L`` in ``q̇`` for ``M``, ``jax.grad``/``jax.jacfwd`` for ``f``, then
  ``jnp.linalg.solve`` (LAPACK), in the same RK4 ``lax.scan``;
- ``closed``: hand-written ``M_ij = (N − max(i, j)) cos(θᵢ − θⱼ)`` and
  ``f_i = −Σ_j (N − max(i, j)) sin(θᵢ − θⱼ) θ̇ⱼ² − g (N − i) sin θᵢ`` (0-based ``i, j``), then ``jnp.linalg.solve``.

``compile`` is the first call minus a later call (tracing, compiling and the engine's input checks), wall-clock
and, in brackets, this process's CPU time, which the other processes on the machine barely change; ``per step`` is
the best of a few later calls divided by the steps. The engine's accelerations are checked against the closed form
to 1e-10 first. Ratios are against ``naive``, measured side by side in one process: the machine (2 cores) is shared
with other engineers, so absolute times are noisy and the ratios are the figures to read.

The LAPACK solve inside ``vmap`` + ``lax.scan`` deadlocks XLA:CPU on 2 cores (``/work/shared/notes-jax-cpu.md``),
so this script sets ``--xla_cpu_enable_concurrency_optimized_scheduler=false`` before importing JAX: the naive and
closed-form routes need it, the engine does not (its solve is plain ``jnp``).

Run: ``python benchmarks/bench_chain.py [N ...]``.
"""

import os

os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + " --xla_cpu_enable_concurrency_optimized_scheduler=false"
).strip()

import sys  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import routes  # noqa: E402  (benchmarks/ is this script's folder, first on sys.path)

import jaxlagrange as jl  # noqa: E402
from jaxlagrange import systems  # noqa: E402

BATCH = 256
DT = 1e-3
G = 9.81
# enough steps that the run, not the call overhead (about a millisecond), is measured: at N = 64 one step of the
# batch takes tens of milliseconds, so fewer steps there
STEPS = {4: 400, 8: 400, 16: 200, 32: 200, 64: 50}
REPEATS = 3


def closed_form_terms(q, v):
    """``(M, f)`` of the unit chain: ``M_ij = c_ij cos(θᵢ − θⱼ)``, ``f_i = −Σ_j c_ij sin(θᵢ − θⱼ) θ̇ⱼ² − g cᵢ sin θᵢ``
    with ``c_ij = N − max(i, j)``, ``cᵢ = N − i`` (0-based); ``cos``/``sin`` of the differences from those of the
    angles (``n`` transcendentals, not ``n²``)."""
    n = q.shape[-1]
    idx = jnp.arange(n)
    c = (n - jnp.maximum(idx[:, None], idx[None, :])).astype(q.dtype)
    s, co = jnp.sin(q), jnp.cos(q)
    C = co[:, None] * co[None, :] + s[:, None] * s[None, :]  # cos(θᵢ − θⱼ)
    S = s[:, None] * co[None, :] - co[:, None] * s[None, :]  # sin(θᵢ − θⱼ)
    M = c * C
    f = -(c * S) @ (v * v) - G * (n - idx).astype(q.dtype) * s
    return M, f


def closed_form_accelerations(q, v, t):
    M, f = closed_form_terms(q, v)
    return jnp.linalg.solve(M, f)


def naive_accelerations(L):
    def a(q, v, t):
        M = jax.hessian(L, argnums=1)(q, v, t)
        Mq = jax.jacfwd(jax.grad(L, argnums=1), argnums=0)(q, v, t)
        f = jax.grad(L, argnums=0)(q, v, t) - Mq @ v
        return jnp.linalg.solve(M, f)

    return a


def rk4_run(eom, steps):
    """Classical RK4 (as ``jl.RK4``) in ``lax.scan`` over the steps, vmapped over the batch, final state only: the
    hand-written route of ``routes.py``."""
    return routes.hand_route(eom, DT, steps)


def timed(call):
    """``(compile, compile_cpu, best)``: the first call's time beyond a later call's, in wall-clock and in this
    process's CPU time (which other processes on the machine barely change), and the best of ``REPEATS`` later
    calls (wall-clock)."""
    t0, c0 = time.perf_counter(), time.process_time()
    jax.block_until_ready(call())
    first, first_cpu = time.perf_counter() - t0, time.process_time() - c0
    best = best_cpu = np.inf
    for _ in range(REPEATS):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(call())
        best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
    return first - best, first_cpu - best_cpu, best


def bench(N: int) -> dict:
    system = systems.catalog()["chain"](N=N)
    L = system.lagrangian
    steps = STEPS[N]
    rng = np.random.default_rng(N)
    q0 = jnp.asarray(rng.uniform(-0.5, 0.5, (BATCH, N)) + np.asarray(system.q0))
    v0 = jnp.asarray(rng.uniform(-0.5, 0.5, (BATCH, N)))

    # the engine's accelerations against the closed form (the same physics, derived by hand)
    a_eng = jax.jit(jax.vmap(lambda q, v: jl.accelerations(system)(q, v, 0.0)))(q0[:16], v0[:16])
    a_ref = jax.vmap(lambda q, v: closed_form_accelerations(q, v, 0.0))(q0[:16], v0[:16])
    err = float(jnp.max(jnp.abs(a_eng - a_ref)))
    assert err <= 1e-10, f"N = {N}: engine and closed form differ by {err:.1e}"

    out = {"N": N, "steps": steps, "err": err}

    def engine():
        return jl.simulate(system, q0, v0, dt=DT, steps=steps, save_every=steps).q[:, -1]

    routes = {"engine": engine}
    for name, eom in (("naive", naive_accelerations(L)), ("closed", closed_form_accelerations)):
        run = rk4_run(eom, steps)
        routes[name] = lambda run=run: run(q0, v0)[0]
    finals = {}
    for name, call in routes.items():
        compile_wall, compile_cpu, best = timed(call)
        out[name] = (compile_wall, compile_cpu, best / steps)
        finals[name] = np.asarray(call()).reshape(BATCH, N)
    # the three routes integrate the same motion: final angles agree far below the RK4 error
    out["spread"] = max(float(np.max(np.abs(finals[k] - finals["closed"]))) for k in ("engine", "naive"))
    return out


def main(Ns):
    print(f"N-link chain, batch {BATCH}, RK4 dt = {DT}, float64, final state only; jax {jax.__version__}")
    print("machine shared with other engineers (2 cores): read the ratios, measured in one process")
    head = (
        f"{'N':>3} {'steps':>5} | {'compile s (cpu s): engine':>25} {'naive':>13} {'closed':>13} | "
        f"{'ms/step: engine':>15} {'naive':>7} {'closed':>7} | {'engine/naive':>12} {'closed/naive':>12} | "
        f"{'|a−a_closed|':>12} {'|Δq final|':>10}"
    )
    print(head)
    print("-" * len(head))
    for N in Ns:
        r = bench(N)
        (ce, pe, se), (cn, pn, sn), (cc, pc, sc) = r["engine"], r["naive"], r["closed"]
        print(
            f"{N:>3} {r['steps']:>5} | {f'{ce:.2f} ({pe:.2f})':>25} {f'{cn:.2f} ({pn:.2f})':>13} "
            f"{f'{cc:.2f} ({pc:.2f})':>13} | "
            f"{1e3 * se:>15.3f} {1e3 * sn:>7.3f} {1e3 * sc:>7.3f} | {se / sn:>12.2f} {sc / sn:>12.2f} | "
            f"{r['err']:>12.1e} {r['spread']:>10.1e}",
            flush=True,
        )


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [4, 8, 16, 32, 64])
