"""Pinocchio's answers for tests/test_multibody.py, generated once and committed (reference.npz), so that CI needs
neither pin (≈180 MB of shared libraries) nor example-robot-data (a 131 MB wheel, 414 MB installed).

Run from the repository root with pin installed: ``python tests/data/multibody/make_reference.py``. The URDFs are
the ones bundled with jaxlagrange (``jl.multibody.bundled_urdf``), copied from example-robot-data.

For each robot, at random states: the mass matrix ``pin.crba`` (upper triangle filled in), forward dynamics with
the URDF's viscous damping ``pin.aba(q, v, −d·v)``, inverse dynamics ``pin.rnea(q, v, a)`` at random ``a``, and the
rank of the joint-torque regressor ``pin.computeJointTorqueRegressor`` stacked over many states (the number of
base parameters). Pinocchio's configuration is stored as it is: ``(cos θ, sin θ)`` for a continuous joint, and
``(x, y, z, q_x, q_y, q_z, q_w)`` with local velocities ``(v, ω)`` for the free-flyer root.
"""

from pathlib import Path

import jax
import numpy as np
import pinocchio as pin

import jaxlagrange as jl

jax.config.update("jax_enable_x64", True)  # the damping read from the URDF in float64, as the tests use it

HERE = Path(__file__).resolve().parent
CASES = {"ur5": ("ur5", False), "double_pendulum": ("double_pendulum", False),
         "double_pendulum_floating": ("double_pendulum", True)}  # fmt: skip


def random_configuration(model, rng):
    q = []
    for j in model.joints[1:]:
        if j.shortname() == "JointModelFreeFlyer":
            quat = rng.normal(size=4)
            q += list(rng.normal(size=3)) + list(quat / np.linalg.norm(quat))
        elif j.nq == 2:
            a = rng.uniform(-np.pi, np.pi)
            q += [np.cos(a), np.sin(a)]
        else:
            q.append(rng.uniform(-np.pi, np.pi))
    return np.array(q)


def main():
    rng = np.random.default_rng(20261218)
    out = {}
    for key, (name, floating) in CASES.items():
        path = jl.multibody.bundled_urdf(name)
        model = pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer()) if floating else pin.buildModelFromUrdf(path)
        data = model.createData()
        robot = jl.multibody.from_urdf(path, floating_base=floating)
        d = np.asarray(robot.damping, dtype=np.float64)
        # damping per velocity coordinate: the robot's, without the quaternion's fourth rate
        dv = np.concatenate([np.zeros(6), d[7:]]) if floating else d
        S = 6
        qs = np.stack([random_configuration(model, rng) for _ in range(S)])
        vs = rng.normal(size=(S, model.nv))
        a_rand = rng.normal(size=(S, model.nv))
        M, acc, tau = [], [], []
        for q, v, a in zip(qs, vs, a_rand):
            Mq = pin.crba(model, data, q)
            M.append(np.triu(Mq) + np.triu(Mq, 1).T)
            acc.append(pin.aba(model, data, q, v, -dv * v))
            tau.append(pin.rnea(model, data, q, v, a))
        Y = [pin.computeJointTorqueRegressor(model, data, random_configuration(model, rng), rng.normal(size=model.nv),
                                             rng.normal(size=model.nv)) for _ in range(40)]  # fmt: skip
        Y = np.concatenate(Y)
        s = np.linalg.svd(Y, compute_uv=False)
        rank = int(np.sum(s > 1e-9 * s[0]))
        out.update({f"{key}/q": qs, f"{key}/v": vs, f"{key}/M": np.stack(M), f"{key}/aba": np.stack(acc),
                    f"{key}/a": a_rand, f"{key}/rnea": np.stack(tau), f"{key}/rank": rank,
                    f"{key}/names": np.array(list(model.names)[1:])})  # fmt: skip
        print(f"{key}: nq={model.nq} nv={model.nv}, regressor rank {rank} of {Y.shape[1]} columns")
    np.savez_compressed(HERE / "reference.npz", **out)


if __name__ == "__main__":
    main()
