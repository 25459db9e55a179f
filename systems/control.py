"""Systems with inputs, for control: their forces take an input ``u`` (``Q(q, q̇, t, u)``, for
``jl.simulate(..., controls=U)`` and ``jl.state_space``), and without one (``u = None``) they are unforced, so the
rest of the package runs them as ordinary systems.

Plane systems as in ``pendulums``: ``x`` horizontal, ``y`` up, gravity ``−g ŷ``, angles from the downward vertical.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax.tree_util import Partial

import jaxlagrange as jl

from ._util import param, state


def cart_pole_lagrangian(p, q, qdot, t):
    """Cart ``m_c`` at ``x`` on a horizontal track, point mass ``m_p`` at the end of a massless rod ``l`` at angle
    ``φ`` from the downward vertical, at ``(x + l sin φ, −l cos φ)``:

    ``L = ½ (m_c + m_p) ẋ² + m_p l ẋ φ̇ cos φ + ½ m_p l² φ̇² + m_p g l cos φ``.
    """
    mc, mp, l, g = p["mc"], p["mp"], p["l"], p["g"]
    xd, phi, phid = qdot[0], q[1], qdot[1]
    kinetic = 0.5 * (mc + mp) * xd**2 + mp * l * xd * phid * jnp.cos(phi) + 0.5 * mp * l**2 * phid**2
    return kinetic + mp * g * l * jnp.cos(phi)


def cart_pole_force(p, q, qdot, t, u=None):
    """``Q = (u₀, 0)``: the horizontal force ``u₀`` on the cart; zero without an input."""
    if u is None:
        return jnp.zeros_like(q)
    return jnp.stack([jnp.asarray(u[0], dtype=q.dtype), jnp.zeros((), q.dtype)])


def cart_pole_positions(p, q, t):
    """The cart at ``(x, 0)`` and the bob at ``(x + l sin φ, −l cos φ)``, ``(2, 2)``."""
    x, phi = q[0], q[1]
    bob = jnp.stack([x + p["l"] * jnp.sin(phi), -p["l"] * jnp.cos(phi)])
    return jnp.stack([jnp.stack([x, jnp.zeros_like(x)]), bob])


def cart_pole(*, mc=1.0, mp=0.1, l=0.5, g=9.81, q0=(0.0, 3.0), qdot0=(0.0, 0.0)) -> jl.System:
    """The cart-pole, ``q = (x, φ)`` with ``φ`` from the downward vertical (upright at ``φ = π``), pushed by a
    horizontal force ``u`` on the cart: ``Q(q, q̇, t, u) = (u₀, 0)`` (see ``cart_pole_lagrangian``).

    About the upright equilibrium, with ``θ = φ − π``: ``m_c ẍ = u + m_p g θ`` and
    ``m_c l θ̈ = (m_c + m_p) g θ + u``. Released by default near the top, from ``φ = 3``.
    """
    name = "cart_pole"
    p = {
        "mc": param(name, "mc", mc, positive=True),
        "mp": param(name, "mp", mp, positive=True),
        "l": param(name, "l", l, positive=True),
        "g": param(name, "g", g),
    }
    return jl.System(
        Partial(cart_pole_lagrangian, p),
        forces=Partial(cart_pole_force, p),
        q0=state(name, "q0", q0, 2),
        qdot0=state(name, "qdot0", qdot0, 2),
        positions=Partial(cart_pole_positions, p),
        params=dict(p),
        links=((0, 1),),
        coords=("x", "phi"),
        name=name,
    )
