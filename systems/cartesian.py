"""Constrained systems in Cartesian coordinates, held on ``C_α(q, t) = 0`` by Lagrange multipliers (seed:
``L̃ = L + λ^α C_α``). Each is the twin of a system in ``pendulums``: same physics, constraints imposed instead of
solved. Every Cartesian coordinate carries mass, so ``∂²L/∂q̇²`` is positive definite; ``y`` is up, gravity
``−g ŷ`` (``−g ẑ`` in space). Default states lie exactly on the constraint surface with velocities tangent to it;
they are built from the same angles as the twins' defaults.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax.tree_util import Partial

import jaxlagrange as jl

from ._util import vec
from .pendulums import _double_params, _driven_params, _plane_params, _sliding_params


def _rod(a, b, l):
    """``|b − a|² − l²``: a rigid rod of length ``l`` between the points ``a`` and ``b``."""
    d = b - a
    return jnp.dot(d, d) - l**2


def points2(q, t):
    """Stacked plane points ``(x₁, y₁, x₂, y₂, …)`` as ``(k, 2)``."""
    return jnp.reshape(q, (-1, 2))


def points3(q, t):
    return jnp.reshape(q, (-1, 3))


# --- plane pendulum -------------------------------------------------------------------------------------------


def plane_pendulum_cartesian_lagrangian(p, q, qdot, t):
    """``L = ½ m (ẋ² + ẏ²) − m g y``."""
    return 0.5 * p["m"] * jnp.dot(qdot, qdot) - p["m"] * p["g"] * q[1]


def plane_pendulum_cartesian_constraint(p, q, t):
    """``C = x² + y² − l²``, shape ``(1,)``."""
    return jnp.stack([jnp.dot(q, q) - p["l"] ** 2])


def plane_pendulum_cartesian(*, m=1.0, l=1.0, g=9.81, phi0=2.0, phidot0=0.0) -> jl.System:
    """Plane pendulum in ``(x, y)`` with ``C = x² + y² − l²`` (seed):
    ``L̃ = ½ m (ẋ² + ẏ²) − m g y + λ (x² + y² − l²)``, multiplier ``λ = −(m / 2l²)(ẋ² + ẏ² − g y)``.

    The default state is ``plane_pendulum``'s: ``(x, y) = (l sin φ₀, −l cos φ₀)``, ``v = l φ̇₀ (cos φ₀, sin φ₀)``.
    """
    name = "plane_pendulum_cartesian"
    p = _plane_params(name, m, l, g)
    l = p["l"]
    c, s = jnp.cos(phi0), jnp.sin(phi0)
    return jl.System(
        Partial(plane_pendulum_cartesian_lagrangian, p),
        constraints=Partial(plane_pendulum_cartesian_constraint, p),
        q0=vec(l * s, -l * c),
        qdot0=vec(l * c * phidot0, l * s * phidot0),
        positions=points2,
        params=dict(p),
        links=((-1, 0),),
        coords=("x", "y"),
        name=name,
    )


# --- spherical pendulum ---------------------------------------------------------------------------------------


def spherical_pendulum_cartesian_lagrangian(p, q, qdot, t):
    """``L = ½ m (ẋ² + ẏ² + ż²) − m g z``."""
    return 0.5 * p["m"] * jnp.dot(qdot, qdot) - p["m"] * p["g"] * q[2]


def spherical_pendulum_cartesian_constraint(p, q, t):
    """``C = x² + y² + z² − l²`` (seed), shape ``(1,)``."""
    return jnp.stack([jnp.dot(q, q) - p["l"] ** 2])


def spherical_pendulum_cartesian(
    *, m=1.0, l=1.0, g=9.81, theta0=2.0, phi0=0.0, thetadot0=0.0, phidot0=2.5
) -> jl.System:
    """Spherical pendulum in ``(x, y, z)`` with ``C = x² + y² + z² − l²`` and ``V = m g z``:
    ``m r̈ = −m g ẑ + 2 λ r``, so ``λ = −(m / 2l²)(ṙ² − g z)`` (dot with ``r`` and use ``r·r̈ = −ṙ²``).

    The default state is ``spherical_pendulum``'s, mapped by ``r = l (sin θ cos φ, sin θ sin φ, cos θ)``.
    """
    name = "spherical_pendulum_cartesian"
    p = _plane_params(name, m, l, g)
    l = p["l"]
    st, ct, sp, cp = jnp.sin(theta0), jnp.cos(theta0), jnp.sin(phi0), jnp.cos(phi0)
    q0 = vec(l * st * cp, l * st * sp, l * ct)
    qdot0 = vec(
        l * (ct * cp * thetadot0 - st * sp * phidot0),
        l * (ct * sp * thetadot0 + st * cp * phidot0),
        -l * st * thetadot0,
    )
    return jl.System(
        Partial(spherical_pendulum_cartesian_lagrangian, p),
        constraints=Partial(spherical_pendulum_cartesian_constraint, p),
        q0=q0,
        qdot0=qdot0,
        positions=points3,
        params=dict(p),
        links=((-1, 0),),
        coords=("x", "y", "z"),
        name=name,
    )


# --- two plane masses (double pendulum, sliding and driven supports) --------------------------------------------


def two_masses_lagrangian(p, q, qdot, t):
    """``L = ½ m₁ (ẋ₁² + ẏ₁²) + ½ m₂ (ẋ₂² + ẏ₂²) − m₁ g y₁ − m₂ g y₂`` on ``q = (x₁, y₁, x₂, y₂)``."""
    m1, m2, g = p["m1"], p["m2"], p["g"]
    return (
        0.5 * m1 * (qdot[0] ** 2 + qdot[1] ** 2)
        + 0.5 * m2 * (qdot[2] ** 2 + qdot[3] ** 2)
        - m1 * g * q[1]
        - m2 * g * q[3]
    )


def double_pendulum_cartesian_constraint(p, q, t):
    """The seed's ``x₁² + y₁² − l₁² = 0`` and ``(x₂ − x₁)² + (y₂ − y₁)² − l₂² = 0``, shape ``(2,)``."""
    r1, r2 = q[0:2], q[2:4]
    return jnp.stack([jnp.dot(r1, r1) - p["l1"] ** 2, _rod(r1, r2, p["l2"])])


