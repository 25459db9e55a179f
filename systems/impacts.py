"""Systems with impacts: ``jl.Event`` guards and resets on top of smooth Lagrangians.

Plane systems have ``x`` horizontal and ``y`` up, gravity ``−g ŷ``. Each factory returns a ``jl.System`` whose
``events`` ``simulate`` uses by default:

- ``bouncing_ball``: a ball on a floor, Newton's restitution ``e``;
- ``double_pendulum_stop``: the seed's double pendulum whose elbow ``θ₂ − θ₁`` is held in ``[−φ, φ]`` by a stop
  with restitution ``e``;
- ``rimless_wheel``: a wheel of spokes rolling down a slope spoke by spoke (McGeer 1990; Coleman, Chatterjee &
  Ruina 1997);
- ``compass_gait``: the two-legged passive walker on a slope (Goswami, Thuilot & Espiau 1998), its heel strike
  from angular-momentum conservation as a ``reset``.

The walkers' ``stride`` functions run one step (an event-terminated run) and return the state just after the
impact: their fixed points are periodic gaits (``jl.periodic_orbit``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.tree_util import Partial

import jaxlagrange as jl

from ._util import param, state
from .pendulums import _double_params, double_pendulum_lagrangian, double_pendulum_positions

# --- bouncing ball ----------------------------------------------------------------------------------------------


def ball_lagrangian(p, q, qdot, t):
    """``L = ½ m ż² − m g z``: free fall, ``z̈ = −g``."""
    return 0.5 * p["m"] * qdot[0] ** 2 - p["m"] * p["g"] * q[0]


def floor(q, qdot, t):
    """The floor ``z = 0``, reached from above."""
    return q[0]


def _ball_positions(q, t):
    return jnp.stack([jnp.stack([jnp.zeros_like(q[0]), q[0]])])


def bouncing_ball(*, m=1.0, g=9.81, e=0.8, z0=1.0, zdot0=0.0) -> jl.System:
    """A ball of mass ``m`` dropped from height ``z0`` onto the floor ``z = 0`` with restitution ``e``: impacts at
    ``t₁ = (ż₀ + v₁)/g``, ``v₁ = √(ż₀² + 2 g z₀)``, then every ``2 eᵏ v₁ / g``, the speed multiplied by ``e`` at each
    (RK4 is exact here: the motion is quadratic in ``t``)."""
    name = "bouncing_ball"
    p = {"m": param(name, "m", m, positive=True), "g": param(name, "g", g), "e": param(name, "e", e)}
    return jl.System(
        Partial(ball_lagrangian, p),
        q0=state(name, "z0", (z0,), 1),
        qdot0=state(name, "zdot0", (zdot0,), 1),
        positions=_ball_positions,
        events=(jl.Event(floor, restitution=p["e"]),),
        params=dict(p),
        links=(),
        coords=("z",),
        name=name,
    )


# --- double pendulum with a joint stop --------------------------------------------------------------------------


def _stop(sign, phi, q, qdot, t):
    # φ ∓ (θ₂ − θ₁): positive while the elbow is inside the stop
    return phi - sign * (q[1] - q[0])


def double_pendulum_stop(
    *, m1=1.0, m2=1.0, l1=1.0, l2=1.0, g=9.81, phi=1.0, e=0.9, theta0=(0.6, -0.2), thetadot0=(0.0, 6.0)
) -> jl.System:
    """The double pendulum (``systems.double_pendulum``) with an elbow stop ``|θ₂ − θ₁| ≤ φ``: at the stop Newton's
    restitution ``e`` along ``n = ∂g/∂q = ∓(−1, 1)`` in the metric of M reverses the relative rate,
    ``(θ̇₂ − θ̇₁)⁺ = −e (θ̇₂ − θ̇₁)⁻``, and keeps the total angular momentum about the pivot, ``p₁ + p₂`` (the stop's
    impulse is internal)."""
    name = "double_pendulum_stop"
    p = _double_params(name, m1, m2, l1, l2, g)
    phi = param(name, "phi", phi, positive=True)
    e = param(name, "e", e)
    return jl.System(
        Partial(double_pendulum_lagrangian, p),
        q0=state(name, "theta0", theta0, 2),
        qdot0=state(name, "thetadot0", thetadot0, 2),
        positions=Partial(double_pendulum_positions, p),
        events=(
            jl.Event(Partial(_stop, 1.0, phi), restitution=e),
            jl.Event(Partial(_stop, -1.0, phi), restitution=e),
        ),
        params={**p, "phi": phi, "e": e},
        links=((-1, 0), (0, 1)),
        coords=("theta1", "theta2"),
        name=name,
    )


# --- rimless wheel ----------------------------------------------------------------------------------------------


def wheel_lagrangian(p, q, qdot, t):
    """The stance spoke as an inverted pendulum, ``θ`` from the slope's normal (forward positive), all the mass at
    the hub: ``L = ½ l² θ̇² − g l cos(θ + γ)`` per unit mass, ``θ̈ = (g/l) sin(θ + γ)``."""
    l, g, gamma = p["l"], p["g"], p["gamma"]
    return 0.5 * l**2 * qdot[0] ** 2 - g * l * jnp.cos(q[0] + gamma)


def _next_spoke(alpha, q, qdot, t):
    # the front spoke lands at θ = α; the hub's angular momentum about the new foot is kept, the component along
    # the old spoke lost: θ̇⁺ = cos(2α) θ̇⁻, and the new stance spoke is at −α
    return q - 2 * alpha, jnp.cos(2 * alpha) * qdot


def _spoke_guard(alpha, q, qdot, t):
    return alpha - q[0]


def _wheel_positions(p, q, t):
    hub = p["l"] * jnp.stack([jnp.sin(q[0] + p["gamma"]), jnp.cos(q[0] + p["gamma"])])
    return jnp.stack([hub])


def rimless_wheel(*, l=1.0, g=9.81, alpha=jnp.pi / 8, gamma=0.08, omega0=None) -> jl.System:
    """A rimless wheel of spokes ``l`` at angles ``2α`` apart on a slope ``γ`` (Coleman, Chatterjee & Ruina 1997).

    Between impacts ``θ̈ = (g/l) sin(θ + γ)``; at ``θ = α`` the next spoke lands (``θ → −α``,
    ``θ̇⁺ = cos(2α) θ̇⁻``). The stride map from just after an impact, ``ω ↦ cos(2α) √(ω² + c)``, ``c = 4 (g/l) sin α
    sin γ``, has the fixed point ``ω*² = c cos²(2α) / (1 − cos²(2α))`` and the eigenvalue ``cos²(2α)`` there. The
    default ``omega0`` is that fixed point."""
    name = "rimless_wheel"
    p = {
        "l": param(name, "l", l, positive=True),
        "g": param(name, "g", g, positive=True),
        "alpha": param(name, "alpha", alpha, positive=True),
        "gamma": param(name, "gamma", gamma),
    }
    if omega0 is None:
        omega0 = float(rimless_fixed_point(p["l"], p["g"], p["alpha"], p["gamma"]))
    return jl.System(
        Partial(wheel_lagrangian, p),
        q0=state(name, "theta0", (-p["alpha"],), 1),
        qdot0=state(name, "omega0", (omega0,), 1),
        positions=Partial(_wheel_positions, p),
        events=(jl.Event(Partial(_spoke_guard, p["alpha"]), reset=Partial(_next_spoke, p["alpha"])),),
        params=dict(p),
        links=((-1, 0),),
        coords=("theta",),
        name=name,
    )


def rimless_fixed_point(l, g, alpha, gamma):
    """The closed-form period-one rate just after an impact, ``ω* = cos 2α √(c / (1 − cos² 2α))``."""
    c = 4 * (g / l) * jnp.sin(alpha) * jnp.sin(gamma)
    c2 = jnp.cos(2 * alpha) ** 2
    return jnp.cos(2 * alpha) * jnp.sqrt(c / (1 - c2))


# --- compass gait -----------------------------------------------------------------------------------------------


def _unit(theta):
    # the leg's direction from its foot to the hip, θ from the vertical, forward (+x) positive
    return jnp.stack([jnp.sin(theta), jnp.cos(theta)])


def gait_points(p, q):
    """``(3, 2)``: the stance leg's mass, the hip and the swing leg's mass, the stance foot at the origin;
    ``q = (θ_s, θ_ns)`` the legs' angles from the vertical (foot to hip)."""
    a, b = p["a"], p["b"]
    l = a + b
    hip = l * _unit(q[0])
    return jnp.stack([a * _unit(q[0]), hip, hip - b * _unit(q[1])])


