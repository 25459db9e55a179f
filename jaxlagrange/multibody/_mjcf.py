"""MJCF in, through MuJoCo's own compiler: the compiled ``mujoco.MjModel``'s bodies, inertias and joints as a tree.

MuJoCo's kinematics (``mj_kinematics``), in the notation of ``_model``: body ``b`` starts from its parent's frame
composed with ``(body_quat, body_pos)``; then each of its joints moves that frame in turn:

- hinge: a rotation ``Rot(a, q − q_ref)`` about the axis ``a`` through ``jnt_pos`` (the frame is
  ``F ∘ (1, p_j) ∘ Rot(a, q − q_ref) ∘ (1, −p_j)``);
- slide: a translation ``a (q − q_ref)``;
- free: the frame is ``(qpos[0:3], quat(qpos[3:7]))`` in the world (only a top-level body has one).

A tree joint rotates about its own origin, so a hinge becomes a revolute joint whose origin is ``F ∘ (Rot(a,
−q_ref), p_j)``, and the ``(1, −p_j)`` after it is carried into the next joint's origin; after a body's last hinge
a fixed joint takes it out, so that the link named after the body has MuJoCo's body frame (and its inertial
parameters are MuJoCo's body's). A body with ``k`` joints is a chain of links, massless but the last; a body
without joints is welded to its parent by a fixed joint.

MuJoCo's passive joint terms enter the Lagrangian, ``L = T − V + Σ_k (½ a_k q̇_k² − ½ κ_k (q_k − q_k^s)²)``: the
armature ``a`` (a rotor inertia on the joint's own rate, added to the diagonal of ``M`` as MuJoCo does) and the
joint spring of ``stiffness`` κ about ``springref`` ``q^s``; the viscous ``damping`` ``d`` gives the forces
``Q = −d q̇``.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._model import Joint, Link, Robot, _quaternion_entries, _short, assemble, check_flag
from ._spatial import matrix_rpy as _rpy

_INSTALL = 'from_mjcf needs MuJoCo: pip install "jaxlagrange[robots]" (or pip install mujoco)'


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class JointTerms:
    """``L_e(q, q̇, t) = Σ_k ½ a_k q̇_k² − ½ κ_k (q_k − q_k^s)²``: MuJoCo's joint armature ``a`` (rotor inertia) and
    joint springs (stiffness ``κ``, rest position ``q^s``), ``(n,)`` each, data."""

    armature: Any
    stiffness: Any
    springref: Any

    def __call__(self, q, qdot, t):
        a, k, qs = (jnp.asarray(x, dtype=jnp.result_type(q)) for x in (self.armature, self.stiffness, self.springref))
        return 0.5 * jnp.sum(a * qdot * qdot) - 0.5 * jnp.sum(k * (q - qs) ** 2)


def _import_mujoco():
    try:
        import mujoco
    except ImportError as e:
        raise ImportError(_INSTALL) from e
    return mujoco


def _compile(mujoco, source):
    """The compiled ``MjModel`` of a path, MJCF text or an ``MjModel``; MuJoCo's errors become ``ValueError``."""
    if isinstance(source, mujoco.MjModel):
        return source, "<MjModel>"
    if isinstance(source, (bytes, bytearray)):
        try:
            source = bytes(source).decode("utf-8")
        except UnicodeDecodeError:
            raise ValueError("from_mjcf: bytes given must be UTF-8 MJCF text (or pass a path)") from None
        if not source.lstrip().startswith("<"):
            raise ValueError("from_mjcf: the bytes given are not MJCF text (they do not start with '<')")
    if isinstance(source, str) and not source.strip():
        raise ValueError("from_mjcf: the document is empty (pass a path, the MJCF text or a mujoco.MjModel)")
    # a path when such a file exists or when the text does not start with "<" (a path may contain "<")
    if isinstance(source, os.PathLike) or (isinstance(source, str) and (os.path.isfile(source)
                                                                        or not source.lstrip().startswith("<"))):
        path = os.fspath(source)
        if not os.path.isfile(path):
            raise ValueError(f"from_mjcf: no such file {_short(path)} (pass a path, the MJCF text or a mujoco.MjModel)")
        where, load = path, mujoco.MjModel.from_xml_path
    elif isinstance(source, str):
        where, load, path = "<string>", mujoco.MjModel.from_xml_string, source
    else:
        raise ValueError(f"from_mjcf: expected a path, the MJCF text or a mujoco.MjModel, got {type(source).__name__}")
    try:
        return load(path), where
    except ValueError as e:  # MuJoCo's parser and compiler raise ValueError with the file's line
        raise ValueError(f"from_mjcf {where}: MuJoCo could not compile the model: {str(e).strip()}") from None


