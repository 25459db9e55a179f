"""Systems with velocity (nonholonomic) constraints ``A(q, t) q̇ + a(q, t) = 0``, beyond the seed's holonomic ones.

They use the same multiplier machinery: ``M q̈ = f + Aᵀ λ`` with ``A q̈ + Ȧ q̇ + ȧ = 0``. The constraint cannot be
integrated to a condition on ``q`` alone, so no choice of generalized coordinates removes it.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax.tree_util import Partial

import jaxlagrange as jl

from ._util import param, state


def knife_edge_lagrangian(p, q, qdot, t):
    """A knife edge (skate) of mass ``m`` and moment of inertia ``I`` on a plane inclined at ``α``, ``x`` downhill:

    ``L = ½ m (ẋ² + ẏ²) + ½ I θ̇² + m g sin α · x``.
    """
    return (
        0.5 * p["m"] * (qdot[0] ** 2 + qdot[1] ** 2)
        + 0.5 * p["I"] * qdot[2] ** 2
        + p["m"] * p["g"] * jnp.sin(p["alpha"]) * q[0]
    )


def knife_edge_constraint(p, q, qdot, t):
    """No sideways slip: the velocity lies along the blade, ``ẋ sin θ − ẏ cos θ = 0``."""
    return jnp.stack([qdot[0] * jnp.sin(q[2]) - qdot[1] * jnp.cos(q[2])])


def knife_edge_positions(p, q, t):
    """The blade as a segment of length ``blade`` centred on ``(x, y)`` along ``θ``, ``(2, 2)``."""
    d = 0.5 * p["blade"] * jnp.stack([jnp.cos(q[2]), jnp.sin(q[2])])
    c = q[:2]
    return jnp.stack([c - d, c + d])


def knife_edge(*, m=1.0, I=0.2, g=9.81, alpha=0.3, blade=0.4, q0=(0.0, 0.0, 0.0), qdot0=(0.0, 0.0, 2.0)) -> jl.System:
    """Knife edge on an inclined plane, coordinates ``(x, y, θ)``. With ``θ = ωt`` from rest at the origin it moves
    on the cycloid-like ``x = (g sin α / 2ω²) sin² ωt``, ``y = (g sin α / 2ω²)(ωt − ½ sin 2ωt)``: it never slides
    down the slope on average."""
    name = "knife_edge"
    p = {
        "m": param(name, "m", m, positive=True),
        "I": param(name, "I", I, positive=True),
        "g": param(name, "g", g),
        "alpha": param(name, "alpha", alpha),
        "blade": param(name, "blade", blade, positive=True),
    }
    return jl.System(
        Partial(knife_edge_lagrangian, p),
        velocity_constraints=Partial(knife_edge_constraint, p),
        q0=state(name, "q0", q0, 3),
        qdot0=state(name, "qdot0", qdot0, 3),
        positions=Partial(knife_edge_positions, p),
        params=dict(p),
        links=((0, 1),),
        coords=("x", "y", "theta"),
        name=name,
    )


def rolling_disk_lagrangian(p, q, qdot, t):
    """A vertical disk (mass ``m``, radius ``R``) rolling on the plane: contact point ``(x, y)``, heading ``θ``,
    rolling angle ``φ``: ``L = ½ m (ẋ² + ẏ²) + ½ (m R²/4) θ̇² + ½ (m R²/2) φ̇²``."""
    m, R = p["m"], p["R"]
    return 0.5 * m * (qdot[0] ** 2 + qdot[1] ** 2) + 0.125 * m * R**2 * qdot[2] ** 2 + 0.25 * m * R**2 * qdot[3] ** 2


def rolling_disk_constraint(p, q, qdot, t):
    """Rolling without slipping: ``ẋ = R φ̇ cos θ``, ``ẏ = R φ̇ sin θ``."""
    R, th = p["R"], q[2]
    return jnp.stack([qdot[0] - R * qdot[3] * jnp.cos(th), qdot[1] - R * qdot[3] * jnp.sin(th)])


def rolling_disk_positions(p, q, t):
    """The contact point and the disk's top, seen from above as a segment along the heading, ``(2, 2)``."""
    d = p["R"] * jnp.stack([jnp.cos(q[2]), jnp.sin(q[2])])
    return jnp.stack([q[:2] - d, q[:2] + d])


def rolling_disk(*, m=1.0, R=0.3, theta0=0.0, thetadot0=0.8, phidot0=2.0) -> jl.System:
    """Vertical rolling disk, coordinates ``(x, y, θ, φ)``. ``θ̇`` and ``φ̇`` are conserved and the contact point
    runs on a circle of radius ``R φ̇ / θ̇``."""
    name = "rolling_disk"
    p = {"m": param(name, "m", m, positive=True), "R": param(name, "R", R, positive=True)}
    th0 = jnp.asarray(theta0, dtype=jnp.result_type(float))
    q0 = jnp.stack([jnp.zeros_like(th0), jnp.zeros_like(th0), th0, jnp.zeros_like(th0)])
    qdot0 = jnp.stack(
        [
            p["R"] * phidot0 * jnp.cos(th0),
            p["R"] * phidot0 * jnp.sin(th0),
            jnp.asarray(thetadot0, th0.dtype),
            jnp.asarray(phidot0, th0.dtype),
        ]
    )
    return jl.System(
        Partial(rolling_disk_lagrangian, p),
        velocity_constraints=Partial(rolling_disk_constraint, p),
        q0=q0,
        qdot0=qdot0,
        positions=Partial(rolling_disk_positions, p),
        params=dict(p),
        links=((0, 1),),
        coords=("x", "y", "theta", "phi"),
        name=name,
    )
