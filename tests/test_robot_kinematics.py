"""Frames, inverse dynamics, limits, mimic and locked joints of jl.multibody robots, against closed forms, the
committed Pinocchio reference (tests/data/multibody/reference.npz) and the engine's autodiff of a hand-written
Lagrangian; tests/test_robots_pinocchio.py checks the same against a live Pinocchio where it is installed."""

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl
from jaxlagrange import multibody as mb

REF = np.load(Path(__file__).parent / "data" / "multibody" / "reference.npz")
L1, L2 = 0.7, 0.4


def _planar_arm(**kw):
    """Two links turning about z, link2 at (L1, 0, 0) of link1, and a massless tool frame at (L2, 0, 0) of link2."""
    I = np.diag([0.01, 0.02, 0.03])
    links = [mb.Link("base"), mb.Link("link1", 1.0, (0.3, 0, 0), I), mb.Link("link2", 0.5, (0.2, 0, 0), I),
             mb.Link("tool")]  # fmt: skip
    joints = [mb.Joint("a", "revolute", "base", "link1", axis=(0, 0, 1), lower=-1.0, upper=2.0, velocity=3.0),
              mb.Joint("b", "revolute", "link1", "link2", xyz=(L1, 0, 0), axis=(0, 0, 1), effort=7.0, **kw),
              mb.Joint("t", "fixed", "link2", "tool", xyz=(L2, 0, 0))]  # fmt: skip
    return links, joints


@pytest.fixture(scope="module")
def arm():
    return mb.assemble(*_planar_arm())


def test_tool_frame_placement_and_jacobian_are_the_planar_closed_form(arm):
    # p = (L1 cos a + L2 cos(a + b), L1 sin a + L2 sin(a + b), 0), R = Rz(a + b); ω = (0, 0, ȧ + ḃ)
    q = jnp.array([0.4, -1.1])
    R, p = mb.frame_placement(arm, "tool")(q)
    s = q[0] + q[1]
    np.testing.assert_allclose(p, [L1 * np.cos(q[0]) + L2 * np.cos(s), L1 * np.sin(q[0]) + L2 * np.sin(s), 0],
                               atol=1e-15)  # fmt: skip
    np.testing.assert_allclose(R, [[np.cos(s), -np.sin(s), 0], [np.sin(s), np.cos(s), 0], [0, 0, 1]], atol=1e-15)
    J = mb.frame_jacobian(arm, "tool")(q)
    expected = [[-L1 * np.sin(q[0]) - L2 * np.sin(s), -L2 * np.sin(s)], [L1 * np.cos(q[0]) + L2 * np.cos(s),
                L2 * np.cos(s)], [0, 0], [0, 0], [0, 0], [1, 1]]  # fmt: skip
    np.testing.assert_allclose(J, expected, atol=1e-15)


@pytest.mark.slow
def test_frame_jacobian_of_a_tumbling_free_body_is_its_velocity():
    # a free body's frame moves with ṗ (the rates of x, y, z) and ω = 2 vec(quaṫ ⊗ quat̄) in the world: the
    # Jacobian in the seven coordinate rates gives both, for rates tangent to |quat| = 1
    links = [mb.Link("world"), mb.Link("body", 1.0, inertia=np.eye(3)), mb.Link("tip")]
    joints = [mb.Joint("free", "free", "world", "body"), mb.Joint("t", "fixed", "body", "tip", xyz=(0.3, 0, 0))]
    robot = mb.assemble(links, joints)
    rng = np.random.default_rng(1)
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    rate = rng.normal(size=4)
    rate -= quat * (quat @ rate)  # on the tangent of |quat| = 1
    q, qdot = np.concatenate([rng.normal(size=3), quat]), np.concatenate([rng.normal(size=3), rate])
    # ω (world) = 2 vec(quaṫ ⊗ quat̄), the Hamilton product with quat̄ = (−v, w)
    av, aw, bv, bw = rate[:3], rate[3], -quat[:3], quat[3]
    omega = 2 * (aw * bv + bw * av + np.cross(av, bv))
    R, _ = mb.frame_placement(robot, "tip")(q)
    v_tip = qdot[:3] + np.cross(omega, np.asarray(R) @ [0.3, 0, 0])
    np.testing.assert_allclose(mb.frame_jacobian(robot, "tip")(q) @ qdot, np.concatenate([v_tip, omega]),
                               atol=1e-14)  # fmt: skip


def test_unknown_frame_is_refused_with_a_few_names(arm):
    with pytest.raises(ValueError, match="no frame named 'hand'.*'tool'"):
        mb.frame_jacobian(arm, "hand")
    with pytest.raises(ValueError, match=r"q must have shape \(2,\)"):
        mb.frame_placement(arm, "tool")(jnp.zeros(3))


@pytest.mark.slow
def test_inverse_dynamics_equals_pinocchios_rnea():
    # τ = M q̈ − f from the Euler–Lagrange terms equals RNEA (committed reference, Pinocchio offline)
    robot = mb.from_urdf(mb.bundled_urdf("ur5"))
    tau = jax.jit(jax.vmap(mb.inverse_dynamics(robot)))(REF["ur5/q"], REF["ur5/v"], REF["ur5/a"])
    np.testing.assert_allclose(tau, REF["ur5/rnea"], rtol=0, atol=1e-10 * np.abs(REF["ur5/rnea"]).max())


