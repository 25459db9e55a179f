"""The workload matrix: the engine's default route against every explicit option and hand-written JAX, per workload.

Rows: a system (double pendulum without forces, with a smooth torque ``A sin t``, with piecewise-constant inputs
looked up by ``t``; the projecting Cartesian pendulum; a chain of N = 8), a batch (1, 64, 4096) and a transform
(the forward run; ``jit(grad)`` with respect to the initial state, the inputs or a parameter of ``L``; ``jacfwd``
in two parameters of ``L``). Columns: run time and compile time of the default, of each explicit option
(``fast_math=True``/``False``, the scalar-entry or array route forced, ``checkpoint=True``/``False``) and of the
same equations hand-written in JAX as a user would (``lax.scan`` RK4 and ``jnp.linalg.solve``; batched rows use
an explicit 2×2 solve, because a LAPACK solve inside ``vmap`` + ``scan`` can deadlock XLA:CPU on 2 cores; the
batched chain sets ``--xla_cpu_enable_concurrency_optimized_scheduler=false`` for its hand-written column).

Each row runs in a fresh process, its cells one after another, each cell with functions of its own (Lagrangian,
forces, loss and loop defined anew), so no cell reuses another's traces or compiled programs. Before the first
cell the process runs a short ``simulate`` and ``jit(grad)`` of a quadratic Lagrangian of the row's shape
(``prime``), so the process's one-time costs (about 0.3 CPU-s: the first eager operations, the compiler's start-up)
fall on no cell; ``--fresh`` runs every cell in its own process unprimed instead, to compare. A cell that runs past
``--timeout`` shows as a timeout and the row goes on in a new process. Compile time is the first call's CPU time
less a steady call's (tracing, lowering and XLA's compile; CPU seconds, because on a shared machine a
single-threaded compile's wall time measures the load); run time is the fastest of the steady calls that fill
half a second (3 to 50 calls; the median is in ``--json``).

    python benchmarks/workloads.py            # the matrix (under 10 minutes on 2 idle cores)
    python benchmarks/workloads.py --rows swing   # rows whose name contains "swing"
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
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
# steady calls per cell (``_steady``)
MIN_CALLS, MAX_CALLS, STEADY_S = 3, 50, 0.5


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


# --- one cell (in its row's process) --------------------------------------------------------------------------------


_SPY: list = []  # the routes ``_route.decide`` returned in this process (the first one of a cell is its route)


def _setup():
    """Once per process: the configuration a user sets (x64, one CPU device per core), and a spy on the route."""
    import jax

    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)  # as the README tells users (and run.py does)
    sys.path.insert(0, HERE)
    try:  # the route the engine took (an option that takes the default's route is not run again)
        from jaxlagrange import _route

        real_decide = _route.decide

        def spy(w, **kw):
            r = real_decide(w, **kw)
            _SPY.append(r.__dict__)
            return r

        _route.decide = spy
    except ImportError:  # an engine from before _route (--before)
        pass


def _steady(f, args) -> dict:
    """Steady calls until they have taken ``STEADY_S`` (at least ``MIN_CALLS``, at most ``MAX_CALLS``): the
    fastest one's wall and CPU time, and the median wall time. The fastest call is the figure: on a shared machine
    a call that another process interrupts is slower by the interruption, so the median of a few milliseconds'
    calls measures the load (measured: the median of the same program moved 2-4× between cells at load 5)."""
    import jax
    import numpy as np

    times, cpus = [], []
    while len(times) < MAX_CALLS and (len(times) < MIN_CALLS or sum(times) < STEADY_S):
        t, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    best = int(np.argmin(times))
    return {"run": times[best], "run_cpu": cpus[best], "median": float(np.median(times)), "calls": len(times)}


def cell(system: str, batch: int, steps: int, dt: float, mode: str, column: str) -> dict:
    """One cell: every function it traces (Lagrangian, forces, loss, hand-written loop) is defined here, so a
    cell shares no traced or compiled function with the cells run before it in the same process."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import routes as R
    from jax.tree_util import Partial

    import jaxlagrange as jl
    from jaxlagrange import _simulate

    G = R.G
    T = steps * dt
    options = dict(OPTIONS.get(column, {}))
    forced = getattr(_simulate, "_FORCED", {})  # an engine from before the route table (--before) has none
    forced.clear()
    if "route" in options:
        forced["route"] = options.pop("route")
    del _SPY[:]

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
    decided = list(_SPY)
    steady = _steady(f, args)
    run, run_cpu = steady["run"], steady["run_cpu"]
    forced.clear()
    leaves = jax.tree_util.tree_leaves(out)
    value = float(sum(jnp.sum(jnp.asarray(x, jnp.float64)) for x in leaves))
    # compile in CPU seconds (what the first call spent beyond a steady one): on a shared machine the wall clock
    # of a single-threaded compile measures the load more than the compiler
    return {"run_ms": 1e3 * run, "run_cpu_ms": 1e3 * run_cpu, "median_ms": 1e3 * steady["median"],
            "calls": steady["calls"], "compile_s": max(first_cpu - run_cpu, 0.0),
            "compile_wall_s": max(first - run, 0.0), "value": value,
            "route": decided[0] if decided else None}


