"""The workload matrix: the engine's default route against every explicit option and hand-written JAX, per workload.

Rows: a system (double pendulum without forces, with a smooth torque ``A sin t``, with piecewise-constant inputs
looked up by ``t``; the projecting Cartesian pendulum; a chain of N = 8), a batch (1, 64, 4096) and a transform
(the forward run; ``jit(grad)`` with respect to the initial state, the inputs or a parameter of ``L``; ``jacfwd``
in two parameters of ``L``). Columns: run time and compile time of the default, of each explicit option
(``fast_math=True``/``False``, the scalar-entry or array route forced, ``checkpoint=True``/``False``) and of the
same equations hand-written in JAX as a user would (``lax.scan`` RK4 and ``jnp.linalg.solve``; batched rows use
an explicit 2×2 solve, because a LAPACK solve inside ``vmap`` + ``scan`` can deadlock XLA:CPU on 2 cores; the
batched chain sets ``--xla_cpu_enable_concurrency_optimized_scheduler=false`` for its hand-written column).

Every cell runs in a fresh process with a time limit, so each compile figure is a first compile and a hang shows
as a timeout. Compile time is the first call's CPU time less a steady call's (tracing, lowering and XLA's compile;
CPU seconds, because on a shared machine a single-threaded compile's wall time measures the load); run time is
the wall-clock median of steady calls.

    python benchmarks/workloads.py            # the matrix (under 10 minutes on 2 idle cores)
    python benchmarks/workloads.py --rows swing   # rows whose name contains "swing"
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))

# --- the matrix ---------------------------------------------------------------------------------------------------

# (row name, system, batch, steps, dt, mode)
ROWS = [
    # the swing-up: a loss of the final state, the torque looked up by t in 50 knots (a Partial)
    ("swing-up grad inputs", "inputs", 1, 300, 1e-2, "grad_u"),
    ("free fwd", "free", 1, 1000, 1e-3, "forward"),
    ("smooth fwd", "smooth", 1, 3000, 1e-3, "forward"),
    ("inputs fwd", "inputs", 1, 3000, 1e-3, "forward"),
    ("controls fwd", "controls", 1, 3000, 1e-3, "forward"),
    ("controls grad U", "controls", 1, 1000, 1e-3, "grad_u"),
    ("smooth grad q0", "smooth", 1, 1000, 1e-3, "grad_q0"),
    ("free grad p", "free", 1, 1000, 1e-3, "grad_p"),
    ("free jacfwd p", "free", 1, 1000, 1e-3, "jacfwd"),
    ("cartesian grad q0", "cartesian", 1, 1000, 1e-3, "grad_q0"),
    ("chain8 fwd", "chain8", 1, 1000, 1e-3, "forward"),
    ("chain8 grad q0", "chain8", 1, 1000, 1e-3, "grad_q0"),
    ("smooth fwd", "smooth", 64, 1000, 1e-3, "forward"),
    ("controls fwd", "controls", 64, 1000, 1e-3, "forward"),
    ("free grad p", "free", 64, 1000, 1e-3, "grad_p"),
    ("free jacfwd p", "free", 64, 1000, 1e-3, "jacfwd"),
    ("cartesian fwd", "cartesian", 64, 1000, 1e-3, "forward"),
    ("free fwd", "free", 4096, 1000, 1e-3, "forward"),
    ("free grad p", "free", 4096, 200, 1e-3, "grad_p"),
    ("cartesian fwd", "cartesian", 4096, 1000, 1e-3, "forward"),
]

# column name -> simulate options (``route`` is forced through ``_simulate._FORCED``)
OPTIONS = {
    "default": {},
    "fast_math=True": {"fast_math": True},
    "fast_math=False": {"fast_math": False},
    "entries": {"route": "entries"},
    "arrays": {"route": "arrays"},
    "checkpoint=True": {"checkpoint": True},
    "checkpoint=False": {"checkpoint": False},
}
TRIG = {"free", "smooth", "inputs", "controls", "chain8"}  # systems whose L calls sin/cos
KNOTS = 50
A = 0.5


def columns(system: str, mode: str) -> list[str]:
    """The options that change something for this row (fast_math only where L calls sin/cos, the routes only for
    small n, checkpointing only in reverse mode), then ``hand``."""
    cols = ["default"]
    if system in TRIG:
        cols += ["fast_math=True", "fast_math=False"]
    if system != "chain8":
        cols += ["entries", "arrays"]
    if mode.startswith("grad"):
        cols += ["checkpoint=True", "checkpoint=False"]
    return cols + ["hand"]


# --- one cell (in its own process) --------------------------------------------------------------------------------


def cell(system: str, batch: int, steps: int, dt: float, mode: str, column: str, repeats: int) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)  # as the README tells users (and run.py does)
    import jax.numpy as jnp
    import numpy as np
    from jax.tree_util import Partial

    sys.path.insert(0, HERE)
    import routes as R

    import jaxlagrange as jl
    from jaxlagrange import _simulate

    G = R.G
    T = steps * dt
    options = dict(OPTIONS.get(column, {}))
    if "route" in options:
        _simulate._FORCED["route"] = options.pop("route")
    decided = []
    try:  # the route the engine took (for the driver: an option that equals the default is not run again)
        from jaxlagrange import _route

        real_decide = _route.decide

        def spy(w, **kw):
            r = real_decide(w, **kw)
            decided.append(r.__dict__)
            return r

        _route.decide = spy
    except ImportError:  # an engine from before _route (--before)
        pass

    # --- the physics, as the engine sees it ---
    # every Lagrangian and force is one function for all calls, its parameters the data of a Partial: a new
    # function object per call would be a new static argument, and recompile every call
    def dp_Lp(p, q, qdot, t):
        return R.double_pendulum_lagrangian_p(p)(q, qdot, t)

    def dp_L(p):
        return Partial(dp_Lp, p)

    def cart_Lp(g, q, v, t):
        return 0.5 * (v[0] ** 2 + v[1] ** 2) - g * q[1]

    def chain_Lp(g, q, v, t):
        return chain_L(g, q, v)

    def knot_torque(u, q, qdot, t):
        i = jnp.clip(jnp.floor(t / T * KNOTS).astype(jnp.int32), 0, KNOTS - 1)
        return u[i]

    def held_torque(q, qdot, t, u):  # one function for every call: a new lambda would recompile each call
        return u

    def sine_torque(a, q, qdot, t):
        return jnp.stack([a * jnp.sin(t), jnp.zeros_like(t)])

    def engine_final(p, u, q0, v0):
        kw = dict(dt=dt, steps=steps, save_every=steps, **options)
        if system == "cartesian":
            tr = jl.simulate(Partial(cart_Lp, p[0]), q0, v0, constraints=R.cartesian_pendulum_constraint, **kw)
        elif system == "chain8":
            tr = jl.simulate(Partial(chain_Lp, p[0]), q0, v0, **kw)
        else:
            if system == "controls":
                tr = jl.simulate(dp_L(p), q0, v0, forces=held_torque, controls=u, **kw)
            else:
                forces = {"free": None, "smooth": Partial(sine_torque, u), "inputs": Partial(knot_torque, u)}[system]
                tr = jl.simulate(dp_L(p), q0, v0, forces=forces, **kw)
        return tr.q[..., -1, :], tr.qdot[..., -1, :]

    def chain_L(g, q, qdot):
        y = -jnp.cumsum(jnp.cos(q))
        vx, vy = jnp.cumsum(jnp.cos(q) * qdot), jnp.cumsum(jnp.sin(q) * qdot)
        return jnp.sum(0.5 * (vx**2 + vy**2) - g * y)

    # --- the same equations hand-written, as a user would ---
    def solve2(M, f):
        if batch == 1 or system == "chain8":
            return jnp.linalg.solve(M, f)
        # explicit 2×2 solve: LAPACK inside vmap + scan can deadlock XLA:CPU on 2 cores
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
        return jnp.stack([M[1, 1] * f[0] - M[0, 1] * f[1], M[0, 0] * f[1] - M[1, 0] * f[0]]) / det

    def hand_eom(p, u, held=None):
        if system == "cartesian":
            g = p[0]

            def eom(q, v, t):
                k = v[0] ** 2 + v[1] ** 2 - g * q[1]
                return jnp.stack([-k * q[0], -k * q[1] - g])

            return eom
        if system == "chain8":
            def eom(q, v, t):
                L = lambda q, v: chain_L(p[0], q, v)  # noqa: E731
                M = jax.hessian(L, argnums=1)(q, v)
                f = jax.grad(L, argnums=0)(q, v) - jax.jacfwd(jax.grad(L, argnums=1), argnums=0)(q, v) @ v
                return solve2(M, f)

            return eom
        g, m2 = p[0], p[1]

        def eom(q, v, t):
            th1, th2, w1, w2 = q[0], q[1], v[0], v[1]
            c, s = jnp.cos(th1 - th2), jnp.sin(th1 - th2)
            M = jnp.array([[1 + m2, m2 * c], [m2 * c, m2]])
            f = jnp.stack([-m2 * s * w2**2 - (1 + m2) * g * jnp.sin(th1), m2 * s * w1**2 - m2 * g * jnp.sin(th2)])
            if system == "smooth":
                f = f + sine_torque(u, q, v, t)
            elif system == "inputs":
                f = f + knot_torque(u, q, v, t)
            elif system == "controls":
                f = f + held
            return solve2(M, f)

        return eom

    def hand_one(p, u, q, v):
        if system == "controls":  # the knot of step k held over the whole step, as controls= does
            per = steps // KNOTS

            def body(carry, k):
                eom = hand_eom(p, u, u[k // per])
                return R.rk4_scan(eom, *carry, jnp.asarray(dt, q.dtype), 1), None

            return jax.lax.scan(body, (q, v), jnp.arange(steps))[0]
        eom = hand_eom(p, u)
        project = R.cartesian_pendulum_project if system == "cartesian" else None
        return R.rk4_scan(eom, q, v, jnp.asarray(dt, q.dtype), steps, project)

    def hand_final(p, u, q0, v0):
        return jax.vmap(lambda q, v: hand_one(p, u, q, v))(q0, v0)

    final = hand_final if column == "hand" else engine_final

    # --- inputs ---
    rng = np.random.default_rng(0)
    if system == "cartesian":
        q0, v0 = R.cartesian_pendulum_state(batch)
        p = jnp.array([G])
    elif system == "chain8":
        q0, v0 = R.chain_state(8, batch)
        p = jnp.array([G])
    else:
        q0, v0 = R.double_pendulum_state(batch)
        p = jnp.array([G, 1.0])
    if system in ("inputs", "controls"):
        u = jnp.asarray(rng.normal(size=(KNOTS, 2)))
    else:
        u = jnp.asarray(A)
    q0, v0 = jnp.asarray(q0), jnp.asarray(v0)
    if mode == "grad_u" and system == "inputs" and batch == 1:
        q0, v0 = jnp.zeros_like(q0), jnp.zeros_like(v0)  # the swing-up: from rest, towards upright

    def loss_of(q, v):
        target = jnp.pi if system == "inputs" and mode == "grad_u" else 0.0
        return jnp.sum((q - target) ** 2) + 0.1 * jnp.sum(v**2)

    if mode == "forward":
        f = final if column != "hand" else jax.jit(final)
        args = (p, u, q0, v0)
    elif mode == "grad_q0":
        f = jax.jit(jax.value_and_grad(lambda q0, p, u, v0: loss_of(*final(p, u, q0, v0))))
        args = (q0, p, u, v0)
    elif mode == "grad_u":
        f = jax.jit(jax.value_and_grad(lambda u, p, q0, v0: loss_of(*final(p, u, q0, v0)) + 1e-3 * jnp.sum(u**2)))
        args = (u, p, q0, v0)
    elif mode == "grad_p":
        f = jax.jit(jax.value_and_grad(lambda p, u, q0, v0: loss_of(*final(p, u, q0, v0))))
        args = (p, u, q0, v0)
    elif mode == "jacfwd":
        f = jax.jit(jax.jacfwd(lambda p, u, q0, v0: jnp.concatenate(final(p, u, q0, v0), -1).sum(0)))
        args = (p, u, q0, v0)
    else:
        raise ValueError(mode)

    t, c = time.perf_counter(), time.process_time()
    out = jax.block_until_ready(f(*args))
    first, first_cpu = time.perf_counter() - t, time.process_time() - c
    times, cpus = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    run, run_cpu = float(np.median(times)), float(np.median(cpus))
    leaves = jax.tree_util.tree_leaves(out)
    value = float(sum(jnp.sum(jnp.asarray(x, jnp.float64)) for x in leaves))
    # compile in CPU seconds (what the first call spent beyond a steady one): on a shared machine the wall clock
    # of a single-threaded compile measures the load more than the compiler
    return {"run_ms": 1e3 * run, "run_cpu_ms": 1e3 * run_cpu, "compile_s": max(first_cpu - run_cpu, 0.0),
            "compile_wall_s": max(first - run, 0.0), "value": value,
            "route": decided[0] if decided else None}


# --- the driver ---------------------------------------------------------------------------------------------------


def same_as_default(column: str, d: dict | None) -> bool:
    """Whether forcing ``column`` would run the default's route again (``d``: the default's ``_route.Route``)."""
    if not d:
        return False
    blocks = d["block"] is not None or d["chunk"] is not None
    return {
        "fast_math=True": d["fast_math"],
        "fast_math=False": not d["fast_math"],
        "entries": d["route"] == "entries",
        "arrays": d["route"] == "arrays",
        "checkpoint=True": blocks,
        "checkpoint=False": not d["remat"],
    }.get(column, False)


def run_cell(row, column: str, timeout: float, before: str | None = None) -> dict:
    name, system, batch, steps, dt, mode = row
    repeats = 3 if batch >= 4096 else 7
    env = dict(os.environ)
    if before:  # an older engine's package folder, first on the path
        env["PYTHONPATH"] = before + os.pathsep + env.get("PYTHONPATH", "")
    if column == "hand" and system == "chain8" and batch > 1:
        env["XLA_FLAGS"] = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
    spec = json.dumps([system, batch, steps, dt, mode, column, repeats])
    try:
        p = subprocess.run(
            [sys.executable, __file__, "--cell", spec], capture_output=True, text=True, timeout=timeout, env=env
        )
    except subprocess.TimeoutExpired:
        return {"error": f"timeout {timeout:.0f} s"}
    if p.returncode != 0:
        return {"error": (p.stderr.strip().splitlines() or ["?"])[-1][:120]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def fmt(r: dict) -> str:
    if "error" in r:
        return "✘ " + r["error"]
    if r.get("same"):
        return "= default"
    return f"{r['run_ms']:.3g} ms / {r['compile_s']:.1f} s"


def verdict(results: dict) -> str:
    """Whether the default is within 10 % of the best engine option's run time and 0.5 s of its compile."""
    d = results.get("default", {})
    opts = [r for c, r in results.items() if c not in ("hand", "before") and "error" not in r and "same" not in r]
    if "error" in d or not opts:
        return "—"
    best_run = min(r["run_ms"] for r in opts)
    best_compile = min(r["compile_s"] for r in opts)
    ok_run = d["run_ms"] <= 1.1 * best_run
    ok_compile = d["compile_s"] <= best_compile + 0.5
    return ("✔" if ok_run and ok_compile else "✘") + (" run" if not ok_run else "") + (
        " compile" if not ok_compile else "")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cell")
    ap.add_argument("--rows", default="")
    ap.add_argument("--batch", type=int, default=None)
    ap.add_argument("--skip", type=int, default=0, help="leave out the first SKIP rows")
    ap.add_argument("--columns", default="", help="comma-separated subset of columns")
    ap.add_argument("--timeout", type=float, default=120)
    ap.add_argument("--json", default=None, help="also write the raw results here")
    ap.add_argument("--before", default=None, help="a folder holding an older jaxlagrange: its default as a column")
    args = ap.parse_args()
    if args.cell:
        print(json.dumps(cell(*json.loads(args.cell))))
        return
    start = time.time()
    rows = [r for r in ROWS[args.skip :] if args.rows in r[0] and (args.batch is None or r[2] == args.batch)]
    load = os.getloadavg()
    allcols = list(OPTIONS) + ["hand"] + (["before"] if args.before else [])
    want = set(args.columns.split(",")) if args.columns else None
    table, raw = [], []
    for row in rows:
        cols = [c for c in columns(row[1], row[5]) if want is None or c in want]
        res = {}
        for c in cols:
            if same_as_default(c, res.get("default", {}).get("route")):
                res[c] = {"same": True}
            else:
                res[c] = run_cell(row, c, args.timeout)
        if args.before:
            res["before"] = run_cell(row, "default", args.timeout, args.before)
        raw.append({"row": row, "results": res})
        cells = [fmt(res[c]) if c in res else "" for c in allcols]
        line = f"| {row[0]} | {row[2]} | {row[3]} | " + " | ".join(cells) + f" | {verdict(res)} |"
        print(line, flush=True)
        table.append(line)
    header = "| workload | batch | steps | " + " | ".join(allcols) + " | default in band |"
    sep = "|" + "---|" * (len(allcols) + 4)
    print()
    print(f"load average at start {load[0]:.1f}, at end {os.getloadavg()[0]:.1f}; {time.time() - start:.0f} s")
    print(header)
    print(sep)
    print("\n".join(table))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(raw, f, indent=1)


if __name__ == "__main__":
    main()
