"""Robots at scale: build, compile and run of jl.multibody against Pinocchio, side by side in one process.

Per robot (example-robot-data's URDFs; a serial chain of 64 revolute joints written here), float64:

- ``build``: ``from_urdf`` (parse and assemble);
- ``q̈``: ``jl.accelerations(robot)`` vmapped at batch 1, 64 and 4096 (the last split over both CPU devices with
  ``shard_map``, as ``jl.simulate`` does): the first call's compile, and the per-state time of the best later call;
  against ``pin.abaInParallel(2, pool, q, v, τ, out)`` at batch 4096, after both are checked against each other
  (1e-9 relative; a free base's rates and accelerations converted between the 7 quaternion rates and Pinocchio's
  6-d local velocity);
- ``sim``: a 200-step RK4 ``jl.simulate`` of one trajectory; ``grad``: the gradient of a loss of its final state
  with respect to all 200 × n joint torques (``with_actuators``, ``controls=``, reverse mode), against
  ``pin.computeABADerivatives`` at one state × 200 (Pinocchio's per-step cost of the same derivatives);
- ``Y``: the inertial regressor at batch 64.

The robot's evaluation (``_route.tree_backend``: ``unrolled`` scalar Newton–Euler for small trees, ``loops`` over
the links beyond) is printed beside it. The machine's load (``os.getloadavg``) is printed with the figures.

Run: ``python benchmarks/bench_multibody.py [--unrolled-budget=K] [robot ...]`` (pin and example-robot-data
installed); robots: ur5, panda, solo12, talos, chain64 (default: all), or ``chainN`` for any N.
"""

import os
import re
import sys
import time
from importlib import metadata

import jax

jax.config.update("jax_num_cpu_devices", 2)
jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pinocchio as pin
from jax.sharding import Mesh, PartitionSpec

import jaxlagrange as jl
from jaxlagrange import _route

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from helpers import chain_urdf  # the chain the scale tests use

THREADS = 2
STEPS = 200


def erd_path(rel: str) -> str:
    dist = metadata.distribution("example-robot-data")
    return str(dist.locate_file(f"cmeel.prefix/share/example-robot-data/robots/{rel}"))


ROBOTS = {
    "ur5": ("ur_description/urdf/ur5_robot.urdf", False),
    "panda": ("panda_description/urdf/panda.urdf", False),
    "solo12": ("solo_description/robots/solo12.urdf", True),
    "talos": ("talos_data/robots/talos_full_v2.urdf", True),
}


def load(name):
    """``(robot, pinocchio model, build seconds)``. Mimic joints are read as independent joints on both sides
    (Pinocchio's default reading)."""
    if name.startswith("chain"):
        xml = chain_urdf(int(name[5:]))
        t0 = time.perf_counter()
        robot = jl.multibody.from_urdf(xml)
        return robot, pin.buildModelFromXML(xml), time.perf_counter() - t0
    rel, floating = ROBOTS[name]
    path = erd_path(rel)
    text = open(path).read()
    kwargs = {"floating_base": floating}
    t0 = time.perf_counter()
    try:
        robot = jl.multibody.from_urdf(path, mimic="independent", **kwargs)
    except TypeError:  # no mimic option yet: the mimic tags dropped, which reads them as independent joints
        robot = jl.multibody.from_urdf(re.sub(r"<mimic[^>]*/>", "", text), **kwargs)
    build = time.perf_counter() - t0
    model = pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer()) if floating else pin.buildModelFromUrdf(path)
    return robot, model, build


def best(f, reps=3):
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(f())
        out.append(time.perf_counter() - t0)
    return min(out)


def timed_first(f):
    t0 = time.perf_counter()
    jax.block_until_ready(f())
    return time.perf_counter() - t0


def _quat_mul(a, b):
    av, aw, bv, bw = a[..., :3], a[..., 3:], b[..., :3], b[..., 3:]
    return np.concatenate([aw * bv + bw * av + np.cross(av, bv), aw * bw - np.sum(av * bv, -1, keepdims=True)], -1)


def _rot(quat):
    x, y, z, w = (quat[..., i] for i in range(4))
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                     np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                     np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def states(model, B, floating, rng):
    """Random ``(q, v)`` of Pinocchio and the same states in the engine's coordinates ``(q, q̇)``."""
    q = np.stack([pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq)) for _ in range(B)])
    v = rng.normal(size=(B, model.nv))
    if not floating:
        return q, v, q, v
    quat = q[:, 3:7]
    R = _rot(quat)
    qdot = np.concatenate([np.einsum("bij,bj->bi", R, v[:, :3]),
                           0.5 * _quat_mul(quat, np.concatenate([v[:, 3:6], np.zeros((B, 1))], -1)), v[:, 6:]], -1)
    return q, v, q, qdot


def to_pinocchio_acceleration(q, qdot, qddot, floating):
    """The engine's q̈ as Pinocchio's v̇ (local): ``v̇ = Rᵀ p̈ − ω × v`` and ``ω̇ = 2 vec(quat̄ ⊗ quaẗ)``."""
    if not floating:
        return qddot
    quat = q[:, 3:7]
    R = _rot(quat)
    conj = quat * np.array([-1, -1, -1, 1])
    w = 2 * _quat_mul(conj, qdot[:, 3:7])[:, :3]
    vloc = np.einsum("bji,bj->bi", R, qdot[:, :3])
    return np.concatenate([np.einsum("bji,bj->bi", R, qddot[:, :3]) - np.cross(w, vloc),
                           2 * _quat_mul(conj, qddot[:, 3:7])[:, :3], qddot[:, 7:]], -1)