def test_limits_are_data_in_coords_order(arm):
    lim = arm.limits
    np.testing.assert_array_equal(lim.lower, [-1.0, -np.inf])
    np.testing.assert_array_equal(lim.upper, [2.0, np.inf])
    np.testing.assert_array_equal(lim.velocity, [3.0, np.inf])
    np.testing.assert_array_equal(lim.effort, [np.inf, 7.0])
    # limits do not act: the free motion is the same with and without them
    links, joints = _planar_arm()
    plain = mb.assemble(links, [mb.Joint(j.name, j.kind, j.parent, j.child, j.xyz, axis=j.axis) for j in joints])
    q, v = jnp.array([1.9, 0.3]), jnp.array([5.0, -1.0])
    np.testing.assert_array_equal(jl.accelerations(arm)(q, v, 0.0), jl.accelerations(plain)(q, v, 0.0))


K, B = -0.6, 0.25


@pytest.fixture(scope="module")
def coupled():
    return mb.assemble(*_planar_arm(mimic="a", multiplier=K, offset=B), mimic="couple")


@pytest.mark.slow
def test_mimic_joint_follows_its_leader_as_the_coupled_lagrangian(coupled):
    # q_b = K q_a + B: the coupled robot's dynamics are the Euler–Lagrange equations of L(q, q̇) = L_full(G q + b,
    # G q̇) (the engine's autodiff of that hand-written L, independent of the Newton–Euler composition)
    assert coupled.coords == ("a",)
    full = mb.assemble(*_planar_arm(mimic="a", multiplier=K, offset=B), mimic="independent")
    assert full.coords == ("a", "b")

    def L(q, qd, t):
        return full.lagrangian(jnp.array([q[0], K * q[0] + B]), jnp.array([qd[0], K * qd[0]]), t)

    q, v = jnp.array([0.3]), jnp.array([-0.8])
    np.testing.assert_allclose(jl.mass_matrix(coupled)(q, v, 0.0), jl.mass_matrix(L)(q, v, 0.0), rtol=1e-13)
    np.testing.assert_allclose(jl.accelerations(coupled)(q, v, 0.0), jl.accelerations(L)(q, v, 0.0), rtol=1e-12)
    # the tool frame sits where the full robot puts it with b = K a + B
    tool_full = mb.frame_placement(full, "tool")(jnp.array([0.3, K * 0.3 + B]))[1]
    np.testing.assert_allclose(mb.frame_placement(coupled, "tool")(q)[1], tool_full, atol=1e-15)
    # the regressor's torques are the inverse dynamics of the coupled model
    a = jnp.array([1.3])
    np.testing.assert_allclose(mb.regressor(coupled)(q, v, a) @ mb.inertial_vector(coupled),
                               mb.inverse_dynamics(coupled)(q, v, a), rtol=1e-12)  # fmt: skip


def test_mimic_damping_and_limits_are_in_the_reduced_coordinates():
    # −d_b q̇_b on q_b = K q_a does the virtual work of −K² d_b q̇_a on q_a
    links, joints = _planar_arm(mimic="a", multiplier=K, damping=0.5)
    robot = mb.assemble(links, [dataclasses.replace(joints[0], damping=0.2), *joints[1:]])
    np.testing.assert_allclose(robot.damping, [0.2 + K**2 * 0.5])
    np.testing.assert_array_equal(robot.limits.lower, [-1.0])


def test_a_locked_joint_leaves_the_rest_of_the_mass_matrix():
    # fixing b at 0.7 removes its row and column: M_locked(a) = M_full(a, 0.7)[a, a], and at rest the gravity-free
    # bias vanishes the same way
    full = mb.assemble(*_planar_arm())
    locked = mb.assemble(*_planar_arm(), lock={"b": 0.7})
    assert locked.coords == ("a",)
    q = jnp.array([0.3])
    M = jl.mass_matrix(full)(jnp.array([0.3, 0.7]), jnp.zeros(2), 0.0)
    np.testing.assert_allclose(jl.mass_matrix(locked)(q, jnp.zeros(1), 0.0), M[:1, :1], rtol=1e-14)
    np.testing.assert_allclose(mb.frame_placement(locked, "tool")(q)[1],
                               mb.frame_placement(full, "tool")(jnp.array([0.3, 0.7]))[1], atol=1e-15)  # fmt: skip


@pytest.mark.parametrize("lock, match", [({"zz": 1.0}, "no joint named"), ({"t": 0.0}, "only revolute"),
                                         ({"b": float("nan")}, "finite"), ([("b", 1.0)], "mapping")])  # fmt: skip
def test_bad_lock_is_refused(lock, match):
    with pytest.raises(ValueError, match=match):
        mb.assemble(*_planar_arm(), lock=lock)


def test_bad_mimic_is_refused():
    with pytest.raises(ValueError, match="mimic must be one of"):
        mb.assemble(*_planar_arm(), mimic="yes")
    with pytest.raises(ValueError, match="mimics 'zz'"):
        mb.assemble(*_planar_arm(mimic="zz"))
    with pytest.raises(ValueError, match="cycle"):
        links, joints = _planar_arm(mimic="a")
        joints[0] = dataclasses.replace(joints[0], mimic="b")
        mb.assemble(links, joints)
