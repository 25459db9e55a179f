"""Run the speed suite: the engine against hand-written JAX (with XLA's and with polynomial sin/cos), numba on one and
on all cores, SymPy, SciPy and diffrax; scaling with the number of coordinates; compile time; reverse mode; float32.
Prints one table and writes ``benchmarks/RESULTS.md``.

    python benchmarks/run.py            # the full suite (about 5 minutes on 2 cores)
    python benchmarks/run.py --quick    # smaller batches and fewer steps (about 2 minutes)

Timings on a shared machine are noisy, so every comparison runs its routes side by side in one process,
alternating them, and reports the median over repeats of the per-round ratio. Runs that compile from scratch
(compile time, the N-link chain) each run in a fresh subprocess with a time limit, so a hang shows as a timeout.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import importlib.util
import json
import math
import os
import platform
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import jax

jax.config.update("jax_enable_x64", True)
# one CPU device per core, as the README tells a library user to do (before any computation): jl.simulate then
# splits a large batch over the cores; ``JL_BENCH_DEVICES=1`` runs everything on one device
jax.config.update("jax_num_cpu_devices", int(os.environ.get("JL_BENCH_DEVICES", os.cpu_count() or 1)))

import jax.numpy as jnp
import numpy as np
import routes as R

import jaxlagrange as jl

DT = 1e-3


def _block(x):
    return jax.block_until_ready(x)


def side_by_side(fns: dict, args, repeats: int) -> dict:
    """Median time of each route and the median per-round ratio to the first route; routes alternate."""
    first = {}
    for name, f in fns.items():
        t = time.perf_counter()
        _block(f(*args))
        first[name] = time.perf_counter() - t
    times = {name: [] for name in fns}
    names = list(fns)
    for r in range(repeats):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            t = time.perf_counter()
            _block(fns[name](*args))
            times[name].append(time.perf_counter() - t)
    ref = times[names[0]]
    return {
        name: {
            "time": float(np.median(ts)),
            "ratio": float(np.median([a / b for a, b in zip(ts, ref)])),
            "first": first[name],
        }
        for name, ts in times.items()
    }


def run_child(code: str, args: list, timeout: float, x64: bool = True) -> dict:
    """Run ``code`` in a fresh Python with ``args``; it prints one JSON line. A timeout is reported, not raised."""
    env = dict(os.environ, JAX_ENABLE_X64="1" if x64 else "0")
    try:
        out = subprocess.run(
            [sys.executable, "-c", code, *map(str, args)],
            check=False,
            capture_output=True,
            text=True,
            timeout=timeout,
            env=env,
            cwd=HERE,
        )
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:.0f} s (hang?)"}
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode != 0 or not lines:
        return {"error": (out.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(lines[-1])


# A fresh process: the first call of jl.simulate (trace + compile + run), then the steady run time.
FIRST_CALL = r"""
import json, sys, time
import jax
import numpy as np
import routes as R
import jaxlagrange as jl
system, n, batch, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
if system == "double":
    L, (q0, v0) = R.double_pendulum_lagrangian, R.double_pendulum_state(batch)
else:
    L, (q0, v0) = R.chain_lagrangian, R.chain_state(n, batch)
run = lambda: jax.block_until_ready(jl.simulate(L, q0, v0, dt=1e-3, steps=steps, save_every=steps).q)
t = time.perf_counter(); run(); first = time.perf_counter() - t
ts = []
for _ in range(3):
    t = time.perf_counter(); run(); ts.append(time.perf_counter() - t)
