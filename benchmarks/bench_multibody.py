"""Robots: batched forward dynamics of jl.multibody's Lagrangian against Pinocchio's ABA, side by side in one process.

- ``fd``: the UR5 and the xArm 7 (URDFs of example-robot-data), 4096 random states, float64, the viscous joint
  damping of the URDF as the force: ``jl.accelerations(robot)`` vmapped and split over both CPU devices
  (``jax_num_cpu_devices = 2``, ``shard_map`` over the batch as ``jl.simulate`` does), against
  ``pin.abaInParallel(2, pool, q, v, −d·v, out)`` with ``pin.ModelPool(model, 2)``. Both are checked against each
  other first (1e-9 relative). ``compile`` is the first call minus a later one; ``per state`` the best of a few
  later calls over the batch.
- ``chain``: serial chains of ``N`` revolute joints (axes alternating y, z; unit links) for ``N`` in 2 … 32, the
  same two routes at batch 1024: the cost against the number of joints.

Why the curve bends: ABA is O(N) per state. The engine forms ``M`` column by column with Newton–Euler passes
(``multibody/_recursive``: column ``k`` costs the subtree of joint ``k`` and its path to the root, O(N²) in all for a
chain), then solves ``M q̈ = f`` with a plain-``jnp`` Cholesky (O(N³)). So the engine's cost per state grows like N²
or faster against ABA's N, and its compile time with the size of the unrolled program.

Run: ``python benchmarks/bench_multibody.py [N ...]`` (pin and example-robot-data installed; the machine's load,
``os.getloadavg``, is printed beside the figures).
"""

import os
import sys
import time
from importlib import metadata

import jax

jax.config.update("jax_num_cpu_devices", 2)
jax.config.update("jax_enable_x64", True)

import numpy as np
import pinocchio as pin
from jax.sharding import Mesh, PartitionSpec

import jaxlagrange as jl

THREADS = 2


def erd_path(rel: str) -> str:
    dist = metadata.distribution("example-robot-data")
    return str(dist.locate_file(f"cmeel.prefix/share/example-robot-data/robots/{rel}"))


def engine(robot):
    acc = jax.vmap(jl.accelerations(robot), (0, 0, None))
    mesh = Mesh(np.asarray(jax.devices()), ("b",))
    split = PartitionSpec("b")
    return jax.jit(jax.shard_map(lambda q, v: acc(q, v, 0.0), mesh=mesh, in_specs=(split, split), out_specs=split,
                                 check_vma=False))


def best(f, reps=5):
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        f()
        out.append(time.perf_counter() - t0)
    return min(out)


def compare(robot, model, B, rng):
    n = robot.n
    q = rng.uniform(-np.pi, np.pi, (B, n))
    v = rng.normal(size=(B, n))
    d = np.asarray(robot.damping, dtype=np.float64)
    f = engine(robot)
    t0 = time.perf_counter()
    a = np.asarray(f(q, v).block_until_ready())
    first = time.perf_counter() - t0
    t_eng = best(lambda: f(q, v).block_until_ready())
    pool = pin.ModelPool(model, THREADS)
    qp, vp, tau = (np.asfortranarray(x.T) for x in (q, v, -d * v))
    out = np.zeros((model.nv, B), order="F")
    pin.abaInParallel(THREADS, pool, qp, vp, tau, out)
    err = np.abs(a - out.T).max() / np.abs(out).max()
    assert err < 1e-9, err
    t_pin = best(lambda: pin.abaInParallel(THREADS, pool, qp, vp, tau, out))
    return first - t_eng, t_eng / B * 1e6, t_pin / B * 1e6, err


def chain_urdf(N: int) -> str:
    links = "".join(
        f'<link name="l{i}"><inertial><origin xyz="0.5 0 0"/><mass value="1"/>'
        f'<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.09" iyz="0" izz="0.09"/></inertial></link>'
        for i in range(N + 1)
    )
    joints = "".join(
        f'<joint name="j{i:02d}" type="revolute"><parent link="l{i}"/><child link="l{i + 1}"/>'
        f'<origin xyz="{0.0 if i == 0 else 1.0} 0 0"/><axis xyz="0 {(i + 1) % 2} {i % 2}"/>'
        f'<limit lower="-3" upper="3" effort="1" velocity="1"/><dynamics damping="0.1"/></joint>'
        for i in range(N)
    )
    return f'<robot name="chain{N}">{links}{joints}</robot>'


def main(Ns):
    rng = np.random.default_rng(0)
    print(f"devices {jax.devices()}, pin {pin.__version__}, load {os.getloadavg()[0]:.1f}")
    print("\nforward dynamics, batch 4096, float64 (per state: µs)")
    print(f"{'robot':>8} {'compile s':>10} {'engine':>8} {'pinocchio':>10} {'ratio':>6} {'max rel err':>12}")
    for name, rel in (("UR5", "ur_description/urdf/ur5_robot.urdf"), ("xArm 7", "xarm_description/urdf/xarm7.urdf")):
        path = erd_path(rel)
        c, te, tp, err = compare(jl.multibody.from_urdf(path), pin.buildModelFromUrdf(path), 4096, rng)
        print(f"{name:>8} {c:10.1f} {te:8.2f} {tp:10.2f} {te / tp:6.1f} {err:12.1e}", flush=True)
    print(f"\nchains of N revolute joints, batch 1024 (per state: µs), load {os.getloadavg()[0]:.1f}")
    print(f"{'N':>4} {'compile s':>10} {'engine':>8} {'pinocchio':>10} {'ratio':>6}")
    for N in Ns:
        xml = chain_urdf(N)
        c, te, tp, _ = compare(jl.multibody.from_urdf(xml), pin.buildModelFromXML(xml), 1024, rng)
        print(f"{N:4d} {c:10.1f} {te:8.2f} {tp:10.2f} {te / tp:6.1f}", flush=True)


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [2, 4, 8, 16, 32])
