"""Frames of a robot: the placement of any link's frame in the world and its Jacobian, and the inverse dynamics.

A frame is a link of the tree, massless ones included (a URDF's tool frame or sensor link): ``(R, p)`` with
``x_world = R x_frame + p``, from ``Tree.frames`` (the same forward kinematics as the Lagrangian). Its Jacobian
``J (6, n)`` gives the velocity of the frame's origin and the frame's angular velocity, both in world-aligned axes
(Pinocchio's ``LOCAL_WORLD_ALIGNED``):

    [ṗ; ω] = J(q) q̇,    J = [∂p/∂q; vee((∂R/∂q_k) Rᵀ) for each k].

The columns are the rates of the Robot's own coordinates: for a free joint its seven ``(x, y, z, q_x, q_y, q_z,
q_w)``, where Pinocchio's ``v`` has six (the body-frame linear and angular velocity). With ``q̇ = T(q) v``
(``ṗ = R v_lin``, ``quaṫ = ½ quat ⊗ (ω_body, 0)``), ``J T`` is Pinocchio's Jacobian. ``R`` depends on the
direction of the quaternion alone, so a rate along ``quat`` (off the constraint's tangent) moves nothing.

The inverse dynamics ``τ = M(q) q̈ − f(q, q̇)`` come from the Lagrangian's Euler–Lagrange terms, by whichever
backend serves them (the tree's own recursion where it has one, else autodiff of ``L``), so they are the
engine's dynamics exactly, without damping or inputs.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .._dynamics import el_terms
from .._problem import make_problem
from ._model import Robot, _short


def _robot(caller: str, robot) -> Robot:
    if not isinstance(robot, Robot):
        raise ValueError(f"{caller}: expected a jl.multibody.Robot, got {type(robot).__name__}")
    return robot


def _frame_index(caller: str, robot: Robot, frame) -> int:
    links = robot.tree.links
    if not isinstance(frame, str) or frame not in links:
        few = ", ".join(repr(x) for x in links[-6:])
        raise ValueError(f"{caller}: no frame named {_short(frame)}; frames are the robot's links, e.g. {few} "
                         f"({len(links)} in robot.tree.links)")  # fmt: skip
    return links.index(frame)


def _check_q(caller: str, robot: Robot, name: str, x) -> None:
    n = len(robot.coords)
    if np.shape(x) != (n,):
        raise ValueError(f"{caller}: {name} must have shape ({n},) (one entry per coordinate; vmap for a batch), got "
                         f"{np.shape(x)}")  # fmt: skip


def frame_placement(robot: Robot, frame: str) -> Callable:
    """``(q) -> (R (3, 3), p (3,))``: the frame of the link ``frame`` in the world, ``x_world = R x_frame + p``."""
    robot = _robot("frame_placement", robot)
    i = _frame_index("frame_placement", robot, frame)

    def placement(q):
        q = jnp.asarray(q)
        _check_q("frame_placement", robot, "q", q)
        q = jnp.asarray(q, dtype=jnp.result_type(q, float))
        R, p = robot.tree.frames(robot.full_coordinates(q))[i]
        return jnp.asarray(R, q.dtype), jnp.broadcast_to(jnp.asarray(p, q.dtype), (3,))

    return placement


def frame_jacobian(robot: Robot, frame: str) -> Callable:
    """``(q) -> J (6, n)``: ``[ṗ; ω] = J q̇``, the linear velocity of the frame's origin then the frame's angular
    velocity, in world-aligned axes (Pinocchio's ``LOCAL_WORLD_ALIGNED``); columns in ``coords`` order, a free
    joint's seven coordinate rates included (module docstring)."""
    placement = frame_placement(robot, frame)

    def jacobian(q):
        q = jnp.asarray(q)
        _check_q("frame_jacobian", robot, "q", q)
        q = jnp.asarray(q, dtype=jnp.result_type(q, float))
        (R, _), (dR, dp) = placement(q), jax.jacfwd(placement)(q)
        W = jnp.einsum("ijk,lj->ilk", dR, R)  # (∂R/∂q_k) Rᵀ, skew: ω's components below
        return jnp.concatenate([dp, jnp.stack([W[2, 1], W[0, 2], W[1, 0]])])

    return jacobian


def inverse_dynamics(robot: Robot) -> Callable:
    """``(q, q̇, q̈, t=0) -> τ (n,)``: the rigid-body joint torques (forces on lengths) ``τ = M(q) q̈ − f(q, q̇)``
    of the Euler–Lagrange equations ``M q̈ = f + τ``, without damping or inputs (MJCF armature and springs, part of
    the Lagrangian, included). On a free joint's coordinates ``τ`` is the residual in the quaternion rates; for the
    constrained motion add the multiplier's ``2 λ quat``."""
    robot = _robot("inverse_dynamics", robot)
    problem = make_problem(robot.lagrangian)

    def tau(q, qdot, qddot, t=0.0):
        for name, x in (("q", q), ("qdot", qdot), ("qddot", qddot)):
            _check_q("inverse_dynamics", robot, name, x)
        dtype = jnp.result_type(q, qdot, qddot, float)
        q, qdot, qddot = (jnp.asarray(x, dtype=dtype) for x in (q, qdot, qddot))
        M, f = el_terms(problem, q, qdot, t)
        return M @ qddot - f

    return tau
