"""Lagrangians shared by several test files, with their hand-derived equations of motion as independent oracles."""

import jax.numpy as jnp


def double_pendulum(q, v, t, m1=1.0, m2=1.0, l1=1.0, l2=1.0, g=9.81):
    """The seed's double pendulum by angles (with l₁² in the first kinetic term: the seed has a typo there)."""
    t1, t2 = q[0], q[1]
    w1, w2 = v[0], v[1]
    return (
        0.5 * (m1 + m2) * l1**2 * w1**2
        + 0.5 * m2 * l2**2 * w2**2
        + m2 * l1 * l2 * jnp.cos(t1 - t2) * w1 * w2
        + (m1 + m2) * g * l1 * jnp.cos(t1)
        + m2 * g * l2 * jnp.cos(t2)
    )


def double_pendulum_eom(q, v, g=9.81):
    """Closed-form q̈ of ``double_pendulum`` for unit masses and rods (solved by hand from the 2×2 system)."""
    th1, th2 = q[0], q[1]
    w1, w2 = v[0], v[1]
    c, s = jnp.cos(th1 - th2), jnp.sin(th1 - th2)
    den = 2 - c * c
    a1 = (-s * (w2**2 + w1**2 * c) - g * (2 * jnp.sin(th1) - c * jnp.sin(th2))) / den
    a2 = (s * (2 * w1**2 + w2**2 * c) + 2 * g * (jnp.sin(th1) * c - jnp.sin(th2))) / den
    return jnp.stack([a1, a2])
