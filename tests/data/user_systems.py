"""User system file for the command-line tests: factories that return jl.System with defaults."""

import jax.numpy as jnp

import jaxlagrange as jl


def double_pendulum(m1=1.0, m2=1.0, l1=1.0, l2=1.0, g=9.81):
    """Planar double pendulum in the angles from the downward vertical."""
    if min(m1, m2, l1, l2) <= 0:
        raise ValueError("masses and lengths must be positive")

    def positions(q, t):
        p1 = l1 * jnp.array([jnp.sin(q[0]), -jnp.cos(q[0])])
        return jnp.stack([p1, p1 + l2 * jnp.array([jnp.sin(q[1]), -jnp.cos(q[1])])])

    def L(q, qdot, t):
        v = jnp.stack(
            [
                l1 * qdot[0] * jnp.array([jnp.cos(q[0]), jnp.sin(q[0])]),
                l1 * qdot[0] * jnp.array([jnp.cos(q[0]), jnp.sin(q[0])])
                + l2 * qdot[1] * jnp.array([jnp.cos(q[1]), jnp.sin(q[1])]),
            ]
        )
        y = positions(q, t)[:, 1]
        T = 0.5 * m1 * jnp.sum(v[0] ** 2) + 0.5 * m2 * jnp.sum(v[1] ** 2)
        return T - g * (m1 * y[0] + m2 * y[1])

    return jl.System(
        L,
        q0=jnp.array([2.0, 2.5]),
        qdot0=jnp.zeros(2),
        positions=positions,
        params={"m1": m1, "m2": m2, "l1": l1, "l2": l2, "g": g},
        links=((-1, 0), (0, 1)),
        coords=("theta1", "theta2"),
        name="user_double_pendulum",
    )


def cartesian_pendulum(m=1.0, l=1.0, g=9.81):
    """Plane pendulum in Cartesian (x, y) held on x² + y² = l² by a multiplier."""

    def L(q, qdot, t):
        return 0.5 * m * jnp.sum(qdot**2) - m * g * q[1]

    def C(q, t):
        return jnp.array([q[0] ** 2 + q[1] ** 2 - l**2])

    return jl.System(
        L,
        constraints=C,
        q0=jnp.array([l * jnp.sin(0.5), -l * jnp.cos(0.5)]),
        qdot0=jnp.zeros(2),
        positions=lambda q, t: q[None, :],
        params={"m": m, "l": l, "g": g},
        links=((-1, 0),),
        coords=("x", "y"),
        name="user_cartesian_pendulum",
    )


def charged_particle(m=1.0, e=1.0, B=2.0):
    """Charged particle in a uniform field B ẑ (symmetric gauge A = B/2 (−y, x, 0)): a helix about the z axis."""

    def L(q, qdot, t):
        A = 0.5 * B * jnp.array([-q[1], q[0], 0.0])
        return 0.5 * m * jnp.sum(qdot**2) + e * jnp.dot(qdot, A)

    return jl.System(
        L,
        q0=jnp.array([0.5, 0.0, 0.0]),
        qdot0=jnp.array([0.0, 1.0, 0.3]),
        positions=lambda q, t: q[None, :],
        params={"m": m, "e": e, "B": B},
        coords=("x", "y", "z"),
        name="user_charged_particle",
    )


def driven_oscillator(m=1.0, k=1.0, F=0.5, w=1.3):
    """Oscillator with an explicitly time-dependent drive, L = ½ m ẋ² − ½ k x² + F x cos(w t): no energy law."""

    def L(q, qdot, t):
        return 0.5 * m * qdot[0] ** 2 - 0.5 * k * q[0] ** 2 + F * q[0] * jnp.cos(w * t)

    return jl.System(
        L,
        q0=jnp.array([1.0]),
        qdot0=jnp.zeros(1),
        params={"m": m, "k": k, "F": F, "w": w},
        coords=("x",),
        name="user_driven_oscillator",
    )


def not_a_system():
    return 42
