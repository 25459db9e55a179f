"""MJCF in (``jl.multibody.from_mjcf``), checked against MuJoCo itself: its mass matrix (``mj_fullM`` after
``mj_forward``) and its smooth forward dynamics ``qacc_smooth`` (no contacts, no limits), with zero controls.

MuJoCo's dynamics are ``M(q) q̈ = −c(q, q̇) + τ_passive``, from its own CRBA and RNE over the compiled tree, with the
armature on ``M``'s diagonal and ``τ_passive = −d q̇ − κ (q − q^s)``; the Robot's are the Euler–Lagrange equations
of ``L = T − V + Σ ½ a q̇² − ½ κ (q − q^s)²`` with the forces ``−d q̇``. The two are independent computations of the
same mechanics, so they agree to rounding.
"""

import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl
import jaxlagrange.multibody as mb

mujoco = pytest.importorskip("mujoco")


def _gym_asset(name: str) -> str:
    gymnasium = pytest.importorskip("gymnasium")
    return os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets", name)


def _mujoco_reference(m, qpos, qvel):
    """MuJoCo's dense mass matrix and ``qacc_smooth`` at each state (zero controls)."""
    d = mujoco.MjData(m)
    Ms, accs = [], []
    for q, v in zip(qpos, qvel):
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        if hasattr(d, "qM"):
            mujoco.mj_fullM(m, M, d.qM)  # MuJoCo 3
        else:
            mujoco.mj_fullM(m, d, M)  # MuJoCo 4
        Ms.append(M)
        accs.append(d.qacc_smooth.copy())
    return np.array(Ms), np.array(accs)


def _engine(robot, q, qdot):
    """The Robot's mass matrix and Euler–Lagrange accelerations at each state (one compiled program)."""
    both = jax.jit(jax.vmap(lambda q, v: (jl.mass_matrix(robot)(q, v, 0.0), jl.accelerations(robot)(q, v, 0.0))))
    return both(jnp.asarray(q), jnp.asarray(qdot))


def _relative(a, b) -> float:
    return float(np.abs(np.asarray(a) - b).max() / max(np.abs(b).max(), 1e-300))


def _assert_matches_mujoco(robot, m, qpos, qvel):
    """The Robot's mass matrix and accelerations equal MuJoCo's ``mj_fullM`` and ``qacc_smooth``, to 1e-10."""
    M_ref, acc_ref = _mujoco_reference(m, qpos, qvel)
    M, acc = _engine(robot, qpos, qvel)
    assert _relative(M, M_ref) < 1e-10
    assert _relative(acc, acc_ref) < 1e-10


def _random_states(m, rng, count):
    qpos = m.qpos0 + rng.uniform(-1.0, 1.0, (count, m.nq))
    qvel = rng.uniform(-2.0, 2.0, (count, m.nv))
    return qpos, qvel


def _joint_names(m):
    return [m.joint(j).name for j in np.argsort(m.jnt_qposadr)]


@pytest.mark.parametrize("asset", ["inverted_pendulum.xml", "reacher.xml"])
@pytest.mark.slow
def test_gymnasium_assets_match_mujoco(asset):
    """gymnasium's cart-pole (slide + hinge, damping) and reacher (two hinges with armature and damping, a welded
    fingertip, two slides with ``ref``): M = mj_fullM and the Euler–Lagrange q̈ = MuJoCo's qacc_smooth, at random
    states; the coordinates are MuJoCo's qpos, named after its joints, q0 = qpos0."""
    path = _gym_asset(asset)
    robot = mb.from_mjcf(path)
    m = mujoco.MjModel.from_xml_path(path)
    assert robot.coords == tuple(_joint_names(m))
    np.testing.assert_allclose(robot.q0, m.qpos0, rtol=0, atol=0)
    qpos, qvel = _random_states(m, np.random.default_rng(21), 6)
    _assert_matches_mujoco(robot, m, qpos, qvel)


