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
@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
@pytest.mark.parametrize("key", ["ur5", "double_pendulum"])
def test_regressor_gives_rnea_and_pinocchios_base_parameter_count(robots, key):
    # τ = Y(q, q̇, q̈) θ equals RNEA (rigid-body torques, no damping); rank of Y stacked over random states equals
    # the rank of Pinocchio's stacked computeJointTorqueRegressor (the number of base parameters).
    robot = robots[key]
    Y = jax.jit(jax.vmap(mb.regressor(robot)))
    theta = mb.inertial_vector(robot)
    rng = np.random.default_rng(3)
    n = robot.n
    # the reference states and 40 random ones in one batch (one compile)
    qs = np.concatenate([REF[f"{key}/q"], rng.uniform(-np.pi, np.pi, (40, n))])
    vs = np.concatenate([REF[f"{key}/v"], rng.normal(size=(40, n))])
    accs = np.concatenate([REF[f"{key}/a"], rng.normal(size=(40, n))])
    Ys = np.asarray(Y(qs, vs, accs))
    assert Ys.shape[1:] == (robot.n, 10 * robot.n)  # one body per moving joint (fixed links merged), Pinocchio's
    tau = REF[f"{key}/rnea"]
    np.testing.assert_allclose(Ys[: len(tau)] @ theta, tau, rtol=0, atol=1e-10 * np.abs(tau).max())
    s = np.linalg.svd(np.concatenate(Ys[len(tau) :]), compute_uv=False)
    assert int(np.sum(s > 1e-9 * s[0])) == int(REF[f"{key}/rank"])


# --- URDF parsing: hostile and malformed files ----------------------------------------------------------------

LAUGHS = """<?xml version="1.0"?>
<!DOCTYPE lolz [
 <!ENTITY lol "lol">
 <!ENTITY lol1 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
 <!ENTITY lol2 "&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;">
 <!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">
 <!ENTITY lol4 "&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;">
 <!ENTITY lol5 "&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;">
 <!ENTITY lol6 "&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;">
 <!ENTITY lol7 "&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;">
 <!ENTITY lol8 "&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;">
 <!ENTITY lol9 "&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;">
]>
<robot name="&lol9;"><link name="a"/></robot>"""

EXTERNAL = """<?xml version="1.0"?>
<!DOCTYPE robot [<!ENTITY secret SYSTEM "file:///etc/passwd">]>
<robot name="r"><link name="&secret;"/></robot>"""


def _urdf(joint_xml, links=("base", "arm")):
    body = "".join(f'<link name="{n}"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" '
                   f'izz="1"/></inertial></link>' for n in links)  # fmt: skip
    return f'<robot name="r">{body}{joint_xml}</robot>'


def test_billion_laughs_and_external_entities_are_refused_before_parsing(tmp_path):
    # Entity declarations never reach the parser: refused at once (no 10⁹-fold expansion, no file read).
    import time

    path = tmp_path / "laughs.urdf"
    path.write_text(LAUGHS)
    for source in (LAUGHS, path, str(path), EXTERNAL, EXTERNAL.encode()):
        t0 = time.perf_counter()
        with pytest.raises(ValueError, match="DOCTYPE or ENTITY"):
            mb.from_urdf(source)
        assert time.perf_counter() - t0 < 1.0


@pytest.mark.parametrize(
    "xml, match",
    [
        ("<robot><link name='a'>", "malformed XML"),
        ("<model/>", "expected <robot>"),
        (_urdf('<joint name="j" type="revolute"><parent link="base"/><child link="arm"/><mimic joint="k"/></joint>'),
         "joint 'j' mimics 'k'"),
        (_urdf('<joint name="j" type="planar"><parent link="base"/><child link="arm"/></joint>'), "'planar'"),
        (_urdf('<joint name="j" type="screw"><parent link="base"/><child link="arm"/></joint>'), "unknown type"),
        (_urdf('<joint name="j" type="revolute"><parent link="base"/><child link="hand"/></joint>'), "'hand'"),
        (_urdf('<joint name="j" type="revolute"><parent link="base"/></joint>'), "missing <child"),
        (_urdf('<joint name="j" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 0"/></joint>'),
         "<axis>"),
        (_urdf('<joint name="j" type="revolute"><parent link="base"/><child link="arm"/><origin xyz="0 nan 0"/>'
               "</joint>"), "finite"),
        (_urdf('<joint name="j" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 0 0"/>'
               "</joint>"), "nonzero"),
        (_urdf(""), "one root"),
        (_urdf('<joint name="j" type="fixed"><parent link="base"/><child link="arm"/></joint>'), "no moving joint"),
        (_urdf('<joint name="j" type="revolute"><parent link="base"/><child link="arm"/><dynamics damping="-1"/>'
               "</joint>"), "damping"),
        ("/no/such/file.urdf", "no such file"),
    ],
)  # fmt: skip
def test_malformed_or_unsupported_urdf_is_refused_naming_the_element(xml, match):
    with pytest.raises(ValueError, match=match):
        mb.from_urdf(xml)