def _name(m, kind: str, i: int) -> str:
    return getattr(m, kind)(i).name


def _any(m, attr: str, index=slice(None)) -> bool:
    """Whether the compiled array ``attr`` has a nonzero entry at ``index`` (``False`` where this MuJoCo version has
    no such array: the element it describes does not exist there)."""
    value = getattr(m, attr, None)
    return value is not None and bool(np.any(np.asarray(value)[index]))


def _disabled(mujoco, m, *flags: str) -> bool:
    """Whether ``<flag>`` disables any of ``flags`` (names of ``mjtDisableBit`` members; absent ones are skipped)."""
    bits = [getattr(mujoco.mjtDisableBit, f, None) for f in flags]
    return any(bit is not None and m.opt.disableflags & bit for bit in bits)


def _refuse_unsupported(mujoco, m, where: str, jnames: list[str]) -> None:
    """A ``ValueError`` naming the element, for anything in ``m`` that changes MuJoCo's smooth dynamics
    (``qacc_smooth``) and that the Lagrangian does not model."""

    def fail(what: str):
        raise ValueError(f"from_mjcf {where}: {what} is not supported")

    for j in range(m.njnt):
        kind, d = int(m.jnt_type[j]), int(m.jnt_dofadr[j])
        nv = {0: 6, 1: 3}.get(kind, 1)
        name = f"joint {jnames[j]!r}"
        if kind == mujoco.mjtJoint.mjJNT_BALL:
            fail(
                f"{name}: a ball joint (three rotations in one joint; the tree has no quaternion joint without "
                "translation)"
            )
        if _any(m, "dof_frictionloss", slice(d, d + nv)):
            fail(f"{name}: frictionloss (dry friction, a non-smooth force)")
        if _any(m, "dof_dampingpoly", slice(d, d + nv)) or _any(m, "jnt_stiffnesspoly", j):
            fail(f"{name}: a polynomial damping or stiffness (dampingpoly, stiffnesspoly)")
        if _any(m, "jnt_springyield", j) or getattr(m, "jnt_plasticadr", np.full(m.njnt, -1))[j] >= 0:
            fail(f"{name}: a plastic joint spring (springyield)")
        if kind == mujoco.mjtJoint.mjJNT_FREE:
            for attr, value in (("damping", m.dof_damping[d : d + 6]), ("armature", m.dof_armature[d : d + 6]),
                                ("stiffness", m.jnt_stiffness[j])):  # fmt: skip
                if np.any(value):
                    fail(f"{name}: {attr} on a free joint")
    for i in range(m.ntendon):
        # a tendon without passive terms only transmits actuators (read as no force) and limits (left out)
        attrs = ("stiffness", "stiffnesspoly", "damping", "dampingpoly", "frictionloss", "armature", "springyield")
        acting = [a for a in attrs if _any(m, f"tendon_{a}", i)]
        if acting:
            fail(f"<tendon> {_name(m, 'tendon', i) or i!r}: {', '.join(acting)} (a force along the tendon)")
    # an inactive equality (active="false") does not act on the dynamics; an active one is solved by MuJoCo's soft
    # constraint solver, which the Lagrangian does not model (a URDF <mimic> gives an exact coupling instead)
    active = [e for e in range(m.neq) if bool(np.asarray(m.eq_active0)[e])]
    if active:
        fail(f"<equality> ({len(active)} active equality constraint{'s' * (len(active) > 1)}, first "
             f"{_name(m, 'eq', active[0]) or active[0]!r}: MuJoCo's soft constraint solver; for a coupled joint use "
             "a URDF <mimic>)")  # fmt: skip
    for j in range(m.njnt):
        d, nv = int(m.jnt_dofadr[j]), {0: 6, 1: 3}.get(int(m.jnt_type[j]), 1)
        if np.any(np.asarray(m.dof_armature[d : d + nv]) < 0):
            fail(f"joint {jnames[j]!r}: a negative armature (a rotor inertia is non-negative)")
    if m.nflex:
        fail("<flex> (a deformable body)")
    if m.nplugin:
        fail("<plugin> (an engine plugin may add forces)")
    if m.opt.density or m.opt.viscosity:
        fail(f"<option density={m.opt.density} viscosity={m.opt.viscosity}> (fluid forces)")
    for b in np.flatnonzero(m.body_gravcomp):
        fail(f"body {_name(m, 'body', int(b))!r}: gravcomp (gravity compensation)")


