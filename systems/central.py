"""Bodies in a fixed central field, built as composed subsystems (the seed's "Lagrangians for Systems").

Planets: ``L₀ = Σ_k L_k`` with ``L_k = ½ m_k ṙ_k² + G M m_k / r_k`` (the sun is fixed, planets do not interact).
Helium: two electrons in the nucleus' Coulomb field, ``L_k = ½ m ṙ_k² − q Q / |r_k|``, coupled by the
repulsion ``V = q² / |r₁ − r₂|`` in ``L = L₀ − V``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

import jaxlagrange as jl

from ._util import param, params_tuple, state, vec


def planet_lagrangian(p, q, qdot, t):
    """``L_k = ½ m_k ṙ_k² + G M m_k / r_k`` for one planet at ``r_k = q`` (3 coordinates)."""
    return 0.5 * p["m"] * jnp.dot(qdot, qdot) + p["G"] * p["M"] * p["m"] / jnp.sqrt(jnp.dot(q, q))


def electron_lagrangian(p, q, qdot, t):
    """``½ m ṙ² − q Q / |r|``: one electron (charge ``q``) in the field of the fixed nucleus (charge ``Q``)."""
    return 0.5 * p["m"] * jnp.dot(qdot, qdot) - p["q"] * p["Q"] / jnp.sqrt(jnp.dot(q, q))


def electron_repulsion(p, q, qdot, t):
    """The coupling potential ``V = q² / |r₁ − r₂|`` on ``q = (r₁, r₂)``."""
    d = q[:3] - q[3:6]
    return p["q"] ** 2 / jnp.sqrt(jnp.dot(d, d))


def points3(q, t):
    """Stacked 3-vectors ``(r₁, r₂, …)`` as ``(k, 3)`` points."""
    return jnp.reshape(q, (-1, 3))


def kepler_perihelion(GM, a, e, inclination, angle):
    """Position and velocity at perihelion of the Kepler ellipse with semi-major axis ``a`` and eccentricity ``e``:
    ``r_p = a (1 − e)``, ``v_p = √(GM (1 + e) / (a (1 − e)))`` (vis-viva). The perihelion lies at ``angle`` in the
    ``xy`` plane; the orbit plane is tilted about it by ``inclination``."""
    rp = a * (1.0 - e)
    vp = jnp.sqrt(GM * (1.0 + e) / rp)
    ca, sa, ci, si = jnp.cos(angle), jnp.sin(angle), jnp.cos(inclination), jnp.sin(inclination)
    return (rp * ca, rp * sa, 0.0 * rp), (-vp * sa * ci, vp * ca * ci, vp * si)


def planets(
    *,
    G=1.0,
    M=1.0,
    masses=(1.0, 0.5, 0.2),
    a=(1.0, 1.6, 2.5),
    e=(0.0167, 0.2, 0.5),
    inclination=(0.0, 0.1, 0.3),
    q0=None,
    qdot0=None,
) -> jl.System:
    """Planets around a fixed sun: ``L = Σ_k [½ m_k ṙ_k² + G M m_k / r_k]``, coordinates ``(x₁, y₁, z₁, x₂, …)``.

    ``jl.compose`` of one ``L_k`` per planet. The default state puts planet ``k`` at the perihelion of the Kepler
    ellipse ``(a_k, e_k)`` (period ``2π √(a_k³ / GM)``), with its perihelion at angle ``2πk/K`` and orbit plane
    tilted by ``inclination_k``.
    """
    name = "planets"
    G = param(name, "G", G, positive=True)
    M = param(name, "M", M, positive=True)
    masses = params_tuple(name, "masses", masses, positive=True)
    K = len(masses)
    a = params_tuple(name, "a", a, K, positive=True)
    e = params_tuple(name, "e", e, K)
    inclination = params_tuple(name, "inclination", inclination, K)
    for k, ek in enumerate(e):
        if isinstance(ek, float) and not 0.0 <= ek < 1.0:
            raise ValueError(f"{name}: eccentricity e[{k}] must lie in [0, 1) for a bound orbit, got {ek!r}")
    parts = tuple(Partial(planet_lagrangian, {"G": G, "M": M, "m": mk}) for mk in masses)
    if q0 is None or qdot0 is None:
        r, v = [], []
        for k in range(K):
            rk, vk = kepler_perihelion(G * M, a[k], e[k], inclination[k], 2.0 * np.pi * k / K)
            r += rk
            v += vk
        q0 = vec(*r) if q0 is None else q0
        qdot0 = vec(*v) if qdot0 is None else qdot0
    coords = tuple(f"{c}{k + 1}" for k in range(K) for c in "xyz")
    return jl.System(
        jl.compose(parts, (3,) * K),
        q0=state(name, "q0", q0, 3 * K),
        qdot0=state(name, "qdot0", qdot0, 3 * K),
        positions=points3,
        params={"G": G, "M": M, "masses": masses, "a": a, "e": e, "inclination": inclination},
        coords=coords,
        name=name,
    )


def helium(*, m=1.0, q=-1.0, Q=2.0, q0=None, qdot0=None) -> jl.System:
    """The helium atom's two electrons around a fixed nucleus (seed):

    ``L = ½ m ṙ₁² − q Q / |r₁| + ½ m ṙ₂² − q Q / |r₂| − q² / |r₁ − r₂|``, coordinates ``(x₁, y₁, z₁, x₂, y₂, z₂)``.

    Composed from two electron Lagrangians and the coupling ``q² / |r₁ − r₂|``. Defaults are atomic units
    (``m = 1``, ``q = −1``, ``Q = 2``); the default state has the electrons on opposite, tilted near-circular
    orbits, coupled by their repulsion.
    """
    name = "helium"
    p = {"m": param(name, "m", m, positive=True), "q": param(name, "q", q, nonzero=True), "Q": param(name, "Q", Q)}
    L = jl.compose(
        (Partial(electron_lagrangian, p), Partial(electron_lagrangian, p)), (3, 3), Partial(electron_repulsion, p)
    )
    q0 = vec(1.0, 0.0, 0.0, -1.1, 0.0, 0.1) if q0 is None else q0
    qdot0 = vec(0.0, 1.3, 0.2, 0.05, -1.2, 0.1) if qdot0 is None else qdot0
    return jl.System(
        L,
        q0=state(name, "q0", q0, 6),
        qdot0=state(name, "qdot0", qdot0, 6),
        positions=points3,
        params=dict(p),
        coords=("x1", "y1", "z1", "x2", "y2", "z2"),
        name=name,
    )