def test_urdf_reads_origins_axes_inertial_frames_and_damping():
    # A prismatic joint along a tilted axis under a revolute one, with a rotated <inertial> frame: the mass
    # matrix at q = 0 is the closed form [[I_zz + m x_c², ·], [·, m]] of a point offset plus a slider.
    xml = _urdf(
        '<joint name="hinge" type="continuous"><parent link="base"/><child link="arm"/><axis xyz="0 0 2"/>'
        '<dynamics damping="0.3" friction="1"/></joint>'
        '<joint name="slide" type="prismatic"><parent link="arm"/><child link="tip"/><origin xyz="1 0 0"/>'
        '<axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="5" velocity="2"/></joint>',
        links=("base", "arm"),
    ).replace("</robot>", '<link name="tip"><inertial><origin xyz="0 0 0" rpy="0 0 1.5707963267948966"/>'
              '<mass value="2"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.2" iyz="0" izz="0.3"/></inertial>'
              "</link></robot>")  # fmt: skip
    robot = mb.from_urdf(xml)
    assert robot.coords == ("hinge", "slide")
    np.testing.assert_allclose(robot.damping, [0.3, 0.0])
    # the tip's rotated inertia: ixx and iyy swap under a quarter turn about z
    np.testing.assert_allclose(robot.inertials["tip"][4:], [0.2, 0, 0.1, 0, 0, 0.3], atol=1e-15)
    M = np.asarray(jl.mass_matrix(robot)(jnp.zeros(2), jnp.zeros(2), 0.0))
    # the arm's izz = 1; the tip (m = 2) at distance 1 on the hinge axis' lever, sliding along y (the hinge's
    # tangent direction at q = 0): coupling m·1
    np.testing.assert_allclose(M, [[1.0 + 0.3 + 2 * 1.0, 2.0], [2.0, 2.0]], atol=1e-14)


# --- inertial parameters as data ------------------------------------------------------------------------------


def test_new_inertials_do_not_recompile_and_change_the_dynamics(robots):
    robot = robots["double_pendulum"]
    traces = []

    @jax.jit
    def acc(r, q, v):
        traces.append(1)
        return jl.accelerations(r)(q, v, 0.0)

    q, v = jnp.array([0.3, -0.2]), jnp.array([0.1, 0.4])
    a1 = acc(robot, q, v)
    theta = mb.inertial_vector(robot)
    heavier = robot.with_inertials(theta.at[10:].multiply(3.0))  # the second link 3× heavier: θ scales
    a2 = acc(heavier, q, v)
    a3 = acc(robot.with_inertials({"link2": 3.0 * robot.inertials["link2"]}), q, v)
    assert len(traces) == 1
    assert not np.allclose(a1, a2)
    np.testing.assert_allclose(a2, a3, rtol=1e-14)
    np.testing.assert_allclose(mb.inertial_vector(heavier), theta.at[10:].multiply(3.0))
    with pytest.raises(ValueError, match="no moving link"):
        robot.with_inertials({"base_link": theta[:10]})  # welded to the world: no parameters
    with pytest.raises(ValueError, match="shape"):
        robot.with_inertials(theta[:5])


