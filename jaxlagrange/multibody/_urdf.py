"""URDF in: the kinematic and inertial subset, parsed with the standard library's ``xml.etree``.

Read: ``<link>`` with ``<inertial>`` (``<origin xyz rpy>``, ``<mass value>``, ``<inertia ixx … izz>``),
``<joint type>`` for ``revolute``, ``continuous``, ``prismatic``, ``fixed`` and ``floating`` (a free joint),
``<parent>``, ``<child>``, ``<origin xyz rpy>``, ``<axis xyz>`` (default ``1 0 0``), ``<limit>`` (kept, not
enforced) and ``<dynamics damping>`` (the viscous force ``−d q̇``). Meshes, visuals, collisions, transmissions and
Gazebo tags are ignored: the dynamics need none of them.

Left out on purpose, refused with the element named: ``<mimic>`` (a coupling of coordinates), ``planar`` joints,
and Coulomb ``<dynamics friction>`` is ignored (a force ``−f sign q̇`` is non-smooth, which the smooth integrators
and the derivatives through them do not handle; add it as an input if needed).

Hostile files: a document with a ``<!DOCTYPE`` or ``<!ENTITY`` declaration is refused before it reaches the parser,
so neither entity expansion ("billion laughs") nor external entities can occur (``xml.etree`` itself does not fetch
external entities, but does expand internal ones).
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET

import numpy as np

from ._model import Joint, Link, Robot, assemble
from ._spatial import rpy_matrix

_KIND = {"revolute": "revolute", "continuous": "continuous", "prismatic": "prismatic", "fixed": "fixed",
         "floating": "free"}  # fmt: skip
_DECLARATION = re.compile(rb"<!\s*(DOCTYPE|ENTITY)", re.IGNORECASE)


def _read(source) -> tuple[bytes, str]:
    if isinstance(source, os.PathLike) or (isinstance(source, str) and "<" not in source):
        path = os.fspath(source)
        if not os.path.isfile(path):
            raise ValueError(f"from_urdf: no such file {path!r} (pass a path or the XML text)")
        with open(path, "rb") as f:
            return f.read(), path
    if isinstance(source, str):
        return source.encode("utf-8"), "<string>"
    if isinstance(source, bytes):
        return source, "<bytes>"
    raise ValueError(f"from_urdf: expected a path or the URDF text, got {type(source).__name__}")


def _floats(el, attr: str, where: str, n: int, default=None) -> np.ndarray:
    text = el.get(attr) if el is not None else None
    if text is None:
        if default is None:
            raise ValueError(f"URDF {where}: missing attribute {attr!r}")
        return np.asarray(default, dtype=float)
    try:
        out = np.array([float(x) for x in text.split()], dtype=float)
    except ValueError:
        raise ValueError(f"URDF {where}: {attr}={text!r} is not a list of numbers") from None
    if out.shape != (n,) or not np.all(np.isfinite(out)):
        raise ValueError(f"URDF {where}: {attr}={text!r} must be {n} finite number{'s' * (n > 1)}")
    return out


def _origin(el, where: str):
    o = el.find("origin")
    return _floats(o, "xyz", f"{where} <origin>", 3, (0, 0, 0)), _floats(o, "rpy", f"{where} <origin>", 3, (0, 0, 0))


def _link(el) -> Link:
    name = el.get("name")
    if not name:
        raise ValueError("URDF <link>: missing attribute 'name'")
    where = f"<link name={name!r}>"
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
    where = f"<joint name={name!r}>"
    if el.find("mimic") is not None:
        raise ValueError(f"URDF {where} <mimic>: mimic joints are not supported (they couple two coordinates)")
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
    return Joint(name, _KIND[kind], ends[0], ends[1], tuple(xyz), tuple(rpy), tuple(axis), damping, **limits)


def from_urdf(source, *, gravity=(0.0, 0.0, -9.81), floating_base: bool = False) -> Robot:
    """A ``Robot`` from a URDF file path or its XML text.

    Coordinates are the moving joints in depth-first order of the URDF tree (Pinocchio's order), named after the
    joints in ``coords``: one angle per revolute or continuous joint, one length per prismatic joint, and
    ``(x, y, z, q_x, q_y, q_z, q_w)`` per floating joint (a unit quaternion, held by a constraint). Gravity is
    ``(0, 0, −9.81)``; ``<dynamics damping>`` gives the forces ``−d q̇``. Links without ``<inertial>`` are
    massless frames. ``floating_base=True`` puts a free joint named ``root_joint`` between the world and the root
    link (Pinocchio's ``JointModelFreeFlyer`` root), with the coordinates ``root_joint.x … root_joint.qw`` first.
    """
    data, where = _read(source)
    if _DECLARATION.search(data):
        raise ValueError(
            f"from_urdf {where}: the document declares a DOCTYPE or ENTITY; refused (entity expansion and external "
            "entities are unsafe, and URDF needs neither)"
        )
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        raise ValueError(f"from_urdf {where}: malformed XML ({e})") from None
    if root.tag != "robot":
        raise ValueError(f"from_urdf {where}: the root element is <{root.tag}>, expected <robot>")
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
            raise ValueError(f"from_urdf {where}: the links must form one tree with one root; roots: {sorted(roots)}")
        links = [Link(world), *links]
        joints = [Joint("root_joint", "free", world, roots.pop()), *joints]
    try:
        return assemble(links, joints, gravity=gravity, name=root.get("name") or "robot")
    except ValueError as e:
        raise ValueError(f"from_urdf {where}: {e}") from None


BUNDLED = ("ur5", "double_pendulum")


def bundled_urdf(name: str) -> str:
    """The path of a URDF shipped with the package (from example-robot-data, BSD): ``"ur5"`` (Universal Robots'
    UR5, 6 revolute joints) or ``"double_pendulum"`` (a 2-link planar arm with joint damping)."""
    if name not in BUNDLED:
        raise ValueError(f"bundled_urdf: unknown robot {name!r}; choose one of {BUNDLED}")
    return os.path.join(os.path.dirname(__file__), "robots", f"{name}.urdf")