TREE = """
<mujoco model="tree">
  <compiler angle="radian"/>
  <option gravity="0.3 -0.4 -9.6"/>
  <default><joint damping="0.05"/></default>
  <worldbody>
    <body name="base" pos="0 0 0.5" euler="0.1 0.2 0.3">
      <geom type="box" size=".1 .1 .1" mass="5"/>
      <body name="upper" pos="0.1 0.05 0" quat="0.9 0.1 0.3 0.2">
        <joint name="zeta" type="hinge" axis="0.3 1 0.2" pos="0.05 0 0.02" ref="0.4" stiffness="2" springref="0.1"
               armature="0.02" range="-1 1"/>
        <joint name="slide1" type="slide" axis="1 0.2 0" ref="0.05" armature="0.1" stiffness="3"/>
        <geom type="box" size=".05 .2 .03" pos="0.02 0.1 0" euler="0.3 0 0.5" mass="1.2"/>
        <body name="wrist" pos="0 0.3 0">
          <geom type="sphere" size=".04" pos="0.01 0 0.02" mass="0.3"/>
          <body name="hand" pos="0.02 0.05 0" euler="0 0.5 0">
            <joint name="h1" type="hinge" axis="0 0 1" pos="0 0.02 0"/>
            <joint name="h2" type="hinge" axis="1 0 0" pos="0.03 0 0" ref="-0.3"/>
            <geom type="capsule" fromto="0 0 0 0.1 0.02 0" size=".02" mass="0.4"/>
          </body>
        </body>
      </body>
      <body name="side" pos="-0.1 0 0" quat="1 0 1 0">
        <joint name="side" type="hinge" axis="0 1 0" pos="0 0 0.03" damping="0.2"/>
        <geom type="cylinder" size=".03 .1" pos="0 0 -0.1" mass="0.7"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.mark.slow
def test_general_tree_matches_mujoco():
    """A tree with what MuJoCo's kinematics can do and the Robot must carry over: a static body, hinges about axes
    through offset points with ``ref``, two joints in one body (hinge then slide, and two offset hinges), tilted
    axes, rotated body frames (one at pitch 90°, gimbal lock for roll–pitch–yaw), off-centre rotated inertias, a
    welded body on a moving one, siblings whose joint names sort against MuJoCo's body order, a joint named as its
    body, armature, springs about ``springref`` and damping, skew gravity. Every body frame equals MuJoCo's
    ``xpos``/``xmat``; M and q̈ equal mj_fullM and qacc_smooth."""
    robot = mb.from_mjcf(TREE)
    m = mujoco.MjModel.from_xml_string(TREE)
    assert robot.coords == tuple(_joint_names(m)) == ("zeta", "slide1", "h1", "h2", "side")
    qpos, qvel = _random_states(m, np.random.default_rng(3), 5)
    d = mujoco.MjData(m)
    for q in qpos[:2]:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        frames = robot.model.frames(jnp.asarray(q))
        for b in range(1, m.nbody):
            R, p = frames[robot.tree.links.index(m.body(b).name)]
            np.testing.assert_allclose(p, d.xpos[b], rtol=0, atol=1e-13)
            np.testing.assert_allclose(R, d.xmat[b].reshape(3, 3), rtol=0, atol=1e-13)
    _assert_matches_mujoco(robot, m, qpos, qvel)


FLOATING = """
<mujoco model="floating">
  <worldbody>
    <body name="torso" pos="0.1 0.2 1" quat="0.9 0.1 0.2 0.3">
      <freejoint name="root"/>
      <geom type="box" size=".2 .1 .05" pos="0.02 0 0.01" euler="0.2 0.1 0" mass="3"/>
      <body name="arm" pos="0.2 0 0">
        <joint name="shoulder" type="hinge" axis="0 1 0" pos="0.01 0 0" damping="0.1" armature="0.01"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size=".03" mass="0.5"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.mark.slow
def test_free_body_matches_mujoco():
    """A floating base (``<freejoint>``) carrying a damped hinge arm: MuJoCo's qvel (world linear, body angular
    velocity) maps to the quaternion rates ``quaṫ = ½ quat ⊗ (ω, 0)``; the constrained Euler–Lagrange q̈ (unit
    quaternion held by its multiplier), mapped back to ``(r̈, ω̇)``, equals MuJoCo's qacc_smooth. The state maps
    are inverse to each other, and q0 is qpos0 with the quaternion as (x, y, z, w)."""
    robot = mb.from_mjcf(FLOATING)
    m = mujoco.MjModel.from_xml_string(FLOATING)
    assert robot.coords == ("root.x", "root.y", "root.z", "root.qx", "root.qy", "root.qz", "root.qw", "shoulder")
    np.testing.assert_allclose(robot.q0, m.qpos0[[0, 1, 2, 4, 5, 6, 3, 7]], rtol=0, atol=0)
    rng = np.random.default_rng(7)
    qpos, qvel = _random_states(m, rng, 4)
    qpos[:, 3:7] /= np.linalg.norm(qpos[:, 3:7], axis=1, keepdims=True)
    _, acc_ref = _mujoco_reference(m, qpos, qvel)
    q, qdot = mb.state_from_mujoco(robot, qpos, qvel)
    back = mb.state_to_mujoco(robot, q, qdot)
    np.testing.assert_allclose(back[0], qpos, rtol=0, atol=1e-15)
    np.testing.assert_allclose(back[1], qvel, rtol=0, atol=1e-14)
    qddot = jax.jit(jax.vmap(jl.accelerations(robot), (0, 0, None)))(q, qdot, 0.0)
    _, _, acc = mb.state_to_mujoco(robot, q, qdot, qddot)
    assert _relative(acc, acc_ref) < 1e-10


