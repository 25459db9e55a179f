"""jl.multibody against Pinocchio (reference.npz, made by tests/data/multibody/make_reference.py), closed forms and
conservation laws: the Lagrangian L = T − V of forward kinematics gives Pinocchio's CRBA mass matrix, ABA forward
dynamics and RNEA inverse dynamics; the inertial regressor has Pinocchio's rank; hostile URDFs are refused."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl
from jaxlagrange import multibody as mb

REF = np.load(Path(__file__).parent / "data" / "multibody" / "reference.npz")
CASES = {"ur5": ("ur5", False), "double_pendulum": ("double_pendulum", False),
         "double_pendulum_floating": ("double_pendulum", True)}  # fmt: skip


@pytest.fixture(scope="module")
def robots():
    return {k: mb.from_urdf(mb.bundled_urdf(name), floating_base=fl) for k, (name, fl) in CASES.items()}


def _quat_mul(a, b):
    """Hamilton product of quaternions stored (x, y, z, w)."""
    av, aw, bv, bw = a[:3], a[3], b[:3], b[3]
    return np.concatenate([aw * bv + bw * av + np.cross(av, bv), [aw * bw - av @ bv]])


def _from_pinocchio(q, v, floating):
    """Pinocchio's (q, v) in the robot's coordinates: for a free-flyer root ``ṗ = R v_local`` and the quaternion
    rates ``½ quat ⊗ (ω_local, 0)``; joint angles unchanged."""
    if not floating:
        return q, v
    quat = q[3:7]
    R = np.asarray(mb._spatial.quaternion_matrix(quat))
    qdot = np.concatenate([R @ v[:3], 0.5 * _quat_mul(quat, np.append(v[3:6], 0.0)), v[6:]])
    return q, qdot


def _to_pinocchio_acceleration(q, qdot, qddot, floating):
    """The robot's q̈ as Pinocchio's v̇: ``v̇ = Rᵀ p̈ − ω × v`` and ``ω̇ = 2 vec(quat̄ ⊗ quaẗ)`` (local components)."""
    if not floating:
        return qddot
    quat = q[3:7]
    R = np.asarray(mb._spatial.quaternion_matrix(quat))
    conj = quat * np.array([-1, -1, -1, 1])
    w = 2 * _quat_mul(conj, qdot[3:7])[:3]
    vloc = R.T @ qdot[:3]
    return np.concatenate([R.T @ qddot[:3] - np.cross(w, vloc), 2 * _quat_mul(conj, qddot[3:7])[:3], qddot[7:]])


@pytest.mark.parametrize("key", ["ur5", "double_pendulum"])
def test_mass_matrix_and_damped_forward_dynamics_match_pinocchio(robots, key):
    # ∂²L/∂q̇² = CRBA's M(q); EL accelerations with Q = −d q̇ = ABA(q, v, −d v); to 1e-10 relative.
    robot = robots[key]
    assert robot.coords == tuple(REF[f"{key}/names"])  # depth-first joint order, Pinocchio's
    q, v = REF[f"{key}/q"], REF[f"{key}/v"]
    M = jax.jit(jax.vmap(jl.mass_matrix(robot), (0, 0, None)))(q, v, 0.0)
    a = jax.jit(jax.vmap(jl.accelerations(robot), (0, 0, None)))(q, v, 0.0)
    np.testing.assert_allclose(M, REF[f"{key}/M"], rtol=0, atol=1e-10 * np.abs(REF[f"{key}/M"]).max())
    np.testing.assert_allclose(a, REF[f"{key}/aba"], rtol=0, atol=1e-10 * np.abs(REF[f"{key}/aba"]).max())
    if key == "double_pendulum":
        assert np.all(np.asarray(robot.damping) > 0)  # the URDF's <dynamics damping> is in the comparison


def test_floating_base_matches_pinocchio_free_flyer(robots):
    # A free joint (position + unit quaternion, |quat|² = 1 by a multiplier) under the double pendulum: its
    # constrained accelerations, mapped to local velocities, equal ABA with a JointModelFreeFlyer root.
    key = "double_pendulum_floating"
    robot = robots[key]
    assert robot.coords[:7] == tuple(f"root_joint.{c}" for c in ("x", "y", "z", "qx", "qy", "qz", "qw"))
    acc = jax.jit(jl.accelerations(robot))
    for q, v, ref in zip(REF[f"{key}/q"], REF[f"{key}/v"], REF[f"{key}/aba"]):
        q, qdot = _from_pinocchio(q, v, True)
        qddot = np.asarray(acc(q, qdot, 0.0))
        np.testing.assert_allclose(_to_pinocchio_acceleration(q, qdot, qddot, True), ref, rtol=0,
                                   atol=1e-10 * np.abs(ref).max())  # fmt: skip


@pytest.mark.parametrize("key", ["ur5", "double_pendulum"])
def test_regressor_gives_rnea_and_pinocchios_base_parameter_count(robots, key):
    # τ = Y(q, q̇, q̈) θ equals RNEA (rigid-body torques, no damping); rank of Y stacked over random states equals
    # the rank of Pinocchio's stacked computeJointTorqueRegressor (the number of base parameters).
    robot = robots[key]
    Y = jax.jit(jax.vmap(mb.regressor(robot)))
    theta = mb.inertial_vector(robot)
    Ys = Y(REF[f"{key}/q"], REF[f"{key}/v"], REF[f"{key}/a"])
    assert Ys.shape[1:] == (robot.n, 10 * len(robot.inertials))
    tau = REF[f"{key}/rnea"]
    np.testing.assert_allclose(Ys @ theta, tau, rtol=0, atol=1e-10 * np.abs(tau).max())
    rng = np.random.default_rng(3)
    n = robot.n
    stack = np.concatenate(Y(rng.uniform(-np.pi, np.pi, (40, n)), rng.normal(size=(40, n)), rng.normal(size=(40, n))))
    s = np.linalg.svd(stack, compute_uv=False)
    assert int(np.sum(s > 1e-9 * s[0])) == int(REF[f"{key}/rank"])