print(json.dumps({"first": first, "run": float(np.median(ts))}))
"""


def machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            model = next(ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return (
        f"{model}, {os.cpu_count()} cores, {platform.system()} {platform.release()}; "
        f"Python {platform.python_version()}, jax {jax.__version__}, numpy {np.__version__}; "
        f"load average at start {load}"
    )


class Table:
    def __init__(self):
        self.rows = []

    def add(self, section, route, value, ratio="", note=""):
        self.rows.append((section, route, value, ratio, note))
        print(f"  {route:52s} {value:>22s} {ratio:>12s}  {note}", flush=True)

    def markdown(self):
        out = ["| benchmark | route | result | ratio | note |", "|---|---|---|---|---|"]
        out += [f"| {' | '.join(str(c) for c in row)} |" for row in self.rows]
        return "\n".join(out)


def msteps(batch, steps, seconds):
    return f"{batch * steps / seconds / 1e6:.2f} M steps/s"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smaller batches and fewer steps")
    ap.add_argument("--out", default=os.path.join(HERE, "RESULTS.md"))
    opts = ap.parse_args()
    quick = opts.quick
    B = 1024 if quick else 4096
    S = 300 if quick else 1000
    reps = 5 if quick else 9
    table, targets = Table(), []
    info = machine()
    print(info)
    started = time.time()

    # 1. double pendulum: engine vs the closed form hand-written in JAX --------------------------------------------
    sec = f"double pendulum, batch {B}, {S} RK4 steps"
    print(sec)
    q0, v0 = (jnp.asarray(x) for x in R.double_pendulum_state(B))
    hand = R.hand_route(R.double_pendulum_eom, DT, S)
    eng = R.engine_route(R.double_pendulum_lagrangian, DT, S)
    eng_nc = R.engine_route(R.double_pendulum_lagrangian, DT, S, check=False)
    eng_1 = R.engine_route(R.double_pendulum_lagrangian, DT, S, devices=False)
    dfx = R.diffrax_route(R.double_pendulum_eom, DT, S)
    fns = {"hand": hand, "engine": eng, "engine_nc": eng_nc, "engine_1": eng_1, "diffrax": dfx}
    # the lever of issue 13: the same hand-written loop with polynomial sin/cos, in the vmap(scan) layout and on a
    # struct of arrays (the layout whose fusions XLA:CPU vectorizes)
    fns["hand_fast"] = R.hand_route(R.double_pendulum_eom_fast, DT, S)
    fns["soa"] = R.hand_route_soa(R.double_pendulum_eom, DT, S)
    fns["soa_fast"] = R.hand_route_soa(R.double_pendulum_eom_fast, DT, S)
    has_numba = importlib.util.find_spec("numba") is not None
    if has_numba:
        nb, threads = R.numba_double_pendulum(DT, S), R.numba_threads()
        fns["numba1"], fns["numbaN"] = nb(1), nb(threads)
    ref = hand(q0, v0)
    for name, f in fns.items():
        err = float(np.max(np.abs(np.asarray(f(q0, v0)[0]) - np.asarray(ref[0]))))
        tol = 1e-8 if name == "diffrax" else 1e-9
        assert err < tol, f"{name} disagrees with the hand-written EOM by {err:.2e}"
    res = side_by_side(fns, (q0, v0), reps)
    t_hand = res["hand"]["time"]
    table.add(sec, "hand-written EOM, same RK4 (lax.scan + vmap)", msteps(B, S, t_hand), "1.00")
    n_dev = len(jax.local_devices())
    table.add(
        sec,
        "jl.simulate (default value checks)",
        msteps(B, S, res["engine"]["time"]),
        f"{res['engine']['ratio']:.2f}",
        f"batch split over {n_dev} CPU devices" if n_dev > 1 else "one CPU device",
    )
    table.add(
        sec,
        "jl.simulate(devices=False): one device",
        msteps(B, S, res["engine_1"]["time"]),
        f"{res['engine_1']['ratio']:.2f}",
        "XLA:CPU still spreads each large fusion over the cores",
    )
    table.add(
        sec, "jl.simulate(check=False)", msteps(B, S, res["engine_nc"]["time"]), f"{res['engine_nc']['ratio']:.2f}"
    )
    table.add(
        sec,
        "diffrax Tsit5, constant step, hand EOM",
        msteps(B, S, res["diffrax"]["time"]),
        f"{res['diffrax']['ratio']:.2f}",
        "7 stages a step",
    )
    table.add(
        sec,
        "hand-written EOM, polynomial sincos (_fastmath), same layout",
        msteps(B, S, res["hand_fast"]["time"]),
        f"{res['hand_fast']['ratio']:.2f}",
        "vmap(scan): the stack in the EOM is a concatenate, whose fusions XLA:CPU does not vectorize",
    )
    table.add(
        sec,
        "hand-written EOM, struct of arrays (one (B,) array per coordinate)",
        msteps(B, S, res["soa"]["time"]),
        f"{res['soa']['ratio']:.2f}",
        "jnp.sin/jnp.cos",
    )
    table.add(
        sec,
        "  … with polynomial sincos (_fastmath)",
        msteps(B, S, res["soa_fast"]["time"]),
        f"{res['soa_fast']['ratio']:.2f}",
        f"{res['soa']['time'] / res['soa_fast']['time']:.1f}× the same loop with jnp.sin/jnp.cos",
    )
    if has_numba:
        table.add(
            sec,
            "numba @njit(parallel=True), prange, 1 thread",
            msteps(B, S, res["numba1"]["time"]),
            f"{res['numba1']['ratio']:.2f}",
        )
        r_nb = res["engine"]["time"] / res["numbaN"]["time"]
        table.add(
            sec,
            f"numba, all cores ({threads} threads)",
            msteps(B, S, res["numbaN"]["time"]),
            f"{res['numbaN']['ratio']:.2f}",
            f"engine / this {r_nb:.2f}; polynomial struct-of-arrays JAX / this "
            f"{res['soa_fast']['time'] / res['numbaN']['time']:.2f}",
        )
        targets.append(("13a. engine / numba all cores ≤ 0.5", r_nb <= 0.5, f"{r_nb:.2f}"))
    else:
        table.add(sec, "numba routes", "skipped", "", "numba is not installed (pip install numba)")
    targets.append(
        (
            "13b. engine / hand-written JAX (jnp.sin/cos, one device) ≤ 0.3",
            res["engine"]["ratio"] <= 0.3,
            f"{res['engine']['ratio']:.2f} (engine on one device too: {res['engine_1']['ratio']:.2f})",
        )
    )
    targets.append(
        (
            "1. engine / hand-written (double pendulum) ≤ 1.0",
            res["engine"]["ratio"] <= 1.0,
            f"{res['engine']['ratio']:.2f} (check=False: {res['engine_nc']['ratio']:.2f})",
        )
    )
    t_engine = res["engine"]["time"]

    # SymPy LagrangesMethod -> lambdify -> NumPy, batched RK4 (fewer steps, the cost per step is constant)
    s_sym = 50 if quick else 200
    sym = R.sympy_double_pendulum()
    qn, vn = np.asarray(q0), np.asarray(v0)
    ts = []
    for _ in range(3):
        t = time.perf_counter()
        qs, _ = R.numpy_rk4(sym, qn, vn, DT, s_sym)
        ts.append(time.perf_counter() - t)
    err = float(np.max(np.abs(qs - np.asarray(R.hand_route(R.double_pendulum_eom, DT, s_sym)(q0, v0)[0]))))
    assert err < 1e-10, f"SymPy route disagrees by {err:.2e}"
    t_sym = float(np.median(ts)) * S / s_sym
    table.add(
        sec,
        f"SymPy LagrangesMethod → lambdify → NumPy RK4 ({s_sym} steps)",
        msteps(B, S, t_sym),
        f"{t_sym / t_hand:.2f}",
        f"engine {t_sym / t_engine:.1f}× faster",
    )

    # SciPy solve_ivp one trajectory at a time, extrapolated from a few; errors against a tight DOP853 reference
    n_sp = 8 if quick else 20
    t = time.perf_counter()
    qsp, _ = R.scipy_double_pendulum(qn[:n_sp], vn[:n_sp], DT * S)
    t_sp = (time.perf_counter() - t) * B / n_sp
    qref, _ = R.scipy_double_pendulum(qn[:n_sp], vn[:n_sp], DT * S, rtol=1e-13, atol=1e-14, method="DOP853")
    err_sp = float(np.max(np.abs(qsp - qref)))
    err_eng = float(np.max(np.abs(np.asarray(eng(q0[:n_sp], v0[:n_sp])[0]) - qref)))
    table.add(
        sec,
        f"SciPy solve_ivp RK45 (rtol 1e-11), one at a time (×{B}/{n_sp})",
        msteps(B, S, t_sp),
        f"{t_sp / t_hand:.1f}",
        f"engine {t_sp / t_engine:.0f}× faster; error vs DOP853: SciPy {err_sp:.0e}, engine RK4 {err_eng:.0e}",
    )
    targets.append(
        (
            "3. engine ≥ 3× SymPy and ≥ 100× SciPy",
            t_sym / t_engine >= 3 and t_sp / t_engine >= 100,
            f"{t_sym / t_engine:.1f}× SymPy, {t_sp / t_engine:.0f}× SciPy (at equal accuracy)",
        )
    )

    # 2. constrained Cartesian pendulum vs its closed form ---------------------------------------------------------
    sec = f"Cartesian pendulum + multiplier, batch {B}, {S} steps"
    print(sec)
    qc, vc = (jnp.asarray(x) for x in R.cartesian_pendulum_state(B))
    C = R.cartesian_pendulum_constraint
    L = R.cartesian_pendulum_lagrangian
    fns = {
        "hand": R.hand_route(R.cartesian_pendulum_eom, DT, S),
        "hand_p": R.hand_route(R.cartesian_pendulum_eom, DT, S, R.cartesian_pendulum_project),
        "p2": R.engine_route(L, DT, S, constraints=C),
        "p2_nc": R.engine_route(L, DT, S, constraints=C, check=False),
        "p0": R.engine_route(L, DT, S, constraints=C, method=jl.RK4(project_iters=0)),
    }
    refc = fns["hand"](qc, vc)
    for name in ("p2", "p0"):
        err = float(jnp.max(jnp.abs(fns[name](qc, vc)[0] - refc[0])))
        assert err < 1e-8, f"{name} disagrees with the closed form by {err:.2e}"
    res = side_by_side(fns, (qc, vc), reps)
    table.add(sec, "hand-written ẍ = −(v² − g y) x / l², same RK4", msteps(B, S, res["hand"]["time"]), "1.00")
    table.add(
        sec,
        "jl.simulate, RK4 projecting (project_iters=1, the default)",
        msteps(B, S, res["p2"]["time"]),
        f"{res['p2']['ratio']:.2f}",
    )
    table.add(sec, "  … check=False", msteps(B, S, res["p2_nc"]["time"]), f"{res['p2_nc']['ratio']:.2f}")
    table.add(
        sec,
        "hand-written, same RK4 and the same projection",
        msteps(B, S, res["hand_p"]["time"]),
        f"{res['hand_p']['ratio']:.2f}",
        f"engine projecting / this: {res['p2']['ratio'] / res['hand_p']['ratio']:.2f}",
    )
    table.add(sec, "jl.simulate, RK4(project_iters=0)", msteps(B, S, res["p0"]["time"]), f"{res['p0']['ratio']:.2f}")
    targets.append(
        (
            "2. constrained engine / hand-written ≤ 2.0 (projecting)",
            res["p2"]["ratio"] <= 2.0,
            f"{res['p2']['ratio']:.2f} projecting, {res['p0']['ratio']:.2f} without",
        )
    )

    # 5. compile time of the double pendulum's first call, fresh process --------------------------------------------
    sec = "compile time (fresh process)"
    print(sec)
    r = run_child(FIRST_CALL, ["double", 2, B, S], timeout=300)
    if "error" in r:
        table.add(sec, "double pendulum first jl.simulate call", r["error"])
        targets.append(("5. double pendulum compile ≤ 2 s beyond the run", False, r["error"]))
    else:
        c = r["first"] - r["run"]
        table.add(
            sec,
            "double pendulum first jl.simulate call",
            f"{r['first']:.2f} s",
            "",
            f"run {r['run']:.2f} s, compile {c:.2f} s",
        )
        targets.append(("5. double pendulum compile ≤ 2 s beyond the run", c <= 2.0, f"{c:.2f} s"))

    # 6. reverse mode through the whole run --------------------------------------------------------------------------
    sec = f"reverse mode, double pendulum, batch {B}, {S} steps"
    print(sec)

    def final(q0, v0, **options):
        tr = jl.simulate(R.double_pendulum_lagrangian, q0, v0, dt=DT, steps=S, save_every=S, **options)
        return jnp.sum(tr.q[:, -1] ** 2) + jnp.sum(tr.qdot[:, -1] ** 2)

    def hand_final(q0, v0):
        q, v = R.hand_route(R.double_pendulum_eom, DT, S)(q0, v0)
        return jnp.sum(q**2) + jnp.sum(v**2)

    def final_p(p):
        # the same loss as a function of two parameters of L (g and the second bob's mass), for forward mode
        tr = jl.simulate(R.double_pendulum_lagrangian_p(p), q0, v0, dt=DT, steps=S, save_every=S)
        return jnp.sum(tr.q[:, -1] ** 2) + jnp.sum(tr.qdot[:, -1] ** 2)

    exact = functools.partial(final, fast_math=False)
    fns = {
        "forward": jax.jit(final),
        "grad": jax.jit(jax.grad(final, argnums=(0, 1))),
        "fwd_exact": jax.jit(exact),
        "grad_exact": jax.jit(jax.grad(exact, argnums=(0, 1))),
        "hfwd": jax.jit(hand_final),
        "hgrad": jax.jit(jax.grad(hand_final, argnums=(0, 1))),
    }
    res = side_by_side(fns, (q0, v0), reps)
    p0 = jnp.array([R.G, 1.0])
    pfns = {"forward_p": jax.jit(final_p), "jacfwd": jax.jit(jax.jacfwd(final_p))}
    res_p = side_by_side(pfns, (p0,), reps)
    g = fns["grad"](q0, v0)
    eps = 1e-6
    dq = jnp.zeros_like(q0).at[0, 0].set(eps)
    fd = float((fns["forward"](q0 + dq, v0) - fns["forward"](q0 - dq, v0)) / (2 * eps))
    J = pfns["jacfwd"](p0)
    dp = jnp.array([eps, 0.0])
    fd_p = float((final_p(p0 + dp) - final_p(p0 - dp)) / (2 * eps))
    table.add(sec, "jit(loss of the final state)", f"{res['forward']['time']:.3f} s", "1.00", "fast sin/cos (default)")
    table.add(
        sec,
        "jit(grad(loss)) w.r.t. (q0, qdot0)",
        f"{res['grad']['time']:.3f} s",
        f"{res['grad']['ratio']:.2f}",
        f"∂/∂q0[0,0] {float(g[0][0, 0]):.6g} vs central difference {fd:.6g}",
    )
    r_exact = res["grad_exact"]["time"] / res["fwd_exact"]["time"]
    table.add(
        sec,
        "  … the same with fast_math=False: jit(grad)",
        f"{res['grad_exact']['time']:.3f} s",
        f"{res['grad_exact']['ratio']:.2f}",
        f"{r_exact:.2f}× its forward ({res['fwd_exact']['time']:.3f} s); the default gradient is "
        f"{res['grad_exact']['time'] / res['grad']['time']:.1f}× faster",
    )
    h_ratio = res["hgrad"]["time"] / res["hfwd"]["time"]
    table.add(
        sec,
        "hand-written EOM: jit(grad) / jit(forward)",
        f"{res['hgrad']['time']:.3f} s",
        f"{h_ratio:.2f}",
        "the same ratio for the closed form in plain lax.scan",
    )
    r_fwd = res_p["jacfwd"]["ratio"]
    table.add(
        sec,
        "jit(jacfwd(loss)) w.r.t. 2 parameters of L (forward mode)",
        f"{res_p['jacfwd']['time']:.3f} s",
        f"{r_fwd:.2f}",
        f"vs jit(loss) of the parameters {res_p['forward_p']['time']:.3f} s; ∂/∂g {float(J[0]):.6g} vs central "
        f"difference {fd_p:.6g}",
    )
    targets.append(
        (
            "6. gradient ≤ 4× forward",
            res["grad"]["ratio"] <= 4.0,
            f"{res['grad']['ratio']:.2f} (fast_math=False: {r_exact:.2f}; hand-written EOM: {h_ratio:.2f})",
        )
    )
    targets.append(("13c. forward mode, 2 parameters ≤ 3× forward", r_fwd <= 3.0, f"{r_fwd:.2f}"))

    # 7. float32 vs float64 (the library keeps the dtype of q0) ------------------------------------------------------
    sec = f"float32 vs float64, double pendulum, batch {B}, {S} steps"
    print(sec)
    q32, v32 = q0.astype(jnp.float32), v0.astype(jnp.float32)
    e32 = R.engine_route(R.double_pendulum_lagrangian, DT, S)
    assert e32(q32, v32)[0].dtype == jnp.float32
    h32 = R.hand_route(R.double_pendulum_eom, DT, S)
    res = side_by_side(
        {"f64": eng, "f32": lambda a, b: e32(q32, v32), "h32": lambda a, b: h32(q32, v32)}, (q0, v0), reps
    )
    table.add(sec, "jl.simulate float64", msteps(B, S, res["f64"]["time"]), "1.00")
    table.add(
        sec,
        "jl.simulate float32 (float32 q0)",
        msteps(B, S, res["f32"]["time"]),
        f"{res['f32']['ratio']:.2f}",
        f"{1 / res['f32']['ratio']:.2f}× faster",
    )
    table.add(sec, "hand-written EOM float32", msteps(B, S, res["h32"]["time"]), f"{res['h32']['ratio']:.2f}")
    targets.append(
        ("7. float32 ≥ 1.5× faster than float64", 1 / res["f32"]["ratio"] >= 1.5, f"{1 / res['f32']['ratio']:.2f}×")
    )

    # 4. N-link chain scaling, each N in a fresh process -------------------------------------------------------------
    sec = "N-link chain by angles, batch 256 (fresh process each)"
    print(sec)
    Ns = [2, 4, 8, 16] if quick else [2, 4, 8, 16, 32, 64]
    per_step, firsts, hung = {}, {}, []
    for N in Ns:
        steps = 100 if N <= 16 else (20 if N <= 32 else 10)
        r = run_child(FIRST_CALL, ["chain", N, 256, steps], timeout=600)
        if "error" in r:
            hung.append(N)
            table.add(sec, f"N = {N}", r["error"])
            continue
        per_step[N], firsts[N] = r["run"] / steps, r["first"]
        grow = ""
        prev = [m for m in per_step if m < N]
        if prev:
            m = max(prev)
            grow = f"per-step ∝ N^{math.log(per_step[N] / per_step[m]) / math.log(N / m):.1f} from N = {m}"
        table.add(
            sec,
            f"N = {N} ({steps} steps)",
            f"{steps / r['run']:.0f} steps/s",
            f"{per_step[N] * 1e3:.2f} ms",
            f"first call {r['first']:.1f} s (compile {r['first'] - r['run']:.1f} s); {grow}",
        )
    Nmax = max(per_step) if per_step else None
    if Nmax and len(per_step) > 1:
        m = max(k for k in per_step if k < Nmax)
        expo = math.log(per_step[Nmax] / per_step[m]) / math.log(Nmax / m)
        ok = not hung and expo <= 3.0 and (Nmax < 64 or firsts[64] < 10.0)
        note = f"per-step ∝ N^{expo:.1f} ({m}→{Nmax}); first call at N = {Nmax}: {firsts[Nmax]:.1f} s"
        targets.append(
            (
                "4. chain: per-step ≤ N³, first call < 10 s at N = 64, no hang",
                ok,
                note + (f"; hung at {hung}" if hung else ""),
            )
        )

    elapsed = time.time() - started
    print("\ntargets")
    for name, ok, note in targets:
        print(f"  [{'met' if ok else 'NOT met'}] {name}: {note}")
    lines = [
        "# jaxlagrange speed benchmarks",
        "",
        f"`python benchmarks/run.py{' --quick' if quick else ''}` on {datetime.date.today().isoformat()}, "
        f"{elapsed / 60:.1f} min.",
        "",
        f"Machine: {info}. float64 unless stated; ratios are medians of per-round ratios, routes alternated;",
        "M steps/s = batch × steps / second.",
        "",
        table.markdown(),
        "",
        "## Targets",
        "",
        *[f"- {'met' if ok else '**not met**'}: {name} — {note}" for name, ok, note in targets],
        "",
    ]
    with open(opts.out, "w") as fh:
        fh.write("\n".join(lines))
    print(f"\nwrote {opts.out}")


if __name__ == "__main__":
    main()
