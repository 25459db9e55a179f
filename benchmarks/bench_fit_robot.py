"""A whole-robot identification by ``jl.fit``: every inertial parameter and the joint damping of an arm, from joint
positions alone under a logged torque, end to end with compilation. ``--robot ur5`` (the bundled UR5: 6 joints,
8 moving links, 80 inertial parameters and 6 dampings) or ``panda`` (example-robot-data's Panda, a benchmark extra,
its fingers locked: 7 joints).

Data: ``jl.simulate`` of the true robot (RK4 at ``dt``) under a multisine torque logged at every step (the input
of a torque-controlled arm, added to the gravity torque of the start configuration so that the arm swings about it
rather than falling), positions sampled every ``--every`` steps with Gaussian noise ``σ``. The fit starts from
every inertial parameter and damping 20 % off (``--off``), with the maximum-likelihood weights ``(1/σ², 0)``.

Checks: the number of determined directions equals the rank of the regressor stacked over the true states (plus
the dampings), and every base combination (the right singular vectors of that stacked regressor) lies within 3
standard errors of the truth.

    python benchmarks/bench_fit_robot.py [--robot ur5|panda] [--seconds 1.0] [--window 10] [--off 0.2]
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

import jaxlagrange as jl
import jaxlagrange.multibody as mb


def _panda():
    # example-robot-data's Panda (a benchmark extra), its fingers held shut: the 7 joints of the arm
    from importlib import metadata

    robots = metadata.distribution("example-robot-data").locate_file("cmeel.prefix/share/example-robot-data/robots")
    urdf = str(robots / "panda_description" / "urdf" / "panda.urdf")
    return mb.from_urdf(urdf, lock={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0})


# the robot and the configuration the excitation swings it about
ROBOTS = {
    "ur5": (lambda: mb.from_urdf(mb.bundled_urdf("ur5")), [0.0, -1.2, 1.0, -0.5, 0.8, 0.0]),
    "panda": (_panda, [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]),
}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--dt", type=float, default=2e-3)
    ap.add_argument("--every", type=int, default=5)
    ap.add_argument("--window", type=int, default=10)
    ap.add_argument("--sigma", type=float, default=1e-4)
    ap.add_argument("--off", type=float, default=0.2)
    ap.add_argument(
        "--robot", choices=sorted(ROBOTS), default="ur5", help="the bundled UR5, or example-robot-data's Panda"
    )
    args = ap.parse_args()
    print(f"load {os.getloadavg()[0]:.2f}, {os.cpu_count()} cores")
    t_start = time.perf_counter()

    load, q0 = ROBOTS[args.robot]
    base = load().with_actuators()
    links = [base.tree.links[i] for i in base.tree.bodies]
    n = len(base.coords)
    truth = {"inertials": base.inertials, "damping": jnp.linspace(0.2, 0.7, n)}

    def model(p):
        return base.with_inertials(p["inertials"]).with_damping(p["damping"])

    steps = round(args.seconds / args.dt)
    q0 = jnp.asarray(q0)
    tk = np.arange(steps) * args.dt
    rng = np.random.default_rng(0)
    freq, phase = rng.uniform(0.5, 3.0, (4, n)), rng.uniform(0, 2 * np.pi, (4, n))
    G = np.asarray(mb.regressor(base)(q0, jnp.zeros(n), jnp.zeros(n))) @ np.asarray(mb.inertial_vector(base))
    U = G + 2.0 * np.sin(2 * np.pi * freq[None] * tk[:, None, None] + phase[None]).sum(1)  # (steps, n)
    exact = jl.simulate(model(truth), q0, jnp.zeros(n), dt=args.dt, steps=steps, controls=U)
    assert bool(exact.ok), "the excitation made the simulation fail"
    keep = slice(None, None, args.every)
    q = np.asarray(exact.q[keep]) + args.sigma * rng.standard_normal(np.shape(exact.q[keep]))
    observed = jl.Trajectory(exact.t[keep], jnp.asarray(q), None)
    t_data = time.perf_counter() - t_start
    print(f"data: {observed.t.size} samples of {n} angles over {args.seconds} s ({t_data:.1f} s)")

    start = jax.tree_util.tree_map(lambda x: x * (1 + args.off), truth)
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        res = jl.fit(
            model, start, observed, dt=args.dt, controls=U, window=args.window, weights=(1 / args.sigma**2, 0.0)
        )
    print(
        f"fit: {res.steps} steps, converged {res.converged} ({res.convergence.reason}), continuity defect "
        f"{res.continuity_defect}, {res.wall_time:.1f} s with compilation"
    )

    # the regressor stacked over the true states (accelerations by central differences of the exact velocities,
    # saved at every step: no program of the actuated dynamics to compile): its rank (+ the dampings) is what the
    # motion can determine
    qdd = np.gradient(np.asarray(exact.qdot), args.dt, axis=0)
    qs, vs, qdds = np.asarray(exact.q[::5]), np.asarray(exact.qdot[::5]), qdd[::5]
    # per link (merge=False): its columns follow `links`, the parameters the fit estimates
    Y = np.asarray(jax.jit(jax.vmap(mb.regressor(base, merge=False)))(qs, vs, qdds)).reshape(-1, 10 * len(links))
    s = np.linalg.svd(Y, compute_uv=False)
    rank = int(np.sum(s > 1e-9 * s[0]))
    k = 10 * len(links) + n
    determined = k - res.null_space.shape[1]
    print(f"determined directions {determined}, regressor rank {rank} + {n} dampings = {rank + n}")
    _, _, Vt = np.linalg.svd(Y, full_matrices=False)
    theta = np.concatenate([np.asarray(truth["inertials"][name]) for name in links])
    z = []
    for v in Vt[:rank]:
        fn = lambda p, v=v: jnp.asarray(v) @ jnp.concatenate([p["inertials"][name] for name in links])  # noqa: E731
        z.append((float(fn(res.params)) - v @ theta) / res.stderr_of(fn))
    zd = (np.asarray(res.params["damping"]) - np.asarray(truth["damping"])) / np.asarray(res.stderr["damping"])
    print(f"base combinations: max |z| {np.max(np.abs(z)):.2f}; dampings: max |z| {np.max(np.abs(zd)):.2f}")
    print(f"end to end {time.perf_counter() - t_start:.1f} s")


if __name__ == "__main__":
    main()
