"""The Newtonian particle in Cartesian, cylindrical and spherical coordinates (the seed's first example).

``L = ½ m ṙ² − V(r, t)``. The curvilinear Lagrangians are *not* written by hand: they are the Cartesian one under
the point transformations ``x = ρ cos θ, y = ρ sin θ`` and ``x = r sin θ cos φ, y = r sin θ sin φ, z = r cos θ``
(``jl.point_transform``), which is exactly the seed's recipe "express T and V in the new coordinates". As the seed
cautions, ``V(ρ, θ, z, t)`` is the Cartesian ``V(x, y, z, t)`` with ``x → ρ cos θ`` etc. substituted, and that is
what the transformation does.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
from jax.tree_util import Partial

import jaxlagrange as jl

from ._util import param, state, vec


def particle_lagrangian(p, V, q, qdot, t):
    """``L = ½ m (ẋ² + ẏ² + ż²) − V(x, y, z, t)``; ``V`` is ``None`` for the free particle."""
    T = 0.5 * p["m"] * jnp.dot(qdot, qdot)
    if V is None:
        return T
    return T - V(q, t)


def cylindrical_to_cartesian(s, t):
    """``(x, y, z) = (ρ cos θ, ρ sin θ, z)``."""
    rho, theta, z = s[0], s[1], s[2]
    return jnp.stack([rho * jnp.cos(theta), rho * jnp.sin(theta), z])


def spherical_to_cartesian(s, t):
    """``(x, y, z) = (r sin θ cos φ, r sin θ sin φ, r cos θ)``."""
    r, theta, phi = s[0], s[1], s[2]
    return jnp.stack([r * jnp.sin(theta) * jnp.cos(phi), r * jnp.sin(theta) * jnp.sin(phi), r * jnp.cos(theta)])


def cartesian_point(q, t):
    """The particle itself, ``(1, 3)``."""
    return q[None, :]


def cylindrical_point(q, t):
    return cylindrical_to_cartesian(q, t)[None, :]


def spherical_point(q, t):
    return spherical_to_cartesian(q, t)[None, :]


def _cartesian(name, m, potential):
    p = {"m": param(name, "m", m, positive=True)}
    return p, Partial(particle_lagrangian, p, potential)


def free_particle(*, m=1.0, potential: Callable | None = None, q0=None, qdot0=None) -> jl.System:
    """Particle in Cartesian coordinates ``(x, y, z)``: ``L = ½ m (ẋ² + ẏ² + ż²) − V(x, y, z, t)``.

    EL equations: ``m r̈ + ∇V = 0``. ``potential(r, t)`` is ``V`` (``None``: a free particle).
    """
    name = "free_particle"
    p, L = _cartesian(name, m, potential)
    q0 = vec(1.0, 0.0, 0.5) if q0 is None else state(name, "q0", q0, 3)
    qdot0 = vec(0.2, 1.0, 0.1) if qdot0 is None else state(name, "qdot0", qdot0, 3)
    return jl.System(
        L, q0=q0, qdot0=qdot0, positions=cartesian_point, params=dict(p), coords=("x", "y", "z"), name=name
    )


def free_particle_cylindrical(*, m=1.0, potential: Callable | None = None, q0=None, qdot0=None) -> jl.System:
    """Particle in cylindrical coordinates ``(ρ, θ, z)``, by point transformation of the Cartesian Lagrangian:

    ``L = ½ m (ρ̇² + ρ² θ̇² + ż²) − V(ρ, θ, z, t)``, EL equations (seed)
    ``m ρ̈ − m ρ θ̇² + ∂V/∂ρ = 0``, ``m d/dt(ρ² θ̇) + ∂V/∂θ = 0``, ``m z̈ + ∂V/∂z = 0``.
    (The seed's radial equation drops the ``m`` in ``m ρ θ̇²``.) ``potential(r, t)`` takes the Cartesian ``r``.
    """
    name = "free_particle_cylindrical"
    p, L = _cartesian(name, m, potential)
    q0 = vec(1.0, 0.0, 0.5) if q0 is None else state(name, "q0", q0, 3)
    qdot0 = vec(0.2, 1.0, 0.1) if qdot0 is None else state(name, "qdot0", qdot0, 3)
    return jl.System(
        jl.point_transform(L, cylindrical_to_cartesian),
        q0=q0,
        qdot0=qdot0,
        positions=cylindrical_point,
        params=dict(p),
        coords=("rho", "theta", "z"),
        name=name,
    )


def free_particle_spherical(*, m=1.0, potential: Callable | None = None, q0=None, qdot0=None) -> jl.System:
    """Particle in spherical coordinates ``(r, θ, φ)``, by point transformation of the Cartesian Lagrangian:

    ``L = ½ m (ṙ² + r² θ̇² + r² sin²θ φ̇²) − V(r, θ, φ, t)``, EL equations
    ``m r̈ − m r θ̇² − m r sin²θ φ̇² + ∂V/∂r = 0``, ``m d/dt(r² θ̇) − m r² sin θ cos θ φ̇² + ∂V/∂θ = 0``,
    ``m d/dt(r² sin²θ φ̇) + ∂V/∂φ = 0``. ``potential(r, t)`` takes the Cartesian ``r``.
    """
    name = "free_particle_spherical"
    p, L = _cartesian(name, m, potential)
    q0 = vec(1.2, 1.0, 0.0) if q0 is None else state(name, "q0", q0, 3)
    qdot0 = vec(0.1, 0.3, 0.8) if qdot0 is None else state(name, "qdot0", qdot0, 3)
    return jl.System(
        jl.point_transform(L, spherical_to_cartesian),
        q0=q0,
        qdot0=qdot0,
        positions=spherical_point,
        params=dict(p),
        coords=("r", "theta", "phi"),
        name=name,
    )
