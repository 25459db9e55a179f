"""URDF in: the kinematic and inertial subset, parsed with the standard library's ``xml.etree``.

Read: ``<link>`` with ``<inertial>`` (``<origin xyz rpy>``, ``<mass value>``, ``<inertia ixx … izz>``),
``<joint type>`` for ``revolute``, ``continuous``, ``prismatic``, ``fixed`` and ``floating`` (a free joint),
``<parent>``, ``<child>``, ``<origin xyz rpy>``, ``<axis xyz>`` (default ``1 0 0``), ``<limit>`` (kept, not
enforced) and ``<dynamics damping>`` (the viscous force ``−d q̇``). Meshes, visuals, collisions, transmissions and
Gazebo tags are ignored: the dynamics need none of them.

``<mimic joint multiplier offset>`` couples a joint to its leader (``from_urdf``'s ``mimic=``).

Left out on purpose, refused with the element named: ``planar`` joints and unexpanded xacro (run ``xacro`` first);
Coulomb ``<dynamics friction>`` is ignored (a force ``−f sign q̇`` is non-smooth, which the smooth integrators
and the derivatives through them do not handle; add it as an input if needed).

Hostile files: a document with a ``<!DOCTYPE`` (hence any ``<!ENTITY``) declaration is refused by the parser
itself, at the declaration and before any of it is read, whatever the document's encoding (UTF-16 included), so
neither entity expansion ("billion laughs") nor external entities can occur (``xml.etree`` itself does not fetch
external entities, but does expand internal ones). A DOCTYPE inside a comment is a comment, and passes.
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from xml.parsers import expat

import numpy as np

from ._model import MIMIC, Joint, Link, Robot, _short, assemble, bounded, check_flag, check_gravity
from ._spatial import rpy_matrix

_KIND = {"revolute": "revolute", "continuous": "continuous", "prismatic": "prismatic", "fixed": "fixed",
         "floating": "free"}  # fmt: skip
_NUMBER = re.compile(r"[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?|[+-]?(inf|infinity|nan)", re.IGNORECASE)


def _read(source, caller: str = "from_urdf") -> tuple[bytes, str]:
    """The document's bytes and where they came from: ``bytes`` are the document, a ``str`` is a path when such a
    file exists or when it does not start with ``<`` (after blanks), else the document's text."""
    if isinstance(source, (bytes, bytearray)):
        data, where = bytes(source), "<bytes>"
    elif isinstance(source, str) and source.lstrip().startswith("<") and not os.path.isfile(source):
        data, where = source.encode("utf-8"), "<string>"
    elif isinstance(source, (str, os.PathLike)):
        path = os.fspath(source)
        if not os.path.isfile(path):
            raise ValueError(f"{caller}: no such file {_short(path)} (pass a path or the XML text)")
        with open(path, "rb") as f:
            data, where = f.read(), path
    else:
        raise ValueError(f"{caller}: expected a path or the document's text, got {type(source).__name__}")
    if not data.strip():
        raise ValueError(f"{caller} {where}: the document is empty")
    return data, where


def _parse(data: bytes, where: str, caller: str = "from_urdf"):
    """The element tree of ``data``, by an expat parser that refuses a DOCTYPE when it meets one (module
    docstring); expat decodes the document first, so the refusal holds in every encoding."""

    def refuse(*_):
        raise ValueError(f"{caller} {where}: the document declares a DOCTYPE or ENTITY; refused (entity expansion and "
                         "external entities are unsafe, and robot files need neither)")  # fmt: skip

    builder = ET.TreeBuilder()
    parser = expat.ParserCreate()
    parser.StartDoctypeDeclHandler = refuse
    parser.EntityDeclHandler = refuse
    parser.StartElementHandler = builder.start
    parser.EndElementHandler = builder.end
    parser.CharacterDataHandler = builder.data
    try:
        parser.Parse(data, True)
        return builder.close()
    except (expat.ExpatError, AssertionError) as e:  # TreeBuilder asserts on a document without a root
        raise ValueError(f"{caller} {where}: malformed XML ({_short(str(e), 120)})") from None