PENDULUM = """
<mujoco model="pendulum">
  <compiler angle="radian"/>
  <option><flag {flag}/></option>
  <worldbody><body name="bob" pos="0 0 1">
    <joint name="swing" type="hinge" axis="0 1 0" pos="0 0 0.5" stiffness="3" springref="0.2" damping="0.4"/>
    <geom type="sphere" size=".1" mass="2"/>
  </body></worldbody>
  <actuator><motor joint="swing" gear="3"/></actuator>
</mujoco>
"""


@pytest.mark.parametrize("disabled", [None, "gravity", "spring", "damper"])
def test_pendulum_with_spring_damper_and_flags(disabled):
    """A ball (mass m, radius r) hung l = 0.5 below its pivot on a spring κ about q^s, damped by d, with a motor
    that exerts no force at zero control: q̈ = −(m g l sin q + κ (q − q^s) + d q̇) / (m l² + ⅖ m r²), and each of
    ``<flag gravity|spring|damper="disable">`` drops its term (all as MuJoCo's qacc_smooth)."""
    xml = PENDULUM.format(flag=f'{disabled}="disable"' if disabled else "")
    robot = mb.from_mjcf(xml.encode())
    m = mujoco.MjModel.from_xml_string(xml)
    q, v = np.array([[0.7]]), np.array([[0.3]])
    _, acc_ref = _mujoco_reference(m, q, v)
    acc = jl.accelerations(robot)(jnp.asarray(q[0]), jnp.asarray(v[0]), 0.0)
    mass, l, r, kappa, rest, d = 2.0, 0.5, 0.1, 3.0, 0.2, 0.4
    torque = {"gravity": mass * 9.81 * l * np.sin(0.7), "spring": kappa * (0.7 - rest), "damper": d * 0.3}
    closed = -sum(t for name, t in torque.items() if name != disabled) / (mass * l**2 + 0.4 * mass * r**2)
    np.testing.assert_allclose(acc[0], closed, rtol=1e-12)
    np.testing.assert_allclose(acc, acc_ref[0], rtol=1e-12)


SERVO = """
<mujoco model="servo">
  <option><flag actuation="{actuation}"/></option>
  <worldbody><body name="bob" pos="0 0 -0.5">
    <joint name="swing" type="hinge" axis="0 1 0" pos="0 0 0.5"/><geom type="sphere" size=".1" mass="2"/>
  </body></worldbody>
  <actuator>
    <motor name="rotor" joint="swing" gear="2" armature="0.5" damping="0.2"/>
    <position name="servo" joint="swing" kp="10"/>
  </actuator>
</mujoco>
"""


@pytest.mark.skipif(not hasattr(mujoco.MjModel, "actuator_armature"), reason="actuator armature: MuJoCo 4")
def test_actuator_rotor_and_servo():
    """An actuator's rotor (armature a, damping d, gear g) adds a g² to M and −d g² q̇ to the forces: for the ball
    pendulum, q̈ = −(m g l sin q + d g² q̇) / (m l² + ⅖ m r² + a g²). A position servo pulls at zero control, so it
    is refused, and with ignore_actuators=True the Robot is MuJoCo's model with actuation disabled."""
    with pytest.raises(ValueError, match=r"actuator 'servo' \(joint 'swing'\): a bias.*ignore_actuators=True"):
        mb.from_mjcf(SERVO.format(actuation="enable"))
    robot = mb.from_mjcf(SERVO.format(actuation="enable"), ignore_actuators=True)
    m = mujoco.MjModel.from_xml_string(SERVO.format(actuation="disable"))
    q, v = np.array([[0.7]]), np.array([[0.3]])
    M_ref, acc_ref = _mujoco_reference(m, q, v)
    M, acc = _engine(robot, q, v)
    mass, l, r, a, d, g = 2.0, 0.5, 0.1, 0.5, 0.2, 2.0
    inertia = mass * l**2 + 0.4 * mass * r**2 + a * g**2
    np.testing.assert_allclose(M[0, 0, 0], inertia, rtol=1e-12)
    np.testing.assert_allclose(acc[0, 0], -(mass * 9.81 * l * np.sin(0.7) + d * g**2 * 0.3) / inertia, rtol=1e-12)
    np.testing.assert_allclose(M, M_ref, rtol=1e-12)
    np.testing.assert_allclose(acc, acc_ref, rtol=1e-12)


def _body(inner: str, extra: str = "") -> str:
    return (
        f"<mujoco><worldbody><body name='b'>{inner}<geom size='.1' mass='1'/><body name='c' pos='0 0 1'>"
        f"<joint name='k' type='hinge'/><geom size='.1' mass='1'/></body></body></worldbody>{extra}</mujoco>"
    )


