"""A charged test particle in a prescribed electromagnetic field (seed; Gaussian units).

``L = ½ m ṙ² − q φ(r, t) + (q/c) A(r, t)·ṙ``, whose EL equations are the Lorentz force law
``m r̈ = q E + (q/c) ṙ × B`` with ``E = −∇φ − (1/c) ∂A/∂t`` and ``B = ∇ × A``.

A gauge transformation ``φ' = φ − (1/c) ∂Λ/∂t``, ``A' = A + ∇Λ`` changes ``L`` by the total derivative
``(q/c) dΛ/dt`` and leaves the motion unchanged.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax.tree_util import Partial

import jaxlagrange as jl

from ._util import param, state, vec


def uniform_field_potentials(p, r, t):
    """Potentials of uniform fields ``E``, ``B`` in the symmetric gauge: ``φ = −E·r``, ``A = ½ B × r``."""
    E = jnp.asarray(p["E"], dtype=r.dtype)
    B = jnp.asarray(p["B"], dtype=r.dtype)
    return -jnp.dot(E, r), 0.5 * jnp.cross(B, r)


def potentials_of(p, potentials, gauges, r, t):
    """``(φ, A)`` at ``(r, t)``: the given potentials (uniform fields when ``None``), then each gauge function
    ``Λ`` in turn: ``φ ← φ − (1/c) ∂Λ/∂t``, ``A ← A + ∇Λ``."""
    t = jnp.asarray(t, dtype=r.dtype)
    phi, A = uniform_field_potentials(p, r, t) if potentials is None else potentials(r, t)
    for Lam in gauges:
        grad_r, dt = jax.grad(Lam, argnums=(0, 1))(r, t)
        phi = phi - dt / p["c"]
        A = A + grad_r
    return phi, A


def charged_particle_lagrangian(p, potentials, gauges, q, qdot, t):
    """``L = ½ m ṙ² − q φ(r, t) + (q/c) A(r, t)·ṙ`` at ``r = q``, ``ṙ = q̇``."""
    phi, A = potentials_of(p, potentials, gauges, q, t)
    return 0.5 * p["m"] * jnp.dot(qdot, qdot) - p["q"] * phi + (p["q"] / p["c"]) * jnp.dot(A, qdot)


def particle_point(q, t):
    return q[None, :]


def _vector(name, key, v):
    if isinstance(v, (tuple, list)) and len(v) == 3:
        return tuple(param(name, f"{key}[{i}]", x) for i, x in enumerate(v))
    arr = jnp.asarray(v)
    if arr.shape != (3,):
        raise ValueError(f"{name}: {key} must be a 3-vector, got shape {arr.shape}")
    return arr


def _gauges(gauge) -> tuple:
    if gauge is None:
        return ()
    gauges = tuple(gauge) if isinstance(gauge, (tuple, list)) else (gauge,)
    for g in gauges:
        if not callable(g):
            # bad input is a ValueError throughout the project, type errors included
            msg = f"charged_particle: gauge must be a callable Λ(r, t) or a tuple of them, got {g!r}"
            raise ValueError(msg)  # noqa: TRY004
    return gauges


def charged_particle(
    *,
    m=1.0,
    q=1.0,
    c=1.0,
    B=None,
    E=None,
    potentials: Callable | None = None,
    gauge=None,
    q0=None,
    qdot0=None,
) -> jl.System:
    """Charged particle (mass ``m``, charge ``q``) in an electromagnetic field, coordinates ``(x, y, z)``:
    ``L = ½ m ṙ² − q φ + (q/c) A·ṙ`` (Gaussian units, ``c`` the speed of light).

    Fields: by default uniform, ``B = (0, 0, 1)`` along ``z`` and ``E = (0.2, 0, 0)``, with potentials in the
    symmetric gauge ``φ = −E·r``, ``A = ½ B × r``; the default orbit is a helix gyrating at
    ``ω_c = qB/(mc)`` while drifting with ``v_d = c E × B / B²``. Or pass ``potentials(r, t) -> (φ, A)`` for any
    field (then ``B`` and ``E`` must be left out).

    ``gauge``: a function ``Λ(r, t)`` (or a tuple of them) applied as the gauge transformation
    ``φ' = φ − (1/c) ∂Λ/∂t``, ``A' = A + ∇Λ`` (see also ``gauge_transform``). For instance
    ``Λ = −½ B x y`` turns the symmetric gauge of ``B ẑ`` into the Landau gauge ``A = (−B y, 0, 0)``.
    """
    name = "charged_particle"
    if potentials is not None and (B is not None or E is not None):
        raise ValueError(f"{name}: give either potentials(r, t) or uniform fields B and E, not both")
    p = {
        "m": param(name, "m", m, positive=True),
        "q": param(name, "q", q),
        "c": param(name, "c", c, positive=True),
    }
    if potentials is None:
        p["B"] = _vector(name, "B", (0.0, 0.0, 1.0) if B is None else B)
        p["E"] = _vector(name, "E", (0.2, 0.0, 0.0) if E is None else E)
    gauges = _gauges(gauge)
    q0 = vec(1.0, 0.0, 0.0) if q0 is None else state(name, "q0", q0, 3)
    qdot0 = vec(0.0, 1.0, 0.1) if qdot0 is None else state(name, "qdot0", qdot0, 3)
    return jl.System(
        Partial(charged_particle_lagrangian, p, potentials, gauges),
        q0=q0,
        qdot0=qdot0,
        positions=particle_point,
        params=dict(p),
        coords=("x", "y", "z"),
        name=name,
    )


def gauge_transform(system: jl.System, Lam: Callable) -> jl.System:
    """The same charged particle with its potentials gauge transformed by ``Λ(r, t)``:
    ``φ' = φ − (1/c) ∂Λ/∂t``, ``A' = A + ∇Λ``, so ``L' = L + (q/c) (∂Λ/∂t + ∇Λ·ṙ) = L + (q/c) dΛ/dt``.
    The initial state (positions and velocities) is unchanged."""
    L = system.lagrangian
    if not (isinstance(L, Partial) and L.func is charged_particle_lagrangian):
        raise ValueError("gauge_transform needs a system built by systems.em.charged_particle")
    if not callable(Lam):
        # bad input is a ValueError throughout the project, type errors included
        raise ValueError(f"gauge_transform: Lam must be a callable Λ(r, t), got {Lam!r}")  # noqa: TRY004
    p, potentials, gauges = L.args
    return system.replace(lagrangian=Partial(charged_particle_lagrangian, p, potentials, gauges + (Lam,)))