def prime(system: str, batch: int):
    """Pay the costs a process pays once, before any cell: a short eager ``simulate`` and a ``jit(grad)`` of a
    Lagrangian of the row's shape with no ``sin``/``cos`` (its own functions: no cell reuses them), so that each
    cell's compile figure is its own (a first cell would otherwise carry the first eager operations and the
    compiler's start-up; measured in RESULTS.md)."""
    import jax
    import jax.numpy as jnp

    import jaxlagrange as jl

    n = 8 if system == "chain8" else 2
    q0 = jnp.full((batch, n) if batch > 1 else (n,), 0.1)

    def L(q, v, t):
        return 0.5 * jnp.sum(v**2) - 0.5 * jnp.sum(q**2)

    def final(q0):
        tr = jl.simulate(L, q0, jnp.zeros_like(q0), dt=1e-2, steps=4, save_every=4)
        return jnp.sum(tr.q[..., -1, :] ** 2)

    jax.block_until_ready(final(q0))
    jax.block_until_ready(jax.jit(jax.grad(final))(q0))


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


def row_process(system: str, batch: int, steps: int, dt: float, mode: str, cols: list, default_route, primed):
    """The cells of one row, in this process, one JSON line each as it finishes (``"same"``: the column takes
    the default's route, not run again)."""
    _setup()
    if primed:
        prime(system, batch)
    for column in cols:
        if same_as_default(column, default_route):
            r = {"same": True}
        else:
            try:
                r = cell(system, batch, steps, dt, mode, column)
            except Exception as e:  # noqa: BLE001 - the table shows the failure, the other cells still run
                r = {"error": f"{type(e).__name__}: {e}".splitlines()[0][:120]}
        if column == "default" and "route" in r:
            default_route = r["route"]
        print(json.dumps({"column": column, **r}), flush=True)


def xla_flags(row, column: str) -> str | None:
    """The ``XLA_FLAGS`` a cell needs (set before JAX starts, so such a cell runs in its own process)."""
    _, system, batch, *_ = row
    if column == "hand" and system == "chain8" and batch > 1:  # LAPACK in vmap + scan: the deadlock, on 2 cores
        return "--xla_cpu_enable_concurrency_optimized_scheduler=false"
    return None


def _pump(stream, lines: queue.Queue):
    """Every line of ``stream`` into ``lines``, then ``None``."""
    for line in stream:
        lines.put(line)
    lines.put(None)


def run_row(row, cols: list, timeout: float, fresh: bool = False, before: str | None = None,
            default_route=None) -> dict:
    """The cells of ``row`` for ``cols``: in one fresh process (``fresh``: one process per cell), each cell given
    ``timeout`` seconds (a cell that runs past it is reported as a timeout and the rest run in a new process)."""
    alone = [c for c in cols if fresh or xla_flags(row, c)]
    if len(cols) > 1 and alone:
        first = [c for c in cols if c not in alone] or alone[:1]
        out = run_row(row, first, timeout, fresh, before, default_route)
        route = out.get("default", {}).get("route", default_route)
        for c in cols:
            if c not in out:
                out.update(run_row(row, [c], timeout, fresh, before, route))
        return out
    _, system, batch, steps, dt, mode = row
    env = dict(os.environ)
    if before:  # an older engine's package folder, first on the path
        env["PYTHONPATH"] = before + os.pathsep + env.get("PYTHONPATH", "")
    if xla_flags(row, cols[0]):
        env["XLA_FLAGS"] = xla_flags(row, cols[0])
    results, todo = {}, list(cols)
    while todo:
        spec = json.dumps([system, batch, steps, dt, mode, todo, default_route, not fresh])
        t0 = time.time()
        with tempfile.TemporaryFile("w+") as err:
            p = subprocess.Popen([sys.executable, __file__, "--row-process", spec], stdout=subprocess.PIPE,
                                 stderr=err, text=True, env=env)
            lines: queue.Queue = queue.Queue()
            threading.Thread(target=_pump, args=(p.stdout, lines), daemon=True).start()
            while todo:
                try:
                    line = lines.get(timeout=timeout)
                except queue.Empty:
                    p.kill()
                    results[todo.pop(0)] = {"error": f"timeout {timeout:.0f} s"}
                    break
                if line is None:  # the process died: its last words go to the cell it was running
                    p.wait()
                    err.seek(0)
                    results[todo.pop(0)] = {"error": (err.read().strip().splitlines() or ["?"])[-1][:120]}
                    break
                r = json.loads(line)
                r["wall_s"], t0 = time.time() - t0, time.time()
                c = r.pop("column")
                results[c] = r
                todo.remove(c)
                if "route" in results.get("default", {}):
                    default_route = results["default"]["route"]
            p.wait()
    return results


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
    ap.add_argument("--row-process", help=argparse.SUPPRESS)
    ap.add_argument("--rows", default="")
    ap.add_argument("--batch", type=int, default=None)
    ap.add_argument("--skip", type=int, default=0, help="leave out the first SKIP rows")
    ap.add_argument("--columns", default="", help="comma-separated subset of columns")
    ap.add_argument("--timeout", type=float, default=120)
    ap.add_argument("--json", default=None, help="also write the raw results here")
    ap.add_argument("--before", default=None, help="a folder holding an older jaxlagrange: its default as a column")
    ap.add_argument("--fresh", action="store_true",
                    help="each cell in its own process, not primed (slower; for comparing the compile figures)")
    args = ap.parse_args()
    if args.row_process:
        row_process(*json.loads(args.row_process))
        return
    start = time.time()
    rows = [r for r in ROWS[args.skip :] if args.rows in r[0] and (args.batch is None or r[2] == args.batch)]
    load = os.getloadavg()
    allcols = list(OPTIONS) + ["hand"] + (["before"] if args.before else [])
    want = set(args.columns.split(",")) if args.columns else None
    table, raw = [], []
    for row in rows:
        cols = [c for c in columns(row[1], row[5]) if want is None or c in want]
        res = run_row(row, cols, args.timeout, args.fresh)
        if args.before:
            res["before"] = run_row(row, ["default"], args.timeout, args.fresh, args.before)["default"]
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