def test_log_cholesky_round_trip_and_physical_consistency():
    # φ → θ is always physical (pseudo-inertia J ≻ 0: m > 0, triangle inequalities of the principal moments);
    # θ → φ → θ and φ → θ → φ are the identity (Rucker & Wensing 2022).
    rng = np.random.default_rng(5)
    for phi in rng.normal(size=(20, 10)):
        theta = mb.log_cholesky_to_inertial(phi)
        m, c = float(theta[0]), np.asarray(theta[1:4]) / float(theta[0])
        I = np.asarray(mb._model._inertia_matrix(theta))
        Ic = I - m * (c @ c * np.eye(3) - np.outer(c, c))
        e = np.linalg.eigvalsh(Ic)
        assert m > 0 and e[0] > 0 and e[0] + e[1] >= e[2] * (1 - 1e-12)
        np.testing.assert_allclose(mb.inertial_to_log_cholesky(theta), phi, rtol=1e-9, atol=1e-9)
    theta = mb.inertial_parameters(2.5, (0.1, -0.2, 0.3), np.diag([0.3, 0.4, 0.5]))
    np.testing.assert_allclose(mb.log_cholesky_to_inertial(mb.inertial_to_log_cholesky(theta)), theta, rtol=1e-12)
    with pytest.raises(ValueError, match="not a physical body"):
        mb.inertial_to_log_cholesky(mb.inertial_parameters(1.0, (0, 0, 0), np.diag([1.0, 1.0, 3.0])))


# --- closed loops and free bodies -----------------------------------------------------------------------------

A, B, C, D = 0.4, 1.0, 0.8, 1.1  # crank, coupler, rocker, ground (Grashof crank-rocker)
MASS = (1.0, 0.6, 0.8)


def _rod(name, m, l):
    return mb.Link(name, m, (l / 2, 0.0, 0.0), np.diag([1e-3, m * l * l / 12, m * l * l / 12]))


def four_bar():
    # Plane x–z, joints about −y (a positive angle turns x towards +z), gravity −z; cut at the coupler–rocker pin.
    ax = (0.0, -1.0, 0.0)
    links = [mb.Link("ground"), _rod("crank", MASS[0], A), _rod("coupler", MASS[1], B), _rod("rocker", MASS[2], C)]
    joints = [
        mb.Joint("j1_crank", "revolute", "ground", "crank", axis=ax),
        mb.Joint("j2_coupler", "revolute", "crank", "coupler", xyz=(A, 0, 0), axis=ax),
        mb.Joint("j3_rocker", "revolute", "ground", "rocker", xyz=(D, 0, 0), axis=ax),
    ]
    robot = mb.assemble(links, joints)
    return mb.close_loop(robot, "coupler", "rocker", point_a=(B, 0, 0), point_b=(C, 0, 0),
                         directions=[(1, 0, 0), (0, 0, 1)])  # fmt: skip


def closed_form_angles(t2):
    """Absolute coupler and rocker angles of the crank angle θ₂: C on the circles |C − B| = b and |C − D| = c
    (the upper branch), B = a(cos θ₂, sin θ₂)."""
    bx, bz = A * jnp.cos(t2), A * jnp.sin(t2)
    ex, ez = D - bx, -bz
    e = jnp.sqrt(ex**2 + ez**2)
    alpha = jnp.arccos((B**2 + e**2 - C**2) / (2 * B * e))
    t3 = jnp.arctan2(ez, ex) + alpha
    cx, cz = bx + B * jnp.cos(t3), bz + B * jnp.sin(t3)
    return t3, jnp.arctan2(cz, cx - D)


def closed_form_lagrangian(s, sdot, t):
    """The one-degree-of-freedom L(θ₂, θ̇₂) of uniform rods: T = Σ ½ m v_c² + ½ (m l²/12) ω², V = Σ m g z_c."""
    def centres(t2):
        t3, t4 = closed_form_angles(t2)
        b = jnp.array([A * jnp.cos(t2), A * jnp.sin(t2)])
        centre3 = jnp.array([D, 0.0]) + 0.5 * C * jnp.array([jnp.cos(t4), jnp.sin(t4)])
        centres = jnp.stack([0.5 * b, b + 0.5 * B * jnp.array([jnp.cos(t3), jnp.sin(t3)]), centre3])
        return centres, jnp.stack([t2, t3, t4])

    (P, ang), (Pd, angd) = jax.jvp(centres, (s[0],), (sdot[0],))
    m, l = jnp.array(MASS), jnp.array([A, B, C])
    T = 0.5 * jnp.sum(m * jnp.sum(Pd**2, axis=1)) + 0.5 * jnp.sum(m * l**2 / 12 * angd**2)
    return T - 9.81 * jnp.sum(m * P[:, 1])