def swing_foot(p, q):
    return gait_points(p, q)[1] - (p["a"] + p["b"]) * _unit(q[1])


def _masses(p):
    return jnp.stack([p["m"], p["mH"], p["m"]])


def gait_lagrangian(p, q, qdot, t):
    """``L = Σ ½ mᵢ |ṙᵢ|² − Σ mᵢ g yᵢ`` over the point masses ``(m, m_H, m)`` of ``gait_points`` (legs of length
    ``l = a + b``, mass ``m`` at ``a`` from the foot), the velocities by forward-mode autodiff of the positions."""
    r, v = jax.jvp(lambda q: gait_points(p, q), (q,), (qdot,))
    mass = _masses(p)
    return 0.5 * jnp.sum(mass * jnp.sum(v * v, axis=-1)) - p["g"] * jnp.sum(mass * r[:, 1])


def _cross(r, v):
    return r[..., 0] * v[..., 1] - r[..., 1] * v[..., 0]


def heel_strike(p, q, qdot, t):
    """The impact at heel strike, from angular-momentum conservation (Goswami, Thuilot & Espiau 1998): the legs
    swap (``q⁺ = (θ_ns, θ_s)``), the new stance foot ``C`` takes the only impulse, and the old stance foot lifts
    off without one. Kept: the whole walker's angular momentum about ``C``, and the old stance leg's (now the
    swing leg) about the hip point. Both are linear in ``q̇⁺``: ``A q̇⁺ = b``, a 2×2 system solved by Cramer's rule."""
    m = _masses(p)
    r, v = jax.jvp(lambda q: gait_points(p, q), (q,), (qdot,))
    C = swing_foot(p, q)
    H_C = jnp.sum(m * _cross(r - C, v))
    # the old stance leg about the hip point: its only impulse acts there (absolute velocities: the point is the
    # hip's place during the impulse, not a frame moving with it)
    H_hip = m[0] * _cross(r[0] - r[1], v[0])
    qp = q[::-1]

    def after(w):
        # new stance foot at C: the new points are (new stance mass, hip, new swing mass = the old stance leg's)
        rp, vp = jax.jvp(lambda q: gait_points(p, q), (qp,), (w,))
        return jnp.stack([jnp.sum(m * _cross(rp, vp)), m[2] * _cross(rp[2] - rp[1], vp[2])])

    A = jax.jacfwd(after)(jnp.zeros_like(qdot))
    rhs = jnp.stack([H_C, H_hip])
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    w = jnp.stack([rhs[0] * A[1, 1] - A[0, 1] * rhs[1], A[0, 0] * rhs[1] - A[1, 0] * rhs[0]]) / det
    return qp, w