def _two_bobs(l1, th1, w1, l2, th2, w2, x0=0.0, xdot0=0.0):
    """Positions and velocities of a bob on rod ``l1`` hung from ``(x0, 0)`` and a second bob on rod ``l2`` below
    it, from the angles from the downward vertical."""
    x1, y1 = x0 + l1 * jnp.sin(th1), -l1 * jnp.cos(th1)
    u1, v1 = xdot0 + l1 * jnp.cos(th1) * w1, l1 * jnp.sin(th1) * w1
    x2, y2 = x1 + l2 * jnp.sin(th2), y1 - l2 * jnp.cos(th2)
    u2, v2 = u1 + l2 * jnp.cos(th2) * w2, v1 + l2 * jnp.sin(th2) * w2
    return (x1, y1, x2, y2), (u1, v1, u2, v2)


def double_pendulum_cartesian(
    *, m1=1.0, m2=1.0, l1=1.0, l2=1.0, g=9.81, theta0=(2.0, 2.5), thetadot0=(0.0, 0.0)
) -> jl.System:
    """Double pendulum in the 4 Cartesian coordinates ``(x₁, y₁, x₂, y₂)`` of its masses with the seed's 2 rod
    constraints ``x₁² + y₁² = l₁²``, ``(x₂ − x₁)² + (y₂ − y₁)² = l₂²``; ``λ₁``, ``λ₂`` give the rod tensions.
    The default state is ``double_pendulum``'s."""
    name = "double_pendulum_cartesian"
    p = _double_params(name, m1, m2, l1, l2, g)
    (th1, th2), (w1, w2) = theta0, thetadot0
    q0, qdot0 = _two_bobs(p["l1"], th1, w1, p["l2"], th2, w2)
    return jl.System(
        Partial(two_masses_lagrangian, p),
        constraints=Partial(double_pendulum_cartesian_constraint, p),
        q0=vec(*q0),
        qdot0=vec(*qdot0),
        positions=points2,
        params=dict(p),
        links=((-1, 0), (0, 1)),
        coords=("x1", "y1", "x2", "y2"),
        name=name,
    )