def _floats(el, attr: str, where: str, n: int, default=None) -> np.ndarray:
    text = el.get(attr) if el is not None else None
    if text is None:
        if default is None:
            raise ValueError(f"URDF {where}: missing attribute {attr!r}")
        return np.asarray(default, dtype=float)
    words = text.split()
    if not all(_NUMBER.fullmatch(w) for w in words):
        raise ValueError(f"URDF {where}: {attr}={_short(text)} is not a list of numbers")
    out = np.array([float(x) for x in words], dtype=float)
    if out.shape != (n,) or not np.all(np.isfinite(out)):
        raise ValueError(f"URDF {where}: {attr}={_short(text)} must be {n} finite number{'s' * (n > 1)}")
    return out


def _origin(el, where: str):
    o = el.find("origin")
    return _floats(o, "xyz", f"{where} <origin>", 3, (0, 0, 0)), _floats(o, "rpy", f"{where} <origin>", 3, (0, 0, 0))


def _link(el) -> Link:
    name = el.get("name")
    if not name:
        raise ValueError("URDF <link>: missing attribute 'name'")
    where = f"<link name={_short(name)}>"
    inertial = el.find("inertial")
    if inertial is None:
        return Link(name)
    xyz, rpy = _origin(inertial, f"{where} <inertial>")
    mass_el = inertial.find("mass")
    if mass_el is None:
        raise ValueError(f"URDF {where} <inertial>: missing <mass>")
    m = float(_floats(mass_el, "value", f"{where} <mass>", 1)[0])
    if m < 0:
        raise ValueError(f"URDF {where} <mass>: value must be non-negative, got {m}")
    inertia_el = inertial.find("inertia")
    if inertia_el is None:
        I = np.zeros((3, 3))
    else:
        ixx, ixy, ixz, iyy, iyz, izz = (
            float(_floats(inertia_el, a, f"{where} <inertia>", 1)[0])
            for a in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
        )
        I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    R = rpy_matrix(rpy)  # the inertia is given in the inertial frame, rotated by rpy from the link frame
    return Link(name, m, tuple(xyz), R @ I @ R.T)


def _joint(el) -> Joint:
    name = el.get("name")
    if not name:
        raise ValueError("URDF <joint>: missing attribute 'name'")
    kind = el.get("type")
    where = f"<joint name={_short(name)}>"
    if kind == "planar":
        raise ValueError(f"URDF {where}: type 'planar' is not supported; use a floating joint or two prismatic joints")
    if kind not in _KIND:
        raise ValueError(f"URDF {where}: unknown type {kind!r}; supported: {sorted(_KIND)}")
    ends = []
    for tag in ("parent", "child"):
        e = el.find(tag)
        if e is None or not e.get("link"):
            raise ValueError(f"URDF {where}: missing <{tag} link=...>")
        ends.append(e.get("link"))
    xyz, rpy = _origin(el, where)
    axis = _floats(el.find("axis"), "xyz", f"{where} <axis>", 3, (1, 0, 0))
    if kind in ("revolute", "continuous", "prismatic") and not np.any(axis):
        raise ValueError(f"URDF {where} <axis>: the axis must be nonzero")
    coupling = {}
    mim = el.find("mimic")
    if mim is not None:
        if not mim.get("joint"):
            raise ValueError(f"URDF {where} <mimic>: missing attribute 'joint' (the leader)")
        coupling = {"mimic": mim.get("joint"),
                    "multiplier": float(_floats(mim, "multiplier", f"{where} <mimic>", 1, (1.0,))[0]),
                    "offset": float(_floats(mim, "offset", f"{where} <mimic>", 1, (0.0,))[0])}  # fmt: skip
    dyn = el.find("dynamics")
    damping = float(_floats(dyn, "damping", f"{where} <dynamics>", 1, (0.0,))[0]) if dyn is not None else 0.0
    if damping < 0:
        raise ValueError(f"URDF {where} <dynamics>: damping must be non-negative, got {damping}")
    lim = el.find("limit")
    limits = {}
    if lim is not None:
        for a in ("lower", "upper", "effort", "velocity"):
            if lim.get(a) is not None:
                limits[a] = float(_floats(lim, a, f"{where} <limit>", 1)[0])
    if "lower" in limits and "upper" in limits and limits["lower"] > limits["upper"]:
        raise ValueError(f"URDF {where} <limit>: lower={limits['lower']} is above upper={limits['upper']}")
    return Joint(name, _KIND[kind], ends[0], ends[1], tuple(xyz), tuple(rpy), tuple(axis), damping, **limits,
                 **coupling)  # fmt: skip


