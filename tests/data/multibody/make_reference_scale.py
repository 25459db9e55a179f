"""Pinocchio's answers for tests/test_multibody_tree.py (the loops over the links at scale), generated once and
committed (reference_scale.npz), so that CI needs neither pin nor example-robot-data.

Run from the repository root with pin installed: ``python tests/data/multibody/make_reference_scale.py``.

- ``chain64``: the serial chain of 64 revolute joints of ``tests/helpers.chain_urdf``: at random states the mass
  matrix ``pin.crba`` (upper triangle mirrored) and the damped forward dynamics ``pin.aba(q, v, −d·v)``.
- ``talos``: example-robot-data's Talos (``talos_full_v2.urdf``) with a free-flyer root and its mimic joints read
  as independent joints (Pinocchio's default reading): the damped ``pin.aba(q, v, −d·v)`` at random states, Pinocchio's
  configuration as it is (``(x, y, z, q_x, q_y, q_z, q_w)``, local velocities ``(v, ω)``), and the joint names.
"""

import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pinocchio as pin

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))
from helpers import chain_urdf  # noqa: E402


def main():
    rng = np.random.default_rng(64)
    out = {}
    model = pin.buildModelFromXML(chain_urdf(64))
    data = model.createData()
    q = rng.uniform(-np.pi, np.pi, (3, model.nq))
    v = rng.normal(size=(3, model.nv))
    d = 0.1 * np.ones(model.nv)
    M, a = [], []
    for qi, vi in zip(q, v):
        Mi = pin.crba(model, data, qi)
        M.append(np.triu(Mi) + np.triu(Mi, 1).T)
        a.append(pin.aba(model, data, qi, vi, -d * vi).copy())
    out.update({"chain64/q": q, "chain64/v": v, "chain64/M": np.array(M), "chain64/aba": np.array(a)})

    dist = metadata.distribution("example-robot-data")
    path = dist.locate_file("cmeel.prefix/share/example-robot-data/robots/talos_data/robots/talos_full_v2.urdf")
    model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
    data = model.createData()
    qs, vs, accs = [], [], []
    for _ in range(3):
        qi = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
        vi = rng.normal(size=model.nv)
        qs.append(qi), vs.append(vi), accs.append(pin.aba(model, data, qi, vi, -model.damping * vi).copy())
    out.update({"talos/q": np.array(qs), "talos/v": np.array(vs), "talos/aba": np.array(accs),
                "talos/names": np.array(list(model.names[2:]))})  # fmt: skip
    np.savez_compressed(HERE / "reference_scale.npz", **out)


if __name__ == "__main__":
    main()