def _actuators(mujoco, m, where: str, jnames: list[str], ignore: bool) -> tuple[np.ndarray, np.ndarray]:
    """The per-joint armature and damping of the actuators' transmissions, ``(njnt,)`` each, and a ``ValueError``
    for an actuator that acts at zero control (unless ``ignore``) or that cannot be carried over.

    An actuator's own ``armature`` and ``damping`` (a reflected rotor: MuJoCo adds ``a g²`` to ``M`` and ``−d g² q̇``
    to the passive forces, ``g`` the gear, whatever the actuation flag) add to its joint's. Its force
    ``gain·ctrl + bias`` is not read: with zero controls a motor (no bias, no activation state) exerts none."""
    arm, damp = np.zeros(m.njnt), np.zeros(m.njnt)
    # (numpy integers and MuJoCo's enums compare equal with ==, but `in` needs plain ints)
    joint_transmissions = {int(getattr(mujoco.mjtTrn, t)) for t in ("mjTRN_JOINT", "mjTRN_JOINTINPARENT")}
    one_dof = {int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)}
    for i in range(m.nu):
        name = f"actuator {_name(m, 'actuator', i) or str(i)!r}"
        j = int(m.actuator_trnid[i, 0]) if int(m.actuator_trntype[i]) in joint_transmissions else -1
        if j >= 0:
            name += f" (joint {jnames[j]!r})"
        if _any(m, "actuator_dampingpoly", i):
            raise ValueError(f"from_mjcf {where}: {name}: a polynomial damping (dampingpoly) is not supported")
        if _any(m, "actuator_armature", i) or _any(m, "actuator_damping", i):
            if j < 0 or int(m.jnt_type[j]) not in one_dof:
                raise ValueError(f"from_mjcf {where}: {name}: armature or damping through a transmission other than "
                                 "a hinge or slide joint is not supported")  # fmt: skip
            g2 = float(m.actuator_gear[i, 0]) ** 2
            arm[j] += float(getattr(m, "actuator_armature", np.zeros(m.nu))[i]) * g2
            damp[j] += float(getattr(m, "actuator_damping", np.zeros(m.nu))[i]) * g2
        if ignore or _disabled(mujoco, m, "mjDSBL_ACTUATION"):
            continue
        biased = int(m.actuator_biastype[i]) != mujoco.mjtBias.mjBIAS_NONE
        stateful = int(m.actuator_dyntype[i]) != mujoco.mjtDyn.mjDYN_NONE
        if biased or stateful:
            what = "a bias (a position or velocity servo)" if biased else "activation dynamics"
            raise ValueError(
                f"from_mjcf {where}: {name}: {what} acts at zero control and is not supported; pass "
                "ignore_actuators=True to read the model without its actuators' forces (MuJoCo with "
                '<flag actuation="disable">)'
            )
    return arm, damp