def sliding_pendulum_cartesian_constraint(p, q, t):
    """The seed's ``y₁ = 0`` (the support stays on its rail) and the rod ``(x₂ − x₁)² + (y₂ − y₁)² − l² = 0``
    (the seed writes ``y₂²``, equal on ``y₁ = 0``; with ``y₂ − y₁``, ``λ₁`` is the rail's normal force alone)."""
    return jnp.stack([q[1], _rod(q[0:2], q[2:4], p["l"])])


def sliding_pendulum_cartesian(*, m1=2.0, m2=1.0, l=1.0, g=9.81, x0=0.0, phi0=1.2, xdot0=0.0, phidot0=0.0) -> jl.System:
    """Pendulum on a sliding support in Cartesian form: ``(x₁, y₁)`` the support mass ``m₁``, ``(x₂, y₂)`` the bob
    ``m₂``, with ``y₁ = 0`` and the rod of length ``l``. The horizontal momentum ``m₁ ẋ₁ + m₂ ẋ₂`` is conserved.
    The default state is ``sliding_pendulum``'s."""
    name = "sliding_pendulum_cartesian"
    p = _sliding_params(name, m1, m2, l, g)
    l = p["l"]
    x2, y2 = x0 + l * jnp.sin(phi0), -l * jnp.cos(phi0)
    u2, v2 = xdot0 + l * jnp.cos(phi0) * phidot0, l * jnp.sin(phi0) * phidot0
    return jl.System(
        Partial(two_masses_lagrangian, p),
        constraints=Partial(sliding_pendulum_cartesian_constraint, p),
        q0=vec(x0, 0.0, x2, y2),
        qdot0=vec(xdot0, 0.0, u2, v2),
        positions=points2,
        params=dict(p),
        links=((0, 1),),
        coords=("x1", "y1", "x2", "y2"),
        name=name,
    )


def driven_pendulum_cartesian_constraint(p, q, t):
    """The support driven along ``x₁ − A cos ωt = 0`` on its rail ``y₁ = 0``, and the rod
    ``(x₂ − x₁)² + (y₂ − y₁)² − l² = 0``: shape ``(3,)``, explicitly time dependent."""
    return jnp.stack([q[0] - p["A"] * jnp.cos(p["omega"] * t), q[1], _rod(q[0:2], q[2:4], p["l"])])


def driven_pendulum_cartesian(*, m1=1.0, m2=1.0, l=1.0, g=9.81, A=0.2, omega=5.0, phi0=0.3, phidot0=0.0) -> jl.System:
    """Pendulum with a driven support in Cartesian form, ``q = (x₁, y₁, x₂, y₂)``: the support (mass ``m₁``, so
    that every coordinate carries mass) is held on ``x₁ = A cos ωt``, ``y₁ = 0`` by time-dependent constraints.
    The bob's motion does not depend on ``m₁``; the multipliers give the driving and rail forces.
    The default state is ``driven_pendulum``'s at ``t = 0`` (simulate it from ``t0 = 0``)."""
    name = "driven_pendulum_cartesian"
    p = _driven_params(name, m1, m2, l, g, A, omega)
    l, A = p["l"], p["A"]
    # At t = 0 the support is at x₁ = A, at rest (ẋ₁ = −A ω sin 0 = 0).
    x2, y2 = A + l * jnp.sin(phi0), -l * jnp.cos(phi0)
    u2, v2 = l * jnp.cos(phi0) * phidot0, l * jnp.sin(phi0) * phidot0
    return jl.System(
        Partial(two_masses_lagrangian, p),
        constraints=Partial(driven_pendulum_cartesian_constraint, p),
        q0=vec(A, 0.0, x2, y2),
        qdot0=vec(0.0, 0.0, u2, v2),
        positions=points2,
        params=dict(p),
        links=((0, 1),),
        coords=("x1", "y1", "x2", "y2"),
        name=name,
    )
