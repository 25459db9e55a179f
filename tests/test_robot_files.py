"""Robot files and robot helpers under hostile or careless input (issue 30): every case gives the right result or a
one-line ValueError/TypeError naming the argument, the joint or the link, raised before any computation.

The physics checked where a case loads: a huge or tiny axis is the unit axis (the same tree as the plain file), a
long chain keeps the depth-first coordinate order, and a free base is never damped (the accelerations at rest equal
the undamped ones)."""

import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl
from jaxlagrange import multibody as mb

INERTIAL = '<inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>'


def _urdf(joints: str, links=("base", "arm"), inertial=INERTIAL) -> str:
    body = "".join(f'<link name="{n}">{inertial}</link>' for n in links)
    return f'<robot name="r">{body}{joints}</robot>'


def _joint(name="j", parent="base", child="arm", kind="revolute", inner='<axis xyz="0 0 1"/>') -> str:
    return f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>{inner}</joint>'


def _refused(source, match, error=ValueError, **kw):
    with pytest.raises(error, match=match) as info:
        mb.from_urdf(source, **kw)
    message = str(info.value)
    assert "\n" not in message and len(message) < 400, message
    return message


# --- bug 3: the DOCTYPE refusal holds in every encoding ---------------------------------------------------------

ENTITY = '<?xml version="1.0" encoding="{enc}"?><!DOCTYPE robot [<!ENTITY n "arm_from_entity">]>' + _urdf(
    _joint(child="&n;"), links=("base", "&n;")
)


@pytest.mark.parametrize("enc", ["utf-8", "utf-16", "utf-16-le", "latin-1", "utf-32"])
def test_doctype_is_refused_in_every_encoding(enc):
    # the parser refuses the declaration itself, so the entity never names a link, whatever the bytes' encoding
    # (expat cannot read UTF-32 at all: refused as malformed)
    data = ENTITY.format(enc=enc.replace("-le", "")).encode(enc)
    if enc == "utf-16-le":
        data = b"\xff\xfe" + data  # a byte-order mark, then little-endian text
    _refused(data, "malformed XML" if enc == "utf-32" else "DOCTYPE or ENTITY")


def test_doctype_inside_a_comment_is_no_declaration():
    robot = mb.from_urdf("<!-- <!DOCTYPE robot> -->" + _urdf(_joint()))
    assert robot.coords == ("j",)


# --- bug 4, bug 5: the tree ----------------------------------------------------------------------------------------


def test_cycle_not_reachable_from_the_root_is_refused():
    # base→c, and a→b, b→a: a cycle the root never reaches (it used to be dropped silently)
    xml = _urdf(_joint("j0", "base", "c") + _joint("j1", "a", "b") + _joint("j2", "b", "a"),
                links=("base", "c", "a", "b"))  # fmt: skip
    message = _refused(xml, "not connected to the root")
    assert "'a'" in message and "'b'" in message


def test_self_loop_is_refused():
    _refused(_urdf(_joint("j0", "base", "arm") + _joint("j1", "c", "c"), links=("base", "arm", "c")),
             "not connected")  # fmt: skip


def test_a_2000_link_chain_builds_in_depth_first_order():
    # no Python recursion: the chain's coordinates come out root to tip
    n = 2000
    links = [mb.Link(f"l{i}", 1.0, inertia=np.eye(3)) for i in range(n + 1)]
    joints = [mb.Joint(f"j{i:04d}", "revolute", f"l{i}", f"l{i + 1}", axis=(0, 0, 1)) for i in range(n)]
    robot = mb.assemble(links, joints)
    assert robot.coords == tuple(f"j{i:04d}" for i in range(n))
    assert robot.tree.parents[1:] == tuple(range(n))


def test_branches_keep_children_in_joint_name_order():
    # depth first, a link's children by their joints' names (urdfdom's and Pinocchio's order)
    links = [mb.Link(x, 1.0, inertia=np.eye(3)) for x in ("r", "a", "b", "a1", "b1")]
    joints = [mb.Joint("z", "revolute", "r", "a"), mb.Joint("y", "revolute", "r", "b"),
              mb.Joint("z1", "revolute", "a", "a1"), mb.Joint("y1", "revolute", "b", "b1")]  # fmt: skip
    assert mb.assemble(links, joints).coords == ("y", "y1", "z", "z1")