def _quat_matrix(mujoco, quat) -> np.ndarray:
    """The rotation of MuJoCo's ``(w, x, y, z)`` quaternion, by MuJoCo's own conversion."""
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat, dtype=float))
    return R.reshape(3, 3)


def _axis_rotation(mujoco, axis: np.ndarray, angle: float) -> np.ndarray:
    """``Rot(axis, angle)`` in float64 NumPy, by MuJoCo's own conversion (the constant geometry stays out of jnp,
    whose default dtype may be float32)."""
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, np.asarray(axis, dtype=float), float(angle))
    return _quat_matrix(mujoco, quat)


def _compose(A, B):
    """``(R_A, p_A) ∘ (R_B, p_B) = (R_A R_B, p_A + R_A p_B)``."""
    return A[0] @ B[0], A[1] + A[0] @ B[1]


_IDENTITY = (np.eye(3), np.zeros(3))


def _names(m, kind: str, count: int, used: set) -> list[str]:
    """MuJoCo's names of ``count`` elements of ``kind``, an unnamed one as ``<kind><id>`` (unused), all in ``used``."""
    names = [_name(m, kind, i) for i in range(count)]
    used.update(names)
    return [name or _unique(f"{kind}{i}", used) for i, name in enumerate(names)]


def _unique(name: str, used: set) -> str:
    while name in used:
        name += "'"
    used.add(name)
    return name


