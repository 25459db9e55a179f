"""Pendulums in generalized coordinates (angles), as in the seed: the constraints are solved, not imposed.

Plane systems have ``x`` horizontal and ``y`` up, the support at the origin, gravity ``−g ŷ``, and angles measured
from the downward vertical: a bob at angle ``φ`` on a rod of length ``l`` sits at ``(l sin φ, −l cos φ)``.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax.tree_util import Partial

import jaxlagrange as jl

from ._util import param, params_tuple, state, vec

# --- plane pendulum -------------------------------------------------------------------------------------------


def plane_pendulum_lagrangian(p, q, qdot, t):
    """``L = ½ m l² φ̇² + m g l cos φ``; EL equation ``φ̈ = −(g/l) sin φ``."""
    phi, phidot = q[0], qdot[0]
    return 0.5 * p["m"] * p["l"] ** 2 * phidot**2 + p["m"] * p["g"] * p["l"] * jnp.cos(phi)


def plane_pendulum_positions(p, q, t):
    """The bob at ``(l sin φ, −l cos φ)``, ``(1, 2)``."""
    return jnp.stack([p["l"] * jnp.sin(q[0]), -p["l"] * jnp.cos(q[0])])[None, :]


def _plane_params(name, m, l, g):
    return {"m": param(name, "m", m, positive=True), "l": param(name, "l", l, positive=True), "g": param(name, "g", g)}


def plane_pendulum(*, m=1.0, l=1.0, g=9.81, phi0=2.0, phidot0=0.0) -> jl.System:
    """Plane pendulum by its angle ``φ`` from the downward vertical: ``L = ½ m l² φ̇² + m g l cos φ``.

    The seed's equation of motion is ``φ̈ = −(g/l) sin φ``. Released by default from ``φ = 2`` rad (115°), far
    outside the small-angle regime.
    """
    name = "plane_pendulum"
    p = _plane_params(name, m, l, g)
    return jl.System(
        Partial(plane_pendulum_lagrangian, p),
        q0=vec(phi0),
        qdot0=vec(phidot0),
        positions=Partial(plane_pendulum_positions, p),
        params=dict(p),
        links=((-1, 0),),
        coords=("phi",),
        name=name,
    )


def damping_torque(p, q, qdot, t):
    """Generalized friction force ``Q = −b φ̇`` (enters ``d/dt ∂L/∂φ̇ − ∂L/∂φ = Q``)."""
    return -p["b"] * qdot


def damped_pendulum(*, m=1.0, l=1.0, g=9.81, b=0.5, phi0=2.0, phidot0=0.0) -> jl.System:
    """Plane pendulum with linear friction, a non-conservative generalized force:
    ``m l² φ̈ + m g l sin φ = −b φ̇`` from ``L = ½ m l² φ̇² + m g l cos φ`` and ``Q = −b φ̇``."""
    name = "damped_pendulum"
    p = _plane_params(name, m, l, g)
    p["b"] = param(name, "b", b)
    return jl.System(
        Partial(plane_pendulum_lagrangian, p),
        forces=Partial(damping_torque, p),
        q0=vec(phi0),
        qdot0=vec(phidot0),
        positions=Partial(plane_pendulum_positions, p),
        params=dict(p),
        links=((-1, 0),),
        coords=("phi",),
        name=name,
    )


# --- double pendulum ------------------------------------------------------------------------------------------


def double_pendulum_lagrangian(p, q, qdot, t):
    """From the seed's ``T₁ = ½ m₁ l₁² θ̇₁²``, ``T₂ = ½ m₂ [l₁² θ̇₁² + l₂² θ̇₂² + 2 l₁ l₂ cos(θ₁ − θ₂) θ̇₁ θ̇₂]``,
    ``V = −m₁ g l₁ cos θ₁ − m₂ g (l₁ cos θ₁ + l₂ cos θ₂)``:

    ``L = ½ (m₁ + m₂) l₁² θ̇₁² + ½ m₂ l₂² θ̇₂² + m₂ l₁ l₂ cos(θ₁ − θ₂) θ̇₁ θ̇₂ + (m₁ + m₂) g l₁ cos θ₁ + m₂ g l₂ cos θ₂``.

    The seed's printed total writes ``½ (m₁ + m₂) l₁ θ̇₁²``: a typo for ``l₁²``, as its own ``T₁ + T₂`` shows.
    (Its ``T₁ = ½ m₁ (ẋ₁² + ẋ₂²)`` likewise means ``½ m₁ (ẋ₁² + ẏ₁²)``.)
    """
    m1, m2, l1, l2, g = p["m1"], p["m2"], p["l1"], p["l2"], p["g"]
    th1, th2 = q[0], q[1]
    w1, w2 = qdot[0], qdot[1]
    return (
        0.5 * (m1 + m2) * l1**2 * w1**2
        + 0.5 * m2 * l2**2 * w2**2
        + m2 * l1 * l2 * jnp.cos(th1 - th2) * w1 * w2
        + (m1 + m2) * g * l1 * jnp.cos(th1)
        + m2 * g * l2 * jnp.cos(th2)
    )


def double_pendulum_positions(p, q, t):
    """``(x₁, y₁) = (l₁ sin θ₁, −l₁ cos θ₁)``, ``(x₂, y₂) = (x₁ + l₂ sin θ₂, y₁ − l₂ cos θ₂)``, ``(2, 2)``."""
    x1, y1 = p["l1"] * jnp.sin(q[0]), -p["l1"] * jnp.cos(q[0])
    x2, y2 = x1 + p["l2"] * jnp.sin(q[1]), y1 - p["l2"] * jnp.cos(q[1])
    return jnp.stack([jnp.stack([x1, y1]), jnp.stack([x2, y2])])


def _double_params(name, m1, m2, l1, l2, g):
    return {
        "m1": param(name, "m1", m1, positive=True),
        "m2": param(name, "m2", m2, positive=True),
        "l1": param(name, "l1", l1, positive=True),
        "l2": param(name, "l2", l2, positive=True),
        "g": param(name, "g", g),
    }


def double_pendulum(*, m1=1.0, m2=1.0, l1=1.0, l2=1.0, g=9.81, theta0=(2.0, 2.5), thetadot0=(0.0, 0.0)) -> jl.System:
    """Double pendulum by the angles ``(θ₁, θ₂)`` of its two rods from the vertical (seed; see
    ``double_pendulum_lagrangian``). Released by default from rest at large angles, where the motion is chaotic."""
    name = "double_pendulum"
    p = _double_params(name, m1, m2, l1, l2, g)
    return jl.System(
        Partial(double_pendulum_lagrangian, p),
        q0=state(name, "theta0", theta0, 2),
        qdot0=state(name, "thetadot0", thetadot0, 2),
        positions=Partial(double_pendulum_positions, p),
        params=dict(p),
        links=((-1, 0), (0, 1)),
        coords=("theta1", "theta2"),
        name=name,
    )


# --- pendulum with sliding support ----------------------------------------------------------------------------


def sliding_pendulum_lagrangian(p, q, qdot, t):
    """Support mass ``m₁`` sliding on the ``x`` axis, bob ``m₂`` on a rod ``l``; ``(x₂, y₂) = (x + l sin φ, −l cos φ)``:

    ``L = ½ (m₁ + m₂) ẋ² + ½ m₂ (2 l ẋ φ̇ cos φ + l² φ̇²) + m₂ g l cos φ``.

    EL equations: ``(m₁ + m₂) ẍ + d/dt(m₂ l φ̇ cos φ) = 0`` and
    ``m₂ l² φ̈ + d/dt(m₂ l ẋ cos φ) + m₂ l (ẋ φ̇ + g) sin φ = 0`` (the seed prints ``ẋ φ̇ − g``, a sign slip:
    the ``−∂L/∂φ`` of ``m₂ g l cos φ`` is ``+m₂ g l sin φ``). ``(m₁ + m₂) ẋ + m₂ l φ̇ cos φ`` is conserved.
    """
    m1, m2, l, g = p["m1"], p["m2"], p["l"], p["g"]
    phi, xdot, phidot = q[1], qdot[0], qdot[1]
    return (
        0.5 * (m1 + m2) * xdot**2
        + 0.5 * m2 * (2.0 * l * xdot * phidot * jnp.cos(phi) + l**2 * phidot**2)
        + m2 * g * l * jnp.cos(phi)
    )


def sliding_pendulum_positions(p, q, t):
    """Support ``(x, 0)`` and bob ``(x + l sin φ, −l cos φ)``, ``(2, 2)``."""
    x, phi = q[0], q[1]
    return jnp.stack([jnp.stack([x, 0.0 * x]), jnp.stack([x + p["l"] * jnp.sin(phi), -p["l"] * jnp.cos(phi)])])


def _sliding_params(name, m1, m2, l, g):
    return {
        "m1": param(name, "m1", m1, positive=True),
        "m2": param(name, "m2", m2, positive=True),
        "l": param(name, "l", l, positive=True),
        "g": param(name, "g", g),
    }


def sliding_pendulum(*, m1=2.0, m2=1.0, l=1.0, g=9.81, x0=0.0, phi0=1.2, xdot0=0.0, phidot0=0.0) -> jl.System:
    """Plane pendulum whose support, a mass ``m₁``, slides freely along the horizontal: coordinates ``(x, φ)``
    (seed; see ``sliding_pendulum_lagrangian``). Released from rest at ``φ = 1.2``: the support rocks back and forth
    while the centre of mass stays put."""
    name = "sliding_pendulum"
    p = _sliding_params(name, m1, m2, l, g)
    return jl.System(
        Partial(sliding_pendulum_lagrangian, p),
        q0=vec(x0, phi0),
        qdot0=vec(xdot0, phidot0),
        positions=Partial(sliding_pendulum_positions, p),
        params=dict(p),
        links=((0, 1),),
        coords=("x", "phi"),
        name=name,
    )


# --- pendulum with driven support -----------------------------------------------------------------------------


def driven_pendulum_lagrangian(p, q, qdot, t):
    """Support forced along ``x = A cos ωt`` (seed, explicitly time dependent):

    ``L = ½ (m₁ + m₂) A² ω² sin² ωt + ½ m₂ (−2 l A ω sin ωt φ̇ cos φ + l² φ̇²) + m₂ g l cos φ``.

    The first term is a function of ``t`` alone and drops out of the EL equation,
    ``m₂ [l² φ̈ − d/dt(A l ω sin ωt cos φ) − l (A ω sin ωt φ̇ − g) sin φ] = 0`` (the seed prints ``+ g`` inside the
    bracket, the same sign slip as in its sliding-support equation).
    """
    m1, m2, l, g, A, w = p["m1"], p["m2"], p["l"], p["g"], p["A"], p["omega"]
    phi, phidot = q[0], qdot[0]
    s = jnp.sin(w * t)
    return (
        0.5 * (m1 + m2) * A**2 * w**2 * s**2
        + 0.5 * m2 * (-2.0 * l * A * w * s * phidot * jnp.cos(phi) + l**2 * phidot**2)
        + m2 * g * l * jnp.cos(phi)
    )


def driven_pendulum_positions(p, q, t):
    """The moving support ``(A cos ωt, 0)`` and the bob ``(A cos ωt + l sin φ, −l cos φ)``, ``(2, 2)``."""
    xs = p["A"] * jnp.cos(p["omega"] * t) + 0.0 * q[0]
    return jnp.stack([jnp.stack([xs, 0.0 * xs]), jnp.stack([xs + p["l"] * jnp.sin(q[0]), -p["l"] * jnp.cos(q[0])])])


def _driven_params(name, m1, m2, l, g, A, omega):
    return {
        "m1": param(name, "m1", m1, positive=True),
        "m2": param(name, "m2", m2, positive=True),
        "l": param(name, "l", l, positive=True),
        "g": param(name, "g", g),
        "A": param(name, "A", A),
        "omega": param(name, "omega", omega),
    }


def driven_pendulum(*, m1=1.0, m2=1.0, l=1.0, g=9.81, A=0.2, omega=5.0, phi0=0.3, phidot0=0.0) -> jl.System:
    """Plane pendulum whose support is driven horizontally, ``x = A cos ωt``: one coordinate ``φ`` and an
    explicitly time-dependent Lagrangian (seed; see ``driven_pendulum_lagrangian``). The default drive,
    ``ω ≈ 1.6 √(g/l)`` with a fifth of the rod length as amplitude, pushes the swing well away from a simple
    oscillation."""
    name = "driven_pendulum"
    p = _driven_params(name, m1, m2, l, g, A, omega)
    return jl.System(
        Partial(driven_pendulum_lagrangian, p),
        q0=vec(phi0),
        qdot0=vec(phidot0),
        positions=Partial(driven_pendulum_positions, p),
        params=dict(p),
        links=((0, 1),),
        coords=("phi",),
        name=name,
    )


# --- spherical pendulum ---------------------------------------------------------------------------------------


def spherical_pendulum_lagrangian(p, q, qdot, t):
    """With the seed's solution of ``x² + y² + z² = l²``, ``(x, y, z) = l (sin θ cos φ, sin θ sin φ, cos θ)``,
    ``z`` up and ``V = m g z``:

    ``L = ½ m l² (θ̇² + sin²θ φ̇²) − m g l cos θ``. (``θ = π`` hangs straight down; ``sin θ = 0`` is the
    coordinate singularity of the angles.)
    """
    m, l, g = p["m"], p["l"], p["g"]
    th, thdot, phdot = q[0], qdot[0], qdot[1]
    return 0.5 * m * l**2 * (thdot**2 + jnp.sin(th) ** 2 * phdot**2) - m * g * l * jnp.cos(th)


def spherical_pendulum_positions(p, q, t):
    """The bob at ``l (sin θ cos φ, sin θ sin φ, cos θ)``, ``(1, 3)``."""
    th, ph = q[0], q[1]
    return (p["l"] * jnp.stack([jnp.sin(th) * jnp.cos(ph), jnp.sin(th) * jnp.sin(ph), jnp.cos(th)]))[None, :]


def spherical_pendulum(*, m=1.0, l=1.0, g=9.81, theta0=2.0, phi0=0.0, thetadot0=0.0, phidot0=2.5) -> jl.System:
    """Spherical pendulum by the seed's polar angles ``(θ, φ)`` (``θ`` from the upward ``z`` axis):
    ``L = ½ m l² (θ̇² + sin²θ φ̇²) − m g l cos θ``. By default it swings in a precessing, rosette-shaped orbit."""
    name = "spherical_pendulum"
    p = _plane_params(name, m, l, g)
    return jl.System(
        Partial(spherical_pendulum_lagrangian, p),
        q0=vec(theta0, phi0),
        qdot0=vec(thetadot0, phidot0),
        positions=Partial(spherical_pendulum_positions, p),
        params=dict(p),
        links=((-1, 0),),
        coords=("theta", "phi"),
        name=name,
    )


# --- N-link chain ---------------------------------------------------------------------------------------------


def chain_positions(p, q, t):
    """Bob ``k`` at ``x_k = Σ_{j≤k} l_j sin θ_j``, ``y_k = −Σ_{j≤k} l_j cos θ_j``, ``(N, 2)``."""
    l = jnp.asarray(p["l"], dtype=q.dtype)
    return jnp.stack([jnp.cumsum(l * jnp.sin(q)), -jnp.cumsum(l * jnp.cos(q))], axis=-1)


def chain_lagrangian(p, q, qdot, t):
    """``N`` point masses ``m_k`` on massless rods ``l_k``, angles ``θ_k`` from the vertical:

    ``L = Σ_k ½ m_k (ẋ_k² + ẏ_k²) − m_k g y_k`` with ``ẋ_k = Σ_{j≤k} l_j cos θ_j θ̇_j``,
    ``ẏ_k = Σ_{j≤k} l_j sin θ_j θ̇_j``. For ``N = 2`` this is the double pendulum.
    """
    m = jnp.asarray(p["m"], dtype=q.dtype)
    l = jnp.asarray(p["l"], dtype=q.dtype)
    y = -jnp.cumsum(l * jnp.cos(q))
    vx = jnp.cumsum(l * jnp.cos(q) * qdot)
    vy = jnp.cumsum(l * jnp.sin(q) * qdot)
    return jnp.sum(0.5 * m * (vx**2 + vy**2) - m * p["g"] * y)


def chain(*, N=4, m=1.0, l=1.0, g=9.81, theta0=None, thetadot0=None) -> jl.System:
    """``N``-link chain of point masses on massless rods, by the angles ``(θ₁, …, θ_N)`` of the rods from the
    downward vertical (see ``chain_lagrangian``). ``m`` and ``l`` are one value for all links or ``N`` values.

    ``N`` is structure (the number of coordinates); the masses and lengths are data. Released by default from rest
    with the rods fanned out between 1.2 and 1.8 rad.
    """
    name = "chain"
    if isinstance(N, bool) or not isinstance(N, int) or N < 1:
        raise ValueError(f"{name}: N must be a positive int (the number of links), got {N!r}")
    p = {
        "m": params_tuple(name, "m", m, N, positive=True),
        "l": params_tuple(name, "l", l, N, positive=True),
        "g": param(name, "g", g),
    }
    if theta0 is None:
        theta0 = [1.2 + 0.6 * k / max(N - 1, 1) for k in range(N)]
    if thetadot0 is None:
        thetadot0 = [0.0] * N
    return jl.System(
        Partial(chain_lagrangian, p),
        q0=state(name, "theta0", theta0, N),
        qdot0=state(name, "thetadot0", thetadot0, N),
        positions=Partial(chain_positions, p),
        params=dict(p, N=N),
        links=((-1, 0),) + tuple((k, k + 1) for k in range(N - 1)),
        coords=tuple(f"theta{k + 1}" for k in range(N)),
        name=name,
    )