def accelerations(robot, sharded):
    acc = jax.vmap(jl.accelerations(robot), (0, 0, None))
    if not sharded:
        return jax.jit(lambda q, v: acc(q, v, 0.0))
    mesh = Mesh(np.asarray(jax.devices()), ("b",))
    split = PartitionSpec("b")
    return jax.jit(jax.shard_map(lambda q, v: acc(q, v, 0.0), mesh=mesh, in_specs=(split, split), out_specs=split,
                                 check_vma=False))


def bench(name, rng):
    robot, model, build = load(name)
    floating = "root_joint.qw" in robot.coords or any(c.endswith(".qw") for c in robot.coords)
    backend = robot.model.evaluation or "autodiff"
    row = {"robot": name, "n": robot.n, "links": len(robot.tree.links), "backend": backend, "build": build}
    d = np.asarray(robot.damping)
    for B in (1, 64, 4096):
        qp, vp, q, qd = states(model, B, floating, rng)
        f = accelerations(robot, sharded=B >= 64)
        row[f"compile{B}"] = timed_first(lambda f=f, q=q, qd=qd: f(q, qd))
        row[f"run{B}"] = best(lambda f=f, q=q, qd=qd: f(q, qd)) / B * 1e6
    a = np.asarray(f(q, qd))
    pool = pin.ModelPool(model, THREADS)
    tau = -(d * qd)
    if floating:  # the engine's damping acts on the joints only (no free-joint damping): Pinocchio's τ on v
        tau = np.concatenate([np.zeros((len(q), 6)), tau[:, 7:]], -1)
    qpf, vpf, tauf = (np.asfortranarray(x.T) for x in (qp, vp, tau))
    out = np.zeros((model.nv, len(q)), order="F")
    pin.abaInParallel(THREADS, pool, qpf, vpf, tauf, out)
    ours = to_pinocchio_acceleration(q, qd, a, floating)
    row["err"] = float(np.abs(ours - out.T).max() / np.abs(out).max())
    row["pin4096"] = best(lambda: pin.abaInParallel(THREADS, pool, qpf, vpf, tauf, out)) / len(q) * 1e6

    # one trajectory: a 200-step rollout and the gradient of its final state in the torques
    driven = robot.with_actuators()
    q0, qd0 = jnp.asarray(q[0]), jnp.asarray(qd[0])
    U = jnp.zeros((STEPS, robot.n))

    def final(U):
        tr = jl.simulate(driven, q0, qd0, dt=1e-3, steps=STEPS, controls=U, save_every=STEPS)
        return jnp.sum(tr.q[-1] ** 2)

    sim = jax.jit(final)
    row["sim_compile"] = timed_first(lambda: sim(U))
    row["sim_run"] = best(lambda: sim(U)) * 1e3
    grad = jax.jit(jax.grad(final))
    row["grad_compile"] = timed_first(lambda: grad(U))
    row["grad_run"] = best(lambda: grad(U)) * 1e3
    data = pin.Data(model)
    t0 = time.perf_counter()
    for _ in range(STEPS):
        pin.computeABADerivatives(model, data, qp[0], vp[0], tau[0])
    row["pin_grad"] = (time.perf_counter() - t0) * 1e3

    Yf = jax.jit(jax.vmap(jl.multibody.regressor(robot)))
    qq, vv = jnp.asarray(q[:64]), jnp.asarray(qd[:64])
    row["Y_compile"] = timed_first(lambda: Yf(qq, vv, vv))
    row["Y_run"] = best(lambda: Yf(qq, vv, vv)) / 64 * 1e6
    return row


def main(names):
    rng = np.random.default_rng(0)
    print(f"devices {jax.devices()}, pin {pin.__version__}, unrolled budget {_route._UNROLLED_BUDGET}")
    head = (f"{'robot':>8} {'n':>3} {'links':>5} {'backend':>8} {'build s':>7} | q̈ compile s (B=1/64/4096) | "
            f"q̈ µs/state (B=1/64/4096) | pin µs | ratio | err    | sim c s  ms | grad c s  ms | pin grad ms | "
            f"Y c s  µs | load")
    print(head)
    for name in names:
        r = bench(name, rng)
        print(f"{r['robot']:>8} {r['n']:3d} {r['links']:5d} {r['backend']:>8} {r['build']:7.2f} | "
              f"{r['compile1']:6.1f} {r['compile64']:6.1f} {r['compile4096']:6.1f}    | "
              f"{r['run1']:7.1f} {r['run64']:6.2f} {r['run4096']:6.2f}   | {r['pin4096']:6.2f} | "
              f"{r['run4096'] / r['pin4096']:5.2f} | {r['err']:.0e} | {r['sim_compile']:5.1f} {r['sim_run']:6.1f} | "
              f"{r['grad_compile']:5.1f} {r['grad_run']:6.1f} | {r['pin_grad']:11.2f} | "
              f"{r['Y_compile']:5.1f} {r['Y_run']:5.1f} | {os.getloadavg()[0]:.1f}", flush=True)
        assert r["err"] < 1e-9, r


if __name__ == "__main__":
    args = sys.argv[1:]
    for a in [a for a in args if a.startswith("--unrolled-budget=")]:
        # the crossover between the two evaluations, set for a side-by-side measurement of both
        _route._UNROLLED_BUDGET = int(a.split("=")[1])
        args.remove(a)
    main(args or ["ur5", "panda", "solo12", "talos", "chain64"])