@pytest.mark.slow
def test_mjcf_of_400_nested_bodies_with_3_hinges_each_builds():
    pytest.importorskip("mujoco")
    body = "<body pos='0 0 0.1'><joint type='hinge' axis='1 0 0'/><joint type='hinge' axis='0 1 0'/>" \
           "<joint type='hinge' axis='0 0 1'/><geom size='.05' mass='1'/>"  # fmt: skip
    xml = "<mujoco><worldbody>" + body * 400 + "</body>" * 400 + "</worldbody></mujoco>"
    assert len(mb.from_mjcf(xml).coords) == 1200


# --- bug 6: axes ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("axis", ["0 1e200 0", "0 1e-320 0", "0 3 0"])
def test_huge_or_tiny_axis_is_the_unit_axis(axis):
    robot = mb.from_urdf(_urdf(_joint(inner=f'<axis xyz="{axis}"/>')))
    assert robot.tree.axes[1] == (0.0, 1.0, 0.0)


def test_zero_axis_is_refused_as_zero():
    _refused(_urdf(_joint(inner='<axis xyz="0 0 0"/>')), "nonzero")


# --- bug 7: vectors are shape-checked ------------------------------------------------------------------------------


@pytest.mark.parametrize("gravity", [(0, -9.81), (0, 0, 0, -9.81), "down", 9.81, (0, float("nan"), 0), None])
def test_gravity_must_be_three_finite_numbers(gravity):
    _refused(_urdf(_joint()), "gravity must be 3 finite numbers", gravity=gravity)
    robot = mb.from_urdf(_urdf(_joint()))
    with pytest.raises(ValueError, match="with_gravity: gravity must be 3 finite numbers"):
        robot.with_gravity(gravity)


def test_with_inertials_needs_ten_parameters_per_link():
    robot = mb.from_urdf(_urdf(_joint()))
    with pytest.raises(ValueError, match="link 'arm' needs its 10 standard parameters"):
        robot.with_inertials({"arm": jnp.ones(3)})
    with pytest.raises(ValueError, match=r"shape \(10,\)"):
        robot.with_inertials(jnp.ones(9))


def test_regressor_refuses_a_state_of_the_wrong_length():
    robot = mb.from_urdf(_urdf(_joint()))
    with pytest.raises(ValueError, match=r"regressor: q must have shape \(\.\.\., 1\)"):
        mb.regressor(robot)(jnp.zeros(3), jnp.zeros(1), jnp.zeros(1))
    with pytest.raises(ValueError, match="qddot"):
        mb.regressor(robot)(jnp.zeros(1), jnp.zeros(1), jnp.zeros(2))


def test_log_cholesky_of_a_wrong_length_names_the_shape():
    with pytest.raises(ValueError, match=r"shape \(10,\), got \(9,\)"):
        mb.inertial_to_log_cholesky(jnp.ones(9))
    with pytest.raises(ValueError, match=r"shape \(10,\), got \(9,\)"):
        mb.log_cholesky_to_inertial(jnp.ones(9))


# --- bug 8 ----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("point", [(float("nan"), 0, 0), (0, float("inf"), 0)])
def test_close_loop_refuses_a_point_that_is_not_finite(point):
    robot = mb.from_urdf(_urdf(_joint()))
    with pytest.raises(ValueError, match="point_a and point_b must be 3 finite numbers"):
        mb.close_loop(robot, "base", "arm", point_a=point)
    with pytest.raises(ValueError, match="point_a and point_b"):
        mb.close_loop(robot, "base", "arm", point_b=point)


# --- URDF inertias ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "inertia, what",
    [('ixx="-1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"', "negative principal moment"),
     ('ixx="1" ixy="2" ixz="0" iyy="1" iyz="0" izz="1"', "negative principal moment"),  # indefinite
     ('ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="5"', "triangle inequality")],
)  # fmt: skip
def test_inertia_of_no_rigid_body_is_named_in_a_warning(inertia, what):
    # published files have such inertias and Pinocchio loads them: loaded, but said, with the link
    xml = _urdf(_joint(), inertial=f'<inertial><mass value="1"/><inertia {inertia}/></inertial>')
    with pytest.warns(mb.PhysicalInertiaWarning, match=f"link 'base'.*{what}"):
        mb.from_urdf(xml)


