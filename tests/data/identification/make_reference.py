"""Pinocchio's answers for the torque identification of tests/test_identification.py, generated once and committed
(reference.npz), so that the test needs neither pin nor example-robot-data.

Run from the repository root with pin installed: ``python tests/data/identification/make_reference.py``.

On the bundled UR5 (``jl.multibody.bundled_urdf("ur5")``): ``N`` random states and accelerations, the joint-torque
regressor ``pin.computeJointTorqueRegressor`` stacked over them, torques ``τ = Y θ + noise`` with Pinocchio's own
inertial parameters ``θ`` (``Inertia.toDynamicParameters``), and the reference least squares by NumPy: the rank
(the number of base parameters), the least-norm solution's predicted torques, ``σ̂² = RSS/(N n − rank)``, and the
predicted torques with their standard errors ``σ̂ √diag(Y* (YᵀY)⁺ Y*ᵀ)`` at held-out states. Those are independent
of the order and frames of the parameter columns, so they compare with any regressor of the same robot.
"""

from pathlib import Path

import numpy as np
import pinocchio as pin

import jaxlagrange as jl

HERE = Path(__file__).resolve().parent
N, N_TEST, SIGMA = 60, 4, 0.05


def pin_q(model, angles):
    """Pinocchio's configuration of the joint angles: ``(cos θ, sin θ)`` for a continuous joint."""
    q, i = [], 0
    for j in model.joints[1:]:
        q += [np.cos(angles[i]), np.sin(angles[i])] if j.nq == 2 else [angles[i]]
        i += 1
    return np.array(q)


def stacked(model, data, q, v, a):
    return np.concatenate(
        [pin.computeJointTorqueRegressor(model, data, pin_q(model, q[i]), v[i], a[i]).copy() for i in range(len(q))]
    )


def main():
    model = pin.buildModelFromUrdf(jl.multibody.bundled_urdf("ur5"))
    data = model.createData()
    n = model.nv
    rng = np.random.default_rng(0)
    draw = lambda k: (rng.uniform(-np.pi, np.pi, (k, n)), rng.normal(0, 1.5, (k, n)), rng.normal(0, 3, (k, n)))  # noqa: E731
    q, v, a = draw(N)
    tq, tv, ta = draw(N_TEST)
    theta = np.concatenate([model.inertias[i].toDynamicParameters() for i in range(1, model.njoints)])
    Y = stacked(model, data, q, v, a)
    tau = (Y @ theta).reshape(N, n) + SIGMA * rng.standard_normal((N, n))
    sol, _, rank, _ = np.linalg.lstsq(Y, tau.ravel(), rcond=1e-10)
    rss = float(np.sum((Y @ sol - tau.ravel()) ** 2))
    sigma2 = rss / (Y.shape[0] - rank)
    Yt = stacked(model, data, tq, tv, ta)
    P = np.linalg.pinv(Y.T @ Y, rcond=1e-12)
    np.savez(
        HERE / "reference.npz",
        q=q, v=v, a=a, tau=tau, tau_hat=(Y @ sol).reshape(N, n), rank=rank, sigma2=sigma2,
        test_q=tq, test_v=tv, test_a=ta, test_tau_hat=(Yt @ sol).reshape(N_TEST, n),
        test_stderr=np.sqrt(sigma2 * np.einsum("ik,kl,il->i", Yt, P, Yt)).reshape(N_TEST, n),
    )  # fmt: skip
    print(f"rank {rank} of {Y.shape[1]}, σ̂² {sigma2:.4g}")


if __name__ == "__main__":
    main()