@pytest.mark.parametrize(
    ("xml", "message"),
    [
        (_body("<joint name='j' type='ball'/>"), "joint 'j': a ball joint"),
        (_body("<joint name='j' type='hinge' frictionloss='0.1'/>"), "joint 'j': frictionloss"),
        (_body("<joint name='j' type='free' damping='0.1'/>"), "joint 'j': damping on a free joint"),
        (
            _body("<joint name='j' type='hinge'/>", "<actuator><position name='servo' joint='j' kp='10'/></actuator>"),
            "actuator 'servo' (joint 'j'): a bias",
        ),
        (
            _body("<joint name='j' type='hinge'/>", "<equality><joint name='tie' joint1='j' joint2='k'/></equality>"),
            "<equality>",
        ),
        (
            _body(
                "<joint name='j' type='hinge'/>",
                "<tendon><fixed name='t' stiffness='1'><joint joint='j' coef='1'/></fixed></tendon>",
            ),
            "<tendon> 't': stiffness",
        ),
        ("<mujoco><worldbody><body name='b'>", "MuJoCo could not compile"),
        ("/no/such/model.xml", "no such file"),
        (3.0, "expected a path"),
    ],
)
def test_unsupported_or_bad_input_is_refused(xml, message):
    """What changes MuJoCo's smooth dynamics and is not modelled (ball joints, dry friction, free-joint damping,
    servos, equality constraints, tendons) and bad input (malformed XML, a missing file, a number) raise a
    ValueError that names the element."""
    with pytest.raises(ValueError) as info:
        mb.from_mjcf(xml)
    assert message in str(info.value)


def test_without_mujoco_the_error_says_how_to_install(monkeypatch):
    """Without MuJoCo (the optional ``[robots]`` extra), from_mjcf says what to install."""
    monkeypatch.setitem(sys.modules, "mujoco", None)  # `import mujoco` then raises ImportError
    with pytest.raises(ImportError, match=r'pip install "jaxlagrange\[robots\]"'):
        mb.from_mjcf(_body(""))


def test_body_rotations_survive_the_roll_pitch_yaw_origins():
    """Joint origins are roll–pitch–yaw (URDF's ``R = Rz(y) Ry(p) Rx(r)``): every rotation, at and near gimbal lock
    (``cos p`` from 1e-3 down to 0), comes back from its angles to rounding."""
    from jaxlagrange.multibody._mjcf import _rpy
    from jaxlagrange.multibody._spatial import rpy_matrix

    rng = np.random.default_rng(5)
    worst = 0.0
    for gap in [0.3, 1e-3, 1e-6, 1e-9, 1e-11, 1e-13, 1e-16, 0.0]:
        for _ in range(50):
            r, y = rng.uniform(-np.pi, np.pi, 2)
            R = rpy_matrix((r, rng.choice([-1.0, 1.0]) * (np.pi / 2 - gap), y))
            worst = max(worst, np.abs(rpy_matrix(_rpy(R)) - R).max())
    assert worst < 1e-14


def test_locked_joint_is_mujocos_model_held_at_that_angle():
    """Hinge 'j' held at qpos 0.4 (``lock``): the remaining joint's mass is MuJoCo's M[k, k] there, and its
    acceleration the k row of MuJoCo's ``M q̈ = −bias + passive`` with q̈_j = q̇_j = 0 (the held joint's reaction
    balances its own row), from mj_forward at that state."""
    xml = ("<mujoco><worldbody><body name='b'><joint name='j' type='hinge' axis='0 1 0' pos='0 0 .3' ref='.2' "
           "damping='.3' stiffness='2'/><geom size='.1' mass='1' pos='.2 0 0'/><body name='c' pos='0 0 1'>"
           "<joint name='k' type='hinge' axis='1 0 0' damping='.1'/><geom size='.1' mass='1' pos='0 .3 .1'/>"
           "</body></body></worldbody></mujoco>")  # fmt: skip
    m = mujoco.MjModel.from_xml_string(xml)
    robot = mb.from_mjcf(xml, lock={"j": 0.4})
    assert robot.coords == ("k",)
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = [0.4, -0.7], [0.0, 1.3]
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, M, d.qM) if hasattr(d, "qM") else mujoco.mj_fullM(m, d, M)
    expected = (-d.qfrc_bias[1] + d.qfrc_passive[1]) / M[1, 1]
    assert abs(expected) > 0.1  # gravity, the spin and the damping all act on k
    q, v = jnp.array([-0.7]), jnp.array([1.3])
    np.testing.assert_allclose(jl.mass_matrix(robot)(q, v, 0.0), [[M[1, 1]]], rtol=1e-12)
    np.testing.assert_allclose(jl.accelerations(robot)(q, v, 0.0), [expected], rtol=1e-10)
    with pytest.raises(ValueError, match="lock must be"):
        mb.from_mjcf(xml, lock={"nope": 0.0})