def test_a_massless_robot_is_refused():
    _refused(_urdf(_joint(), inertial=""), "no mass and no inertia")


def test_an_inertia_that_overflows_is_refused_naming_the_link():
    big = '<inertial><origin xyz="1e200 0 0"/><mass value="1e200"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" ' \
          'iyz="0" izz="1"/></inertial>'  # fmt: skip
    xml = f'<robot name="r"><link name="base"/><link name="arm">{big}</link>{_joint()}</robot>'
    _refused(xml, "link 'arm': its inertia about the link origin overflows")


# --- robot-file messages -------------------------------------------------------------------------------------------


def test_messages_stay_short_whatever_they_echo():
    long = "x" * 2_000_000
    _refused(_urdf(_joint(inner=f'<axis xyz="{long}"/>')), "is not a list of numbers")
    _refused(_urdf(_joint(child=long)), "not defined")
    _refused(_urdf(_joint(), links=(long, long)), "two links")


@pytest.mark.parametrize("source, match", [(b"", "empty"), ("", "no such file"), ("  \n", "no such file")])
def test_empty_documents_are_refused(source, match):
    _refused(source, match)


def test_a_path_containing_a_bracket_is_read_as_a_path(tmp_path):
    path = tmp_path / "odd<name>.urdf"
    path.write_text(_urdf(_joint()))
    assert mb.from_urdf(str(path)).coords == ("j",)
    _refused(str(tmp_path / "missing<.urdf"), "no such file")