def from_mjcf(source, *, ignore_actuators: bool = False, lock=None) -> Robot:
    """A ``Robot`` from an MJCF file path, its XML text, or a compiled ``mujoco.MjModel``, through MuJoCo's own
    compiler (``pip install "jaxlagrange[robots]"``): defaults, ``inertiafromgeom``, ``<include>``, angles in
    degrees and frame orientations (``quat``, ``euler``, ``axisangle``, ``xyaxes``…) are all resolved by MuJoCo,
    and the compiled model's bodies, inertias and joints are read.

    Coordinates are MuJoCo's ``qpos``, in its order and named after its joints: one angle per ``hinge``
    (a revolute joint, angles measured as in MuJoCo, ``ref`` included), one length per ``slide`` (a prismatic
    joint) and ``(x, y, z, q_x, q_y, q_z, q_w)`` per ``free`` joint (``name.x … name.qw``). The one difference:
    MuJoCo stores a free joint's quaternion ``(w, x, y, z)`` and its velocity as the world-frame linear velocity
    and the body-frame angular velocity (6 numbers, ``qvel``), where the Robot stores ``(x, y, z, w)`` and the
    rates of its 7 coordinates; ``state_from_mujoco`` and ``state_to_mujoco`` convert. ``q0`` is MuJoCo's
    ``qpos0``. Gravity is ``<option gravity>`` (zero when disabled by ``<flag gravity="disable">``).

    Each body is a link of its name in MuJoCo's body frame, so ``robot.inertials[body]`` holds MuJoCo's body mass,
    centre of mass and inertia (as standard parameters about that frame). A body with several joints, or whose last
    hinge turns about an offset point, also has massless links ``body:joint`` between them; ``body:entry`` links
    keep MuJoCo's order of the coordinates.

    The Lagrangian is the rigid bodies' ``T − V`` plus the joints' armature ``½ a q̇²`` (a rotor inertia, as in
    MuJoCo's mass matrix) and springs ``−½ κ (q − q^s)²`` (``stiffness``, ``springref``); ``damping`` gives the
    forces ``−d q̇``. The accelerations are then MuJoCo's ``qacc_smooth`` with zero controls. ``regressor`` covers
    the rigid-body part only (armature and springs are not inertial parameters).

    Left out, as in ``from_urdf``: contacts, joint limits and actuator control ranges (they are not smooth
    dynamics: MuJoCo's constraint solver adds them after ``qacc_smooth``). Actuator forces are not read: the
    Robot has no inputs (add them with ``Robot.with_actuators``, scaling by the motor's ``gear``); an actuator's
    own ``armature`` and ``damping`` (a reflected rotor, ``a g²`` and ``d g²`` on its joint) are. An actuator that
    acts at zero control (a position or velocity servo's bias, activation dynamics) is refused, unless
    ``ignore_actuators=True``: the Robot is then MuJoCo's model with ``<flag actuation="disable">``.

    ``lock={joint: value}`` fixes hinge and slide joints at those ``qpos`` values (as ``from_urdf``'s ``lock``):
    they leave the coordinates, with their armature and springs. MuJoCo's joint equality constraints (its mimic
    joints) are solved by its soft constraint solver and are refused; a URDF ``<mimic>`` gives the exact coupling.

    Refused with a ``ValueError`` naming the element: ball joints, ``frictionloss``, polynomial damping or
    stiffness, damping/armature/stiffness on a free joint, negative armature, tendons with stiffness, damping,
    friction or armature (others only transmit actuators), active equality constraints (inactive ones are read as
    absent), flex bodies, plugins, fluid forces and ``gravcomp``.
    """
    # the stages: compile the model and refuse what cannot be read, name the bodies and joints, the links and
    # joints of the tree (entered in MuJoCo's qpos order) with the joints' passive terms, qpos0 and gravity, the
    # locked joints, and assemble
    ignore_actuators = check_flag(ignore_actuators, "from_mjcf: ignore_actuators")
    mujoco = _import_mujoco()
    m, where = _compile(mujoco, source)
    link_names, joint_names = set(), set()  # assemble's two namespaces: the links (bodies) and the joints
    bnames = _names(m, "body", m.nbody, link_names)
    jnames = _names(m, "joint", m.njnt, joint_names)
    _refuse_unsupported(mujoco, m, where, jnames)
    actuators = _actuators(mujoco, m, where, jnames, ignore_actuators)
    links, joints, terms, expected = _links_and_joints(mujoco, m, bnames, jnames, link_names, joint_names, actuators)
    q0 = np.asarray(m.qpos0, dtype=float).copy()
    for j in range(m.njnt):
        if int(m.jnt_type[j]) == mujoco.mjtJoint.mjJNT_FREE:
            k = int(m.jnt_qposadr[j])
            q0[k + 3 : k + 7] = np.roll(q0[k + 3 : k + 7], -1)  # (w, x, y, z) -> (x, y, z, w)
    gravity = (0.0, 0.0, 0.0) if _disabled(mujoco, m, "mjDSBL_GRAVITY") else tuple(float(g) for g in m.opt.gravity)
    if lock is not None:
        # a locked hinge or slide leaves the coordinates, with its rotor and spring (no motion: no energy change)
        if not isinstance(lock, Mapping) or any(not isinstance(k, str) or k not in expected for k in lock):
            raise ValueError(f"from_mjcf {where}: lock must be {{joint name: qpos value}} naming hinge or slide "
                             f"joints; the coordinates are {_short(expected)}")  # fmt: skip
        keep = [k for k, c in enumerate(expected) if c not in lock]
        expected = [expected[k] for k in keep]
        terms = tuple([x[k] for k in keep] for x in terms)
        q0 = q0[keep]
    try:
        name = m.names.split(b"\0", 1)[0].decode() or "mjcf"  # the model's name comes first in MuJoCo's names
        robot = assemble(links, joints, gravity=gravity, name=name, q0=q0, lock=lock)
    except ValueError as e:
        raise ValueError(f"from_mjcf {where}: {e}") from None
    if robot.coords != tuple(expected):  # the naming above keeps assemble's depth-first order MuJoCo's
        raise RuntimeError(f"from_mjcf: coordinate order {robot.coords} differs from MuJoCo's {tuple(expected)}")
    armature, stiffness, _ = terms
    if any(armature) or any(stiffness):
        dtype = jnp.result_type(float)
        terms = JointTerms(*(jnp.asarray(x, dtype=dtype) for x in terms))
        robot = dataclasses.replace(robot, lagrangian=dataclasses.replace(robot.lagrangian, extra=terms))
    return robot