def from_urdf(source, *, mimic: str = "couple", lock=None, gravity=(0.0, 0.0, -9.81),
              floating_base: bool = False) -> Robot:  # fmt: skip
    """A ``Robot`` from a URDF file path or its XML text (``str`` or ``bytes``).

    Coordinates are the moving joints in depth-first order of the URDF tree (Pinocchio's order), named after the
    joints in ``coords``: one angle per revolute or continuous joint, one length per prismatic joint, and
    ``(x, y, z, q_x, q_y, q_z, q_w)`` per floating joint (a unit quaternion, held by a constraint). Gravity is
    ``(0, 0, −9.81)``; ``<dynamics damping>`` gives the forces ``−d q̇``. Links without ``<inertial>`` are
    massless frames. ``floating_base=True`` puts a free joint named ``root_joint`` between the world and the root
    link (Pinocchio's ``JointModelFreeFlyer`` root), with the coordinates ``root_joint.x … root_joint.qw`` first.

    ``mimic="couple"`` (Pinocchio's ``mimic=True``): a ``<mimic>`` joint follows its leader,
    ``q_m = multiplier · q_l + offset``, and has no coordinate; ``mimic="independent"`` (Pinocchio's default
    reading): it is a coordinate of its own. ``lock={joint: value}`` fixes those joints at those values
    (``pin.buildReducedModel``): they become fixed joints and leave ``coords``.
    """
    try:
        return _from_urdf(source, mimic, lock, gravity, floating_base)
    except ValueError as e:
        raise ValueError(bounded(str(e))) from None


def _from_urdf(source, mimic, lock, gravity, floating_base) -> Robot:
    floating_base = check_flag(floating_base, "from_urdf: floating_base")
    if mimic not in MIMIC:
        raise ValueError(f"from_urdf: mimic must be one of {MIMIC}, got {_short(mimic)}")
    check_gravity(gravity, "from_urdf: gravity")
    data, where = _read(source)
    root = _parse(data, where)
    if root.tag != "robot":
        raise ValueError(f"from_urdf {where}: the root element is <{_short(root.tag, 40)}>, expected <robot>")
    for el in root.iter():
        xacro = el.tag.startswith("xacro:") or any("${" in v for v in el.attrib.values())
        if xacro:
            raise ValueError(f"from_urdf {where}: the file is unexpanded xacro (<{_short(el.tag, 60)}>); run "
                             "`xacro file.urdf.xacro > file.urdf` first")  # fmt: skip
    links = [_link(el) for el in root.findall("link")]
    joints = [_joint(el) for el in root.findall("joint")]
    if not links:
        raise ValueError(f"from_urdf {where}: no <link> element")
    if floating_base:
        world = "world"
        while world in {link.name for link in links}:
            world += "_"
        roots = {link.name for link in links} - {j.child for j in joints}
        if len(roots) != 1:
            raise ValueError(f"from_urdf {where}: the links must form one tree with one root; roots: "
                             f"{_short(sorted(roots))}")  # fmt: skip
        links = [Link(world), *links]
        joints = [Joint("root_joint", "free", world, roots.pop()), *joints]
    try:
        return assemble(links, joints, gravity=gravity, name=root.get("name") or "robot", mimic=mimic, lock=lock)
    except ValueError as e:
        raise ValueError(f"from_urdf {where}: {e}") from None


BUNDLED = ("ur5", "double_pendulum")


def bundled_urdf(name: str) -> str:
    """The path of a URDF shipped with the package (from example-robot-data, BSD): ``"ur5"`` (Universal Robots'
    UR5, 6 revolute joints) or ``"double_pendulum"`` (a 2-link planar arm with joint damping)."""
    if name not in BUNDLED:
        raise ValueError(f"bundled_urdf: unknown robot {name!r}; choose one of {BUNDLED}")
    return os.path.join(os.path.dirname(__file__), "robots", f"{name}.urdf")