def test_mjcf_bytes_and_empty_text_are_refused_by_name():
    pytest.importorskip("mujoco")
    for source, match in ((b"\xff\xfe\x00<", "UTF-8"), (b"", "not MJCF text"), ("", "empty"),
                          ("/no<such>/model.xml", "no such file")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            mb.from_mjcf(source)


# --- leniency --------------------------------------------------------------------------------------------------------


def test_unexpanded_xacro_is_refused():
    xacro = '<robot name="r" xmlns:xacro="http://www.ros.org/wiki/xacro"><xacro:property name="l" value="1"/>' \
            '<link name="base"/></robot>'  # fmt: skip
    _refused(xacro, "unexpanded xacro")
    _refused(_urdf(_joint(inner='<axis xyz="0 0 ${axis}"/>')), "unexpanded xacro")


def test_duplicate_coordinate_names_are_refused():
    # a free joint "a" has the coordinate "a.x", and so has a revolute joint named "a.x"
    links = [mb.Link(x, 1.0, inertia=np.eye(3)) for x in ("w", "b", "c")]
    joints = [mb.Joint("a", "free", "w", "b"), mb.Joint("a.x", "revolute", "b", "c")]
    with pytest.raises(ValueError, match="coordinate names .*'a.x'.* occur twice"):
        mb.assemble(links, joints)


@pytest.mark.parametrize("number", ["1_000", "0x10", "1 2", "١"])
def test_only_plain_decimal_numbers_are_numbers(number):
    _refused(_urdf(_joint(inner=f'<axis xyz="0 0 1"/><limit lower="{number}" upper="2000"/>')), "lower=")


def test_a_lower_limit_above_the_upper_is_refused():
    _refused(_urdf(_joint(inner='<limit lower="1" upper="-1" effort="1" velocity="1"/>')), "lower=1.0 is above")
    with pytest.raises(ValueError, match="joint 'j': the lower limit"):
        mb.assemble([mb.Link("a", 1.0, inertia=np.eye(3)), mb.Link("b", 1.0, inertia=np.eye(3))],
                    [mb.Joint("j", "revolute", "a", "b", lower=1.0, upper=0.0)])  # fmt: skip


@pytest.mark.parametrize("flag", ["no", "False", 0, None])
def test_flags_must_be_booleans(flag):
    _refused(_urdf(_joint()), "floating_base must be True or False", TypeError, floating_base=flag)
    pytest.importorskip("mujoco")
    with pytest.raises(TypeError, match="ignore_actuators must be True or False"):
        mb.from_mjcf("<mujoco/>", ignore_actuators=flag)


MJCF = "<mujoco><worldbody><body><joint name='a' type='hinge' {arm}/><geom size='.1' mass='1'/><body pos='0 0 1'>" \
       "<joint name='b' type='hinge'/><geom size='.1' mass='1'/></body></body></worldbody>{extra}</mujoco>"  # fmt: skip


def test_mjcf_negative_armature_is_refused():
    pytest.importorskip("mujoco")
    with pytest.raises(ValueError, match="joint 'a': a negative armature"):
        mb.from_mjcf(MJCF.format(arm="armature='-1'", extra=""))


def test_mjcf_inactive_equality_is_read_as_absent_and_an_active_one_is_refused():
    pytest.importorskip("mujoco")
    eq = "<equality><joint joint1='b' joint2='a' polycoef='0 2 0 0 0' active='{}'/></equality>"
    plain = mb.from_mjcf(MJCF.format(arm="", extra=""))
    inactive = mb.from_mjcf(MJCF.format(arm="", extra=eq.format("false")))
    q = jnp.array([0.3, -0.2])
    np.testing.assert_array_equal(jl.mass_matrix(inactive)(q, q, 0.0), jl.mass_matrix(plain)(q, q, 0.0))
    with pytest.raises(ValueError, match="1 active equality constraint"):
        mb.from_mjcf(MJCF.format(arm="", extra=eq.format("true")))


# --- robot helpers ---------------------------------------------------------------------------------------------------


def test_with_damping_checks_its_length_and_sign():
    robot = mb.from_urdf(_urdf(_joint()))
    with pytest.raises(ValueError, match=r"with_damping: d must be a scalar or have shape \(1,\)"):
        robot.with_damping([0.1, 0.2])
    for bad in (-1.0, [-0.1], float("nan")):
        with pytest.raises(ValueError, match="finite and non-negative"):
            robot.with_damping(bad)
    np.testing.assert_array_equal(robot.with_damping(0.5).damping, [0.5])


@pytest.mark.slow
def test_a_free_base_is_never_damped():
    # with_damping leaves a free joint's seven coordinates undamped: with the joints at rest, q̈ equals q̈ without
    # damping whatever the base's motion (a damped quaternion rate would slow the tumble)
    robot = mb.from_urdf(mb.bundled_urdf("double_pendulum"), floating_base=True)
    damped = robot.with_damping(0.7)
    assert np.all(np.asarray(damped.damping)[:7] == 0) and np.all(np.asarray(damped.damping)[7:] == 0.7)
    quat = np.array([0.1, -0.2, 0.3, 0.9])
    quat /= np.linalg.norm(quat)
    q = jnp.concatenate([jnp.array([0.1, 0.2, 0.3]), quat, jnp.array([0.4, -0.3])])
    omega = np.array([0.3, -0.5, 0.2])  # body angular velocity: quaternion rates ½ quat ⊗ (ω, 0)
    x, y, z, w = quat
    wx, wy, wz = omega
    rates = 0.5 * np.array([w * wx + y * wz - z * wy, w * wy + z * wx - x * wz, w * wz + x * wy - y * wx,
                            -(x * wx + y * wy + z * wz)])  # fmt: skip
    qdot = jnp.concatenate([jnp.array([0.5, -0.1, 0.2]), rates, jnp.zeros(2)])
    a_damped = jl.accelerations(damped)(q, qdot, 0.0)
    a_plain = jl.accelerations(robot.with_damping(0.0))(q, qdot, 0.0)
    np.testing.assert_allclose(a_damped, a_plain, rtol=0, atol=1e-12)


def test_loading_real_robot_files_warns_only_about_their_inertias():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mb.from_urdf(mb.bundled_urdf("ur5"))


def test_a_megabyte_name_in_any_message_is_cut():
    name = "j" * 1_000_000
    _refused(_urdf(_joint(name=name, inner='<axis xyz="0 0 0"/>')), "nonzero")
    with pytest.raises(ValueError) as info:
        mb.assemble([mb.Link("a", 1.0, inertia=np.eye(3)), mb.Link("b")], [mb.Joint(name, "revolute", "a", "b",
                                                                                     axis=(0, 0, 0))])  # fmt: skip
    assert len(str(info.value)) <= 300