def _chain(m, b: int) -> list[int]:
    """The ids of body ``b``'s joints, in order."""
    return list(range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])) if m.body_jntnum[b] else []


def _entry_order(m, bnames: list[str], jnames: list[str]) -> tuple[dict, set]:
    """``(key, entered)``: the name ``key[b]`` of the fixed joint through which body ``b`` enters its parent, and
    the bodies that enter that way although they have joints of their own.

    assemble visits a link's children in the order of their joints' names; MuJoCo's qpos follows the body ids
    (depth first). Where a body's children would sort otherwise, the first few of them (as few as will do) enter
    through a fixed joint named "#<id> <body>" (ids zero-padded): those names sort as the ids, and before the
    others' names."""
    width = len(str(m.nbody))
    key = {b: f"#{b:0{width}d} {bnames[b]}" for b in range(1, m.nbody)}
    first = {b: jnames[_chain(m, b)[0]] if _chain(m, b) else key[b] for b in range(1, m.nbody)}
    entered = set()
    for parent in range(m.nbody):
        kids = [b for b in range(1, m.nbody) if m.body_parentid[b] == parent]
        for p in range(len(kids) + 1):  # p = len(kids) always sorts: every name is a key
            names = [key[b] if i < p else first[b] for i, b in enumerate(kids)]
            if names == sorted(names):
                entered.update(kids[:p])
                break
    return key, entered