@pytest.mark.slow
def test_four_bar_linkage_matches_its_closed_form():
    # Loop closure by multipliers: at states on the loop, the constrained accelerations of the 3-joint tree give the
    # 1-DOF closed-form EOM's θ̈₂, and the coupler's and rocker's θ̈ = θ''(θ₂) θ̇₂² + θ'(θ₂) θ̈₂ of the closed form.
    robot = four_bar()
    assert robot.m == 2
    acc = jax.jit(jax.vmap(jl.accelerations(robot), (0, 0, None)))
    acc_ref = jax.jit(jax.vmap(jl.accelerations(closed_form_lagrangian), (0, 0, None)))
    t2 = jnp.linspace(-2.5, 2.8, 5)
    w2 = jnp.linspace(1.5, -0.7, 5)
    (t3, t4), (w3, w4) = jax.vmap(lambda s, w: jax.jvp(closed_form_angles, (s,), (w,)))(t2, w2)
    q, v = jnp.stack([t2, t3 - t2, t4], 1), jnp.stack([w2, w3 - w2, w4], 1)
    assert np.max(np.abs(jax.vmap(robot.constraints, (0, None))(q, 0.0))) < 1e-14
    a = acc(q, v, 0.0)
    a2 = acc_ref(t2[:, None], w2[:, None], 0.0)[:, 0]
    np.testing.assert_allclose(a[:, 0], a2, rtol=1e-10)

    def second_derivative(s, w, sdd):
        # d²/dt² of the closed-form angles along θ₂(t): the jvp of the velocity map along (θ̇₂, θ̈₂)
        def rates(s, w):
            return jax.jvp(closed_form_angles, (s,), (w,))[1]

        return jax.jvp(rates, (s, w), (w, sdd))[1]

    a3, a4 = jax.jit(jax.vmap(second_derivative))(t2, w2, a2)
    np.testing.assert_allclose(a[:, 1], a3 - a2, rtol=0, atol=1e-10 * np.abs(a).max())
    np.testing.assert_allclose(a[:, 2], a4, rtol=0, atol=1e-10 * np.abs(a).max())


def free_body():
    c, Ic, m = np.array([0.1, -0.2, 0.05]), np.diag([0.2, 0.5, 0.9]), 1.7
    robot = mb.assemble([mb.Link("world"), mb.Link("body", m, c, Ic)],
                        [mb.Joint("float", "free", "world", "body")], gravity=(0, 0, 0))  # fmt: skip

    def momenta(q, qdot):
        """Linear momentum m v_c and angular momentum about the origin m p_c × v_c + R I_c Rᵀ ω, from world-frame
        kinematics (``Model.frames`` and its jvp, not the Lagrangian's recursion)."""

        def fk(q):
            R, p = robot.model.frames(q)[1]
            return R, p + R @ c

        (R, pc), (Rd, vc) = jax.jvp(fk, (q,), (qdot,))
        W = Rd @ R.T
        w = jnp.array([W[2, 1], W[0, 2], W[1, 0]])
        return m * vc, m * jnp.cross(pc, vc) + R @ Ic @ R.T @ w

    return robot, momenta


