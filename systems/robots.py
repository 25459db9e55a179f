"""Robots built from rigid bodies and joints with ``jl.multibody`` (z up, gravity ``−g ẑ``, motion in the x–z
plane): their Lagrangian comes from forward kinematics, not from a hand derivation.

Masses, inertias and ``g`` are data (a new value does not recompile); lengths are the kinematic tree's geometry,
fixed when the system is built (a new length builds a new tree, and compiles anew).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

import jaxlagrange as jl

from ._util import param, state

mb = jl.multibody
# joints about −y turn +x towards +z: a positive angle is counter-clockwise seen with x right and z up
_PLANE_AXIS = (0.0, -1.0, 0.0)


def _length(system: str, name: str, value) -> float:
    if isinstance(value, jax.core.Tracer):
        raise ValueError(f"{system}: {name} is geometry of the kinematic tree and must be a concrete number")
    return float(param(system, name, value, positive=True))


def _rod(name: str, m, l: float, along: int = 0) -> mb.Link:
    """A uniform thin rod of mass ``m`` and length ``l`` along the link's x (``along=0``) or z (``along=2``) axis,
    from the link origin: centre of mass at ``l/2``, ``I_c = m l²/12`` about the two transverse axes."""
    com = np.zeros(3)
    com[along] = l / 2
    factors = np.full(3, l * l / 12)
    factors[along] = 0.0
    return mb.Link(name, m, tuple(com), jnp.diag(m * factors))


def _finish(robot, name, params, q0, qdot0, n):
    return robot.replace(
        name=name, params=dict(params), q0=state(name, "q0", q0, n), qdot0=state(name, "qdot0", qdot0, n)
    )


def planar_arm(*, m1=1.0, m2=0.8, l1=1.0, l2=0.7, g=9.81, b=0.1, q0=(0.5, 0.8), qdot0=(0.0, 0.0)) -> jl.System:
    """A two-link (2R) arm in the vertical x–z plane: uniform rods ``m₁, l₁`` and ``m₂, l₂`` on revolute joints
    (angles ``q₁`` from the horizontal, ``q₂`` relative), viscous joint damping ``b`` (forces ``−b q̇``).

    ``L = ½ m₁ |v_c1|² + ½ (m₁l₁²/12) q̇₁² + ½ m₂ |v_c2|² + ½ (m₂l₂²/12)(q̇₁ + q̇₂)² − g (m₁ z_c1 + m₂ z_c2)`` with
    ``z_c1 = (l₁/2) sin q₁`` and ``z_c2 = l₁ sin q₁ + (l₂/2) sin(q₁ + q₂)``.
    """
    name = "planar_arm"
    p = {"m1": param(name, "m1", m1, positive=True), "m2": param(name, "m2", m2, positive=True),
         "l1": _length(name, "l1", l1), "l2": _length(name, "l2", l2), "g": param(name, "g", g),
         "b": param(name, "b", b)}  # fmt: skip
    links = [mb.Link("base"), _rod("link1", p["m1"], p["l1"]), _rod("link2", p["m2"], p["l2"]), mb.Link("tip")]
    joints = [
        mb.Joint("shoulder", "revolute", "base", "link1", axis=_PLANE_AXIS, damping=p["b"]),
        mb.Joint("elbow", "revolute", "link1", "link2", xyz=(p["l1"], 0.0, 0.0), axis=_PLANE_AXIS, damping=p["b"]),
        mb.Joint("tool", "fixed", "link2", "tip", xyz=(p["l2"], 0.0, 0.0)),
    ]
    robot = mb.assemble(links, joints, gravity=(0.0, 0.0, -p["g"]))
    return _finish(robot, name, p, q0, qdot0, 2)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RotorThrust:
    """The generalized forces of two rotor thrusts ``f₁, f₂`` along the body's z axis, at ``±d`` on its x axis:
    ``Q = ((f₁ + f₂)(−sin θ), (f₁ + f₂) cos θ, d (f₁ − f₂))`` on ``(x, z, θ)``."""

    f1: float
    f2: float
    d: float

    def __call__(self, q, qdot, t):
        f = self.f1 + self.f2
        return jnp.stack([-f * jnp.sin(q[2]), f * jnp.cos(q[2]), self.d * (self.f1 - self.f2)])


def planar_quadrotor(*, m=0.5, J=0.01, d=0.2, g=9.81, f1=None, f2=None, q0=(0.0, 1.0, 0.3),
                     qdot0=(0.0, 0.0, 0.0)) -> jl.System:  # fmt: skip
    """A planar quadrotor: a rigid body of mass ``m`` and pitch inertia ``J`` moving in the x–z plane on two
    prismatic joints and a revolute one (``(x, z, θ)``), with two rotor thrusts ``f₁, f₂`` (default: hover,
    ``m g / 2`` each) along its z axis at ``±d``.

    ``L = ½ m (ẋ² + ż²) + ½ J θ̇² − m g z``, forces ``Q = ((f₁ + f₂)(−sin θ), (f₁ + f₂) cos θ, d (f₁ − f₂))``. Tilted
    at hover thrust it accelerates sideways: ``ẍ = −g sin θ``.
    """
    name = "planar_quadrotor"
    p = {"m": param(name, "m", m, positive=True), "J": param(name, "J", J, positive=True),
         "d": param(name, "d", d, positive=True), "g": param(name, "g", g)}  # fmt: skip
    p["f1"] = param(name, "f1", 0.5 * p["m"] * p["g"] if f1 is None else f1)
    p["f2"] = param(name, "f2", 0.5 * p["m"] * p["g"] if f2 is None else f2)
    body = mb.Link("body", p["m"], (0.0, 0.0, 0.0), p["J"] * jnp.eye(3))
    links = [mb.Link("world"), mb.Link("carriage_x"), mb.Link("carriage_z"), body]
    joints = [
        mb.Joint("x", "prismatic", "world", "carriage_x", axis=(1.0, 0.0, 0.0)),
        mb.Joint("z", "prismatic", "carriage_x", "carriage_z", axis=(0.0, 0.0, 1.0)),
        mb.Joint("pitch", "revolute", "carriage_z", "body", axis=_PLANE_AXIS),
    ]
    robot = mb.assemble(links, joints, gravity=(0.0, 0.0, -p["g"]))
    robot = robot.with_inputs(RotorThrust(p["f1"], p["f2"], p["d"]))
    robot = robot.replace(coords=("x", "z", "theta"))
    return _finish(robot, name, p, q0, qdot0, 3)


def cart_force(F, q, qdot, t):
    """A constant horizontal force ``F`` on the cart: ``Q = (F, 0)``."""
    return jnp.stack([F + 0.0 * q[0], 0.0 * q[1]])


def cart_pole_multibody(*, M=1.0, m=0.3, l=0.8, g=9.81, F=0.0, q0=(0.0, 0.3), qdot0=(0.0, 0.0)) -> jl.System:
    """A cart-pole from bodies: a cart of mass ``M`` on a prismatic joint (``x``) and a uniform pole ``m, l`` on a
    revolute joint (``θ`` from the upright, positive towards +x), with a horizontal force ``F`` on the cart.

    ``L = ½ (M + m) ẋ² + ½ m l ẋ θ̇ cos θ + ½ (m l²/3) θ̇² − ½ m g l cos θ``, ``Q = (F, 0)``.
    """
    name = "cart_pole_multibody"
    p = {"M": param(name, "M", M, positive=True), "m": param(name, "m", m, positive=True),
         "l": _length(name, "l", l), "g": param(name, "g", g), "F": param(name, "F", F)}  # fmt: skip
    links = [mb.Link("rail"), mb.Link("cart", p["M"]), _rod("pole", p["m"], p["l"], along=2), mb.Link("pole_tip")]
    joints = [
        mb.Joint("x", "prismatic", "rail", "cart", axis=(1.0, 0.0, 0.0)),
        mb.Joint("theta", "revolute", "cart", "pole", axis=(0.0, 1.0, 0.0)),
        mb.Joint("tip", "fixed", "pole", "pole_tip", xyz=(0.0, 0.0, p["l"])),
    ]
    robot = mb.assemble(links, joints, gravity=(0.0, 0.0, -p["g"]))
    robot = robot.with_inputs(Partial(cart_force, p["F"]))
    return _finish(robot, name, p, q0, qdot0, 2)

