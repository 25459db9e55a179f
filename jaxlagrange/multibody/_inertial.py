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

from . import _tree
from ._model import Robot, _inertia_matrix


def _check(robot):
    if not isinstance(robot, Robot):
        raise ValueError(f"expected a jl.multibody.Robot, got {type(robot).__name__}")


def _offset(tree, link: int, owner: int) -> tuple[np.ndarray, np.ndarray]:
    """``(R, p)`` of link ``link``'s frame in link ``owner``'s frame, through the fixed joints between them."""
    R, p = np.eye(3), np.zeros(3)
    while link != owner:
        Ro, po = (np.asarray(a, dtype=float) for a in tree.origins[link])
        R, p = Ro @ R, Ro @ p + po
        link = tree.parents[link]
    return R, p


def moved_parameters(theta, R, p) -> jax.Array:
    """The standard parameters of a body given as ``θ`` about a frame ``l``, about a frame in which ``l`` sits at
    ``(R, p)``: ``m' = m``, ``h' = R h + m p`` and ``I' = R I Rᵀ + m (pᵀp 1 − p pᵀ) + 2 (pᵀh̃) 1 − p h̃ᵀ − h̃ pᵀ``,
    ``h̃ = R h`` (``I = Σ m (rᵀr 1 − r rᵀ)`` with ``r' = R r + p``)."""
    theta = jnp.asarray(theta)
    m, h = theta[0], theta[1:4] @ R.T
    I = R @ _inertia_matrix(theta) @ R.T + m * (p @ p * np.eye(3) - np.outer(p, p))
    I = I + 2 * jnp.dot(p, h) * np.eye(3) - jnp.outer(p, h) - jnp.outer(h, p)
    return jnp.concatenate([m[None], h + m * p, jnp.stack([I[0, 0], I[0, 1], I[1, 1], I[0, 2], I[1, 2], I[2, 2]])])


def inertial_vector(robot: Robot, *, merge: bool = True) -> jax.Array:
    """``θ``, in the regressor's column order: ``(10·bodies,)``, one body per moving joint (its link with the links
    fixed to it merged, about the joint's link frame: Pinocchio's ``model.inertias`` order), or with
    ``merge=False`` ``(10·links,)``, each moving link's own parameters (``Robot.inertials``' order)."""
    _check(robot)
    tree, inertials = robot.tree, robot.lagrangian.inertials
    per_link = [jnp.asarray(inertials[tree.links[i]]) for i in tree.bodies]
    if not merge:
        return jnp.concatenate(per_link)
    merged = {}
    for i, owner, th in zip(tree.bodies, tree.owners(), per_link):
        th = th if i == owner else moved_parameters(th, *_offset(tree, i, owner))
        merged[owner] = th if owner not in merged else merged[owner] + th
    return jnp.concatenate(list(merged.values()))


def regressor(robot: Robot, *, merge: bool = True) -> Callable:
    """``Y(q, q̇, q̈, t=0) -> (n, 10·bodies)`` with the rigid-body joint torques (inverse dynamics, no damping, no
    inputs) ``τ = d/dt ∂L/∂q̇ − ∂L/∂q = Y θ``, ``θ = inertial_vector(robot, merge=merge)``: by default 10 columns per
    moving joint (the links fixed to a moving link merged into it, Pinocchio's ``computeJointTorqueRegressor``),
    with ``merge=False`` 10 per moving link.

    ``L = θ·φ(q, q̇)`` with the features ``φ`` of ``Tree.features``, so ``Y = (d/dt ∂φ/∂q̇ − ∂φ/∂q)ᵀ``: the
    Euler–Lagrange operator applied to ``φ``'s entries, ``n`` forward tangents rather than one per parameter. A
    link fixed to a moving link has the energy of its parameters moved into that link's frame (``moved_parameters``)
    with that link's features, so merging keeps the owners' columns. For mimic joints (``Robot.coupling``,
    ``q_full = G q + b``) ``Y = Gᵀ Y_full(G q + b, G q̇, G q̈)``. On a free joint's quaternion coordinates ``τ`` is the
    Euler–Lagrange residual in the quaternion rates; add the multiplier term ``2 λ quat`` for the constrained motion
    (there the merged and per-link forms agree, their quaternion regularizers differing only off the constraint).
    """
    _check(robot)
    tree, gravity, coupling = robot.tree, robot.lagrangian.gravity, robot.coupling
    if merge:
        owners = tree.owners()
        keep = np.concatenate([np.arange(10 * j, 10 * j + 10) for j, (i, o) in enumerate(zip(tree.bodies, owners))
                               if i == o])  # fmt: skip
    else:
        keep = None
    loops = _tree.supported(tree)

    def Y(q, qdot, qddot, t=0.0):
        q, qdot, qddot = jnp.asarray(q), jnp.asarray(qdot), jnp.asarray(qddot)
        check_state_shapes("regressor", robot, q=q, qdot=qdot, qddot=qddot)
        if coupling is not None:
            q, qdot, qddot = coupling.full(q), coupling.rate(qdot), coupling.rate(qddot)

        if loops:
            # the loops' inverse dynamics, linear in θ (multibody/_tree): a program that does not grow with the tree
            Yfull = _tree.regressor(tree, gravity, q, qdot, qddot)
            Yfull = Yfull if keep is None else Yfull[:, keep]
        else:
            def phi(q_, v_):
                f = tree.feature_vector(gravity, q_, v_)
                return f if keep is None else f[keep]

            dphi_dq = jax.jacfwd(phi, argnums=0)(q, qdot)
            _, dP = jax.jvp(lambda q_, v_: jax.jacfwd(phi, argnums=1)(q_, v_), (q, qdot), (qdot, qddot))
            Yfull = (dP - dphi_dq).T
        return Yfull if coupling is None else coupling.reduce(Yfull.T).T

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