@pytest.mark.slow
def test_free_body_conserves_momentum_and_angular_momentum():
    # A free asymmetric body (COM off the link origin) without gravity: d/dt of the linear momentum and of the
    # angular momentum along (q̇, q̈) vanish at random states on |quat| = 1.
    robot, momenta = free_body()
    assert robot.coords[3:] == ("float.qx", "float.qy", "float.qz", "float.qw") and robot.m == 1
    rng = np.random.default_rng(7)
    quats = rng.normal(size=(6, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    qs = np.concatenate([rng.normal(size=(6, 3)), quats], 1)
    ws = rng.normal(size=(6, 3)) * 3
    vs = np.stack([np.concatenate([rng.normal(size=3), 0.5 * _quat_mul(qq, np.append(w, 0.0))]) for qq, w in
                   zip(quats, ws)])  # fmt: skip
    a = jax.jit(jax.vmap(jl.accelerations(robot), (0, 0, None)))(qs, vs, 0.0)
    P, H = jax.vmap(momenta)(qs[:1], vs[:1])
    dP, dH = jax.jit(jax.vmap(lambda q, v, a: jax.jvp(momenta, (q, v), (v, a))[1]))(qs, vs, a)
    assert np.abs(dP).max() < 1e-12 and np.abs(dH).max() < 1e-11
    assert np.abs(H).max() > 0.1


@pytest.mark.slow
def test_free_body_tumble_keeps_momenta_over_a_simulation():
    # Tumbling near the intermediate axis, RK4 with the quaternion projected on |quat| = 1: momentum and angular
    # momentum stay constant over 2000 steps.
    robot, momenta = free_body()
    quat = np.array([0.1, 0.2, -0.3, 0.9])
    quat /= np.linalg.norm(quat)
    w_body = np.array([0.05, 4.0, 0.1])
    v0 = np.concatenate([[0.3, -0.1, 0.2], 0.5 * _quat_mul(quat, np.append(w_body, 0.0))])
    q0 = np.concatenate([[0.0, 0.0, 0.0], quat])
    traj = jl.simulate(robot, q0, v0, dt=1e-3, steps=2000, save_every=200, fast_math=False)
    assert bool(np.all(traj.ok))
    P, H = jax.jit(jax.vmap(momenta))(traj.q, traj.qdot)
    np.testing.assert_allclose(P, np.broadcast_to(P[0], P.shape), atol=1e-10)
    np.testing.assert_allclose(H, np.broadcast_to(H[0], H.shape), atol=1e-8 * np.abs(H[0]).max())
    np.testing.assert_allclose(np.linalg.norm(traj.q[:, 3:], axis=1), 1.0, atol=1e-12)
    assert np.ptp(traj.q[:, 3:]) > 0.5  # it turned


@pytest.mark.slow
def test_forward_mode_derivative_rule_agrees_with_plain_autodiff(robots):
    # The Lagrangian's custom derivative rule (forward tangents, for XLA:CPU's sake) against plain reverse-mode
    # autodiff of the same function Tree.lagrangian: ∂L/∂q, ∂L/∂q̇, ∂L/∂θ, ∂L/∂g and M = ∂²L/∂q̇².
    robot = robots["double_pendulum_floating"]
    model, tree = robot.model, robot.tree
    theta = tuple(model.inertials[tree.links[i]] for i in tree.bodies)
    rng = np.random.default_rng(11)
    q, v = jnp.asarray(rng.normal(size=robot.n)), jnp.asarray(rng.normal(size=robot.n))

    def with_rule(th, g, q, v):
        return model.__class__(tree, {tree.links[i]: x for i, x in zip(tree.bodies, th)}, g)(q, v, 0.0)

    def plain(th, g, q, v):
        return tree.lagrangian(th, g, q, v)

    for argnums in range(4):
        a = jax.jit(jax.grad(with_rule, argnums))(theta, model.gravity, q, v)
        b = jax.jit(jax.grad(plain, argnums))(theta, model.gravity, q, v)
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)
    M1 = jax.jit(jax.hessian(with_rule, 3))(theta, model.gravity, q, v)
    M2 = jax.jit(jax.hessian(plain, 3))(theta, model.gravity, q, v)
    np.testing.assert_allclose(M1, M2, rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_actuated_joints_take_the_controls_input(robots):
    # with_actuators: Q(q, q̇, t, u) = −d q̇ + S u, so the input matrix of the linearization about the hanging rest
    # state is B = [0; M⁻¹ S] (state_space with x = (q, q̇)), here with only the elbow (second joint) driven.
    robot = robots["double_pendulum"].with_actuators(["joint2"])
    q = jnp.zeros(2)
    Q = robot.forces(q, jnp.array([1.0, 2.0]), 0.0, jnp.array([0.7]))
    np.testing.assert_allclose(Q, -np.asarray(robot.damping) * np.array([1.0, 2.0]) + np.array([0.0, 0.7]))
    _, Bm = jl.state_space(robot, q, jnp.zeros(2), jnp.zeros(1))
    M = np.asarray(jl.mass_matrix(robot.lagrangian)(q, jnp.zeros(2), 0.0))
    np.testing.assert_allclose(Bm[2:, 0], np.linalg.solve(M, [0.0, 1.0]), rtol=1e-10)
    np.testing.assert_allclose(Bm[:2], 0.0, atol=1e-14)
    with pytest.raises(ValueError, match="no coordinate"):
        robots["double_pendulum"].with_actuators(["elbow"])


def _random_tree(rng):
    """Seven links on random parents: revolute, prismatic, fixed and continuous joints, tilted origins and axes,
    off-centre masses with full inertia tensors."""
    links, joints = [mb.Link("base")], []
    kinds = ("revolute", "prismatic", "fixed", "continuous")
    for i in range(1, 8):
        A = rng.normal(size=(3, 3))
        links.append(mb.Link(f"l{i}", mass=rng.uniform(0.5, 2.0), com=0.2 * rng.normal(size=3),
                             inertia=A @ A.T + 0.1 * np.eye(3)))  # fmt: skip
        joints.append(mb.Joint(f"j{i}", kinds[i % 4], links[rng.integers(0, i)].name, f"l{i}",
                               xyz=0.3 * rng.normal(size=3), rpy=rng.normal(size=3),
                               axis=rng.normal(size=3) if i % 2 else (0.0, 0.0, 1.0)))  # fmt: skip
    return mb.assemble(links, joints, gravity=(0.3, -1.0, -9.81))


@pytest.mark.slow
def test_newton_euler_terms_equal_autodiff_of_the_lagrangian(robots):
    # The engine evaluates a tree's M q̈ = f by Newton–Euler (multibody/_recursive); L = T − V stays the definition:
    # M = ∂²L/∂q̇², f = ∂L/∂q − (∂²L/∂q̇∂q) q̇ by plain autodiff of Tree.lagrangian, to rounding, on the double
    # pendulum and a random tree with every non-free joint kind. (The UR5's Newton–Euler terms are checked against
    # Pinocchio's CRBA and ABA above.)
    rng = np.random.default_rng(5)
    for robot in (robots["double_pendulum"], _random_tree(rng)):
        tree, model = robot.tree, robot.model
        theta = tuple(model.inertials[tree.links[i]] for i in tree.bodies)

        def autodiff(q, v):
            L = lambda q_, v_: tree.lagrangian(theta, model.gravity, q_, v_)  # noqa: E731
            # forward over forward (reverse mode over this straight line of scalars compiles slowly on XLA:CPU)
            p = jax.jacfwd(L, 1)
            return jax.jacfwd(p, 1)(q, v), jax.jacfwd(L, 0)(q, v) - jax.jacfwd(p, 0)(q, v) @ v

        assert model.euler_lagrange_terms is not None
        for _ in range(3):
            q, v = jnp.asarray(rng.normal(size=robot.n)), jnp.asarray(rng.normal(size=robot.n))
            M1, f1 = jax.jit(model.euler_lagrange_terms)(q, v, 0.0)
            M2, f2 = jax.jit(autodiff)(q, v)
            np.testing.assert_allclose(M1, M2, rtol=0, atol=1e-12 * np.abs(M2).max())
            np.testing.assert_allclose(f1, f2, rtol=0, atol=1e-12 * np.abs(f2).max())
            # and the engine's public path takes them: the accelerations of the robot solve M q̈ = f − d q̇
            a = jl.accelerations(robot)(q, v, 0.0)
            np.testing.assert_allclose(M2 @ a, f2 - robot.damping * v, rtol=0, atol=1e-9 * np.abs(f2).max())
    # a free base takes the loops over the links (multibody/_tree; tests/test_multibody_tree.py checks them)
    assert robots["double_pendulum_floating"].model.euler_lagrange_terms.args == ("loops",)


@pytest.mark.slow
def test_newton_euler_terms_split_into_units_equal_one_unit(monkeypatch):
    # A large tree's terms come from several compiled units (sines and cosines, f, groups of columns of M): the same
    # M and f as one unit, to rounding (here forced on the random tree: one column per unit).
    robot = _random_tree(np.random.default_rng(6))
    rng = np.random.default_rng(7)
    q, v = jnp.asarray(rng.normal(size=robot.n)), jnp.asarray(rng.normal(size=robot.n))
    M1, f1 = jax.jit(robot.model.euler_lagrange_terms)(q, v, 0.0)
    monkeypatch.setattr(mb._recursive, "_UNIT_COLUMNS_LINKS", 1)
    M2, f2 = jax.jit(robot.model.euler_lagrange_terms)(q, v, 0.0)
    np.testing.assert_allclose(M2, M1, rtol=0, atol=1e-13 * np.abs(M1).max())
    np.testing.assert_allclose(f2, f1, rtol=0, atol=1e-13 * np.abs(f1).max())