def _links_and_joints(mujoco, m, bnames, jnames, link_names: set, joint_names: set, actuators):
    """``(links, joints, (armature, stiffness, springref), expected)``: the tree's links and joints in the frames
    of the module's docstring, the joints' passive terms ``a``, ``κ``, ``q^s`` per coordinate (an actuator's
    reflected armature and damping included), and the coordinates' names in MuJoCo's qpos order."""
    actuator_armature, actuator_damping = actuators
    key, entered = _entry_order(m, bnames, jnames)
    spring_on = not _disabled(mujoco, m, "mjDSBL_SPRING", "mjDSBL_PASSIVE")  # PASSIVE: MuJoCo before 3.2
    damper_on = not _disabled(mujoco, m, "mjDSBL_DAMPER", "mjDSBL_PASSIVE")
    links, joints = [Link(bnames[0])], []
    armature, stiffness, springref, expected = [], [], [], []
    for b in range(1, m.nbody):
        parent, ids = bnames[m.body_parentid[b]], _chain(m, b)
        free = bool(ids) and int(m.jnt_type[ids[0]]) == mujoco.mjtJoint.mjJNT_FREE
        # the body frame before its joints, in its parent's frame; MuJoCo places a free body by qpos alone
        # (body_pos and body_quat only give qpos0), and only a top-level body has one
        frame = _IDENTITY if free else (_quat_matrix(mujoco, m.body_quat[b]), np.asarray(m.body_pos[b], float))
        # the link that carries the body has MuJoCo's body frame, so that its inertial parameters are MuJoCo's:
        # after a hinge about an offset point, a fixed joint takes the carried (1, −p_j) out
        last_hinge = bool(ids) and int(m.jnt_type[ids[-1]]) == mujoco.mjtJoint.mjJNT_HINGE
        origin_after = last_hinge and bool(np.any(m.jnt_pos[ids[-1]]))
        current = parent
        if (b in entered and ids) or not ids:  # (a body without joints enters through its weld, named key[b])
            link = bnames[b] if not ids else _unique(f"{bnames[b]}:entry", link_names)
            links.append(Link(link))
            joints.append(Joint(key[b], "fixed", current, link, tuple(frame[1]), _rpy(frame[0])))
            current, frame = link, _IDENTITY
        for n_j, j in enumerate(ids):
            kind, d, a = int(m.jnt_type[j]), int(m.jnt_dofadr[j]), np.asarray(m.jnt_axis[j], dtype=float)
            adr = int(m.jnt_qposadr[j])
            tip = n_j == len(ids) - 1 and not origin_after
            child = bnames[b] if tip else _unique(f"{bnames[b]}:{jnames[j]}", link_names)
            links.append(Link(child))
            if kind == mujoco.mjtJoint.mjJNT_FREE:
                joints.append(Joint(jnames[j], "free", current, child, tuple(frame[1]), _rpy(frame[0])))
                expected += [f"{jnames[j]}.{c}" for c in ("x", "y", "z", "qx", "qy", "qz", "qw")]
                armature += [0.0] * 7
                stiffness += [0.0] * 7
                springref += [0.0] * 7
                frame = _IDENTITY
            else:
                ref = float(m.qpos0[adr])
                if kind == mujoco.mjtJoint.mjJNT_HINGE:
                    p_j = np.asarray(m.jnt_pos[j], dtype=float)
                    origin = _compose(frame, (_axis_rotation(mujoco, a, -ref), p_j))
                    jk, frame = ("revolute" if m.jnt_limited[j] else "continuous"), (np.eye(3), -p_j)
                else:  # slide
                    origin, jk, frame = _compose(frame, (np.eye(3), -ref * a)), "prismatic", _IDENTITY
                damping = float(m.dof_damping[d] + actuator_damping[j]) if damper_on else 0.0
                limits = dict(zip(("lower", "upper"), map(float, m.jnt_range[j]))) if m.jnt_limited[j] else {}
                joints.append(Joint(jnames[j], jk, current, child, tuple(origin[1]), _rpy(origin[0]), tuple(a),
                                    damping, **limits))  # fmt: skip
                expected.append(jnames[j])
                armature.append(float(m.dof_armature[d] + actuator_armature[j]))
                stiffness.append(float(m.jnt_stiffness[j]) if spring_on else 0.0)
                springref.append(float(m.qpos_spring[adr]))
            current = child
        if origin_after:
            links.append(Link(bnames[b]))
            joints.append(
                Joint(_unique(f"{bnames[b]}:origin", joint_names), "fixed", current, bnames[b], tuple(frame[1]))
            )
        # the body's mass, centre of mass and inertia (principal axes rotated by body_iquat), in its own frame
        Ri = _quat_matrix(mujoco, m.body_iquat[b])
        links[-1] = Link(bnames[b], float(m.body_mass[b]), tuple(map(float, m.body_ipos[b])),
                         Ri @ np.diag(m.body_inertia[b]) @ Ri.T)  # fmt: skip
    return links, joints, (armature, stiffness, springref), expected


def _segments(robot: Robot) -> list[tuple[int, int, int, bool]]:
    """``(k_q, k_v, size, free)`` pieces of the coordinates: runs of angles and lengths (one ``qvel`` entry per
    coordinate) and free joints (7 coordinates, 6 ``qvel`` entries)."""
    free = sorted(s for s, kind in zip(robot.tree.starts, robot.tree.kinds) if kind == "free")
    out, k, v = [], 0, 0
    for f in [*free, robot.tree.n]:
        if f > k:
            out.append((k, v, f - k, False))
            v += f - k
        if f < robot.tree.n:
            out.append((f, v, 7, True))
            k, v = f + 7, v + 6
        else:
            k = f
    return out


def _check_last(name: str, x, size: int) -> None:
    if not isinstance(x, jax.core.Tracer) and np.shape(x)[-1:] != (size,):
        raise ValueError(f"{name} must have shape (..., {size}), got {np.shape(x)}")