def heel_guard(p, q, qdot, t):
    """``θ_s + θ_ns − 2γ``: zero when both feet are on the slope ``γ`` with the legs apart (the legs-together
    zero at mid-stance, foot scuffing, is not a root of it), crossed upwards at heel strike."""
    return q[0] + q[1] - 2 * p["gamma"]


def _gait_positions(p, q, t):
    pts = gait_points(p, q)
    return jnp.concatenate([pts, swing_foot(p, q)[None]])


def compass_gait(
    *, m=5.0, mH=10.0, a=0.5, b=0.5, g=9.81, gamma=0.0524, theta0=None, thetadot0=None
) -> jl.System:
    """The compass-gait walker of Goswami, Thuilot & Espiau (1998) on a slope ``γ`` (radians; 3° by default).

    Legs of length ``l = a + b`` with a point mass ``m`` at ``a`` from the foot, a hip mass ``m_H``;
    ``q = (θ_s, θ_ns)``, the stance and swing legs' angles from the vertical (forward positive). Heel strike
    (``heel_guard``) swaps the legs, its impact from angular-momentum conservation (``heel_strike``). The default
    state is just after an impact, near the period-one gait (refine it with ``jl.periodic_orbit(stride, …)``)."""
    name = "compass_gait"
    p = {
        "m": param(name, "m", m, positive=True),
        "mH": param(name, "mH", mH, positive=True),
        "a": param(name, "a", a, positive=True),
        "b": param(name, "b", b, positive=True),
        "g": param(name, "g", g, positive=True),
        "gamma": param(name, "gamma", gamma),
    }
    # near Goswami et al.'s period-one gait at 3° (their Table 1): just after an impact, on the guard
    th = (-0.2187, 0.2187 + 2 * p["gamma"]) if theta0 is None else theta0
    w = (1.0925, 0.3770) if thetadot0 is None else thetadot0
    return jl.System(
        Partial(gait_lagrangian, p),
        q0=state(name, "theta0", th, 2),
        qdot0=state(name, "thetadot0", w, 2),
        positions=Partial(_gait_positions, p),
        events=(jl.Event(Partial(heel_guard, p), reset=Partial(heel_strike, p), direction=1, terminal=True),),
        params=dict(p),
        links=((-1, 1), (1, 3)),
        coords=("theta_stance", "theta_swing"),
        name=name,
    )


def stride(system: jl.System, x, *, dt=1e-3, steps=2000):
    """One step of a walker (``rimless_wheel``, ``compass_gait``): ``x = (q, q̇)`` concatenated, ``(2n,)``, just
    after an impact, to the same just after the next impact (its terminal event; the wheel's event is made
    terminal here). Differentiable: ``jax.jacfwd(stride)`` is the return map's Jacobian."""
    n = x.shape[-1] // 2
    events = tuple(
        ev if ev.terminal else jl.Event(ev.guard, reset=ev.reset, restitution=ev.restitution,
                                        direction=ev.direction, terminal=True)
        for ev in system.events
    )
    tr = jl.simulate(system, x[:n], x[n:], dt=dt, steps=steps, save_every=steps, events=events, max_events=1)
    return jnp.concatenate([tr.q[-1], tr.qdot[-1]])
