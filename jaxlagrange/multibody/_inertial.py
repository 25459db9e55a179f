"""Inertial parameters as data: the flat vector, the inverse-dynamics regressor, and a physically consistent
parameterization.

``θ`` stacks each moving link's 10 standard parameters ``[m, m c, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` (about the
link frame; ``_model``) in the order of ``Robot.inertials``. ``L`` is linear in ``θ``, so the rigid-body joint
torques ``τ = d/dt ∂L/∂q̇ − ∂L/∂q`` are ``τ = Y(q, q̇, q̈) θ`` with ``Y = ∂τ/∂θ`` one ``jacfwd``.

Not every θ is a body: the pseudo-inertia ``J = [[Σ, m c], [m cᵀ, m]]`` with ``Σ = ½ tr(I) 1 − I`` must be positive
definite (Wensing, Kim and Slotine 2017). Rucker and Wensing (2022) write ``J = U Uᵀ`` with

    U = e^α [[e^d₁, s₁₂, s₁₃, t₁], [0, e^d₂, s₂₃, t₂], [0, 0, e^d₃, t₃], [0, 0, 0, 1]],

so any real ``φ = (α, d₁, d₂, d₃, s₁₂, s₂₃, s₁₃, t₁, t₂, t₃)`` is a physical body, and every physical body has
exactly one ``φ``: an unconstrained parameterization for fitting.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._model import Robot, _inertia_matrix


def _check(robot):
    if not isinstance(robot, Robot):
        raise ValueError(f"expected a jl.multibody.Robot, got {type(robot).__name__}")


def inertial_vector(robot: Robot) -> jax.Array:
    """``θ``, ``(10·links,)``: the moving links' standard parameters, in the regressor's column order."""
    _check(robot)
    tree = robot.tree
    return jnp.concatenate([jnp.asarray(robot.lagrangian.inertials[tree.links[i]]) for i in tree.bodies])


def regressor(robot: Robot) -> Callable:
    """``Y(q, q̇, q̈, t=0) -> (n, 10·links)`` with the rigid-body joint torques (inverse dynamics, no damping, no
    inputs) ``τ = d/dt ∂L/∂q̇ − ∂L/∂q = Y θ``, ``θ = inertial_vector(robot)``.

    ``L = θ·φ(q, q̇)`` with the features ``φ`` of ``Tree.features``, so ``Y = (d/dt ∂φ/∂q̇ − ∂φ/∂q)ᵀ``: the
    Euler–Lagrange operator applied to ``φ``'s entries, ``n`` forward tangents rather than one per parameter.
    On a free joint's quaternion coordinates ``τ`` is the Euler–Lagrange residual in the quaternion rates; add the
    multiplier term ``2 λ quat`` for the constrained motion.
    """
    _check(robot)
    tree, gravity = robot.tree, robot.lagrangian.gravity

    def Y(q, qdot, qddot, t=0.0):
        q, qdot, qddot = jnp.asarray(q), jnp.asarray(qdot), jnp.asarray(qddot)
        check_state_shapes("regressor", robot, q=q, qdot=qdot, qddot=qddot)

        def phi(q_, v_):
            return tree.feature_vector(gravity, q_, v_)

        dphi_dq = jax.jacfwd(phi, argnums=0)(q, qdot)
        _, dP = jax.jvp(lambda q_, v_: jax.jacfwd(phi, argnums=1)(q_, v_), (q, qdot), (qdot, qddot))
        return (dP - dphi_dq).T

    return Y


def check_state_shapes(caller: str, robot: Robot, **arrays) -> None:
    """A ``ValueError`` naming the argument whose last axis is not the robot's ``n`` coordinates."""
    n = len(robot.coords)
    for name, x in arrays.items():
        if np.ndim(x) < 1 or np.shape(x)[-1] != n:
            raise ValueError(f"{caller}: {name} must have shape (..., {n}) (one entry per coordinate, in coords "
                             f"order), got {np.shape(x)}")  # fmt: skip


def _check10(name: str, x) -> None:
    if np.shape(x) != (10,):
        raise ValueError(f"{name}: expected the 10 parameters of one body, shape (10,), got {np.shape(x)}")


def _pseudo_inertia(theta):
    I = _inertia_matrix(theta)
    Sigma = 0.5 * jnp.trace(I) * jnp.eye(3) - I
    h = theta[1:4]
    return jnp.block([[Sigma, h[:, None]], [h[None, :], theta[0][None, None]]])


def log_cholesky_to_inertial(phi) -> jax.Array:
    """The standard parameters ``θ (10,)`` of the log-Cholesky parameters ``φ (10,)`` (module docstring): always a
    physically consistent body (``J ≻ 0``: positive mass, inertia satisfying the triangle inequalities)."""
    _check10("log_cholesky_to_inertial", phi)
    phi = jnp.asarray(phi)
    a, d1, d2, d3, s12, s23, s13, t1, t2, t3 = (phi[k] for k in range(10))
    z = jnp.zeros_like(a)
    U = jnp.exp(a) * jnp.stack(
        [
            jnp.stack([jnp.exp(d1), s12, s13, t1]),
            jnp.stack([z, jnp.exp(d2), s23, t2]),
            jnp.stack([z, z, jnp.exp(d3), t3]),
            jnp.stack([z, z, z, jnp.ones_like(a)]),
        ]
    )
    J = U @ U.T
    Sigma, h, m = J[:3, :3], J[:3, 3], J[3, 3]
    I = jnp.trace(Sigma) * jnp.eye(3) - Sigma
    return jnp.concatenate([m[None], h, jnp.stack([I[0, 0], I[0, 1], I[1, 1], I[0, 2], I[1, 2], I[2, 2]])])


def inertial_to_log_cholesky(theta) -> jax.Array:
    """The inverse of ``log_cholesky_to_inertial``: ``φ (10,)`` of a physically consistent ``θ (10,)``.

    ``U`` is the upper-triangular factor of ``J = U Uᵀ``: with the exchange matrix ``P``, ``P J P = L Lᵀ`` (the
    ordinary Cholesky factor) and ``U = P L P``. Raises ``ValueError`` for a concrete ``θ`` that is not physical.
    """
    _check10("inertial_to_log_cholesky", theta)
    theta = jnp.asarray(theta)
    J = _pseudo_inertia(theta)
    if not isinstance(theta, jax.core.Tracer) and not bool(jnp.all(jnp.linalg.eigvalsh(J) > 0)):
        raise ValueError("inertial_to_log_cholesky: the parameters are not a physical body (pseudo-inertia not ≻ 0)")
    U = jnp.linalg.cholesky(J[::-1, ::-1])[::-1, ::-1]
    e = U[3, 3]
    a = jnp.log(e)
    V = U / e
    return jnp.stack(
        [a, jnp.log(V[0, 0]), jnp.log(V[1, 1]), jnp.log(V[2, 2]), V[0, 1], V[1, 2], V[0, 2], V[0, 3], V[1, 3], V[2, 3]]
    )