def state_from_mujoco(robot: Robot, qpos, qvel):
    """The Robot's ``(q, q̇)`` from MuJoCo's ``(qpos, qvel)`` (``(..., nq)``, ``(..., nv)``).

    Angles and lengths are the same numbers. A free joint's ``qpos`` block ``(x, y, z, w, q_x, q_y, q_z)`` becomes
    ``(x, y, z, q_x, q_y, q_z, w)``, and its ``qvel`` block ``(ṙ, ω)`` (world-frame linear velocity, body-frame
    angular velocity) becomes the rates ``(ṙ, quaṫ)`` with ``quaṫ = ½ quat ⊗ (ω, 0)``."""
    nv = robot.tree.n - sum(free for *_, free in _segments(robot))
    qpos, qvel = jnp.asarray(qpos), jnp.asarray(qvel)
    _check_last("state_from_mujoco: qpos", qpos, robot.tree.n)
    _check_last("state_from_mujoco: qvel", qvel, nv)
    q, qdot = [], []
    for k, v, size, free in _segments(robot):
        if not free:
            q.append(qpos[..., k : k + size])
            qdot.append(qvel[..., v : v + size])
            continue
        quat = jnp.concatenate([qpos[..., k + 4 : k + 7], qpos[..., k + 3 : k + 4]], axis=-1)
        u, w, omega = quat[..., :3], quat[..., 3:], qvel[..., v + 3 : v + 6]
        rate = 0.5 * jnp.concatenate([w * omega + jnp.cross(u, omega), -jnp.sum(u * omega, -1, keepdims=True)], -1)
        q += [qpos[..., k : k + 3], quat]
        qdot += [qvel[..., v : v + 3], rate]
    return jnp.concatenate(q, axis=-1), jnp.concatenate(qdot, axis=-1)


def state_to_mujoco(robot: Robot, q, qdot, qddot=None):
    """MuJoCo's ``(qpos, qvel)`` from the Robot's ``(q, q̇)``, and ``qacc`` too from ``q̈`` when it is given.

    The inverse of ``state_from_mujoco``: a free joint's body-frame angular velocity is
    ``ω = 2 vec(quat̄ ⊗ quaṫ) / |quat|²`` (as in the Robot's kinetic energy), and its ``qacc`` entries are
    ``(r̈, ω̇)``, ``ω̇`` the time derivative of that map along ``(quat, quaṫ, quaẗ)``."""
    n = robot.tree.n
    q, qdot = jnp.asarray(q), jnp.asarray(qdot)
    for name, x in (("q", q), ("qdot", qdot), ("qddot", qddot)):
        if x is not None:
            _check_last(f"state_to_mujoco: {name}", x, n)
    acc = jnp.zeros_like(qdot) if qddot is None else jnp.asarray(qddot)

    def omega(quat, rate):
        return jnp.stack(_quaternion_entries(quat, rate)[1])

    qpos, qvel, qacc = [], [], []
    for k, _, size, free in _segments(robot):
        if not free:
            qpos.append(q[..., k : k + size])
            qvel.append(qdot[..., k : k + size])
            qacc.append(acc[..., k : k + size])
            continue
        quat, rate, rate2 = (x[..., k + 3 : k + 7] for x in (q, qdot, acc))
        w, wdot = jax.jvp(jnp.vectorize(omega, signature="(4),(4)->(3)"), (quat, rate), (rate, rate2))
        qpos += [q[..., k : k + 3], quat[..., 3:], quat[..., :3]]
        qvel += [qdot[..., k : k + 3], w]
        qacc += [acc[..., k : k + 3], wdot]
    out = jnp.concatenate(qpos, axis=-1), jnp.concatenate(qvel, axis=-1)
    return out if qddot is None else (*out, jnp.concatenate(qacc, axis=-1))
