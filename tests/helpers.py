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


def chain_urdf(N: int) -> str:
    """A serial chain of ``N`` revolute joints as URDF text: unit links along x with their centre of mass at the
    middle, axes alternating y and z, viscous damping 0.1 (for the scale tests and benchmarks/bench_multibody)."""
    links = "".join(
        f'<link name="l{i}"><inertial><origin xyz="0.5 0 0"/><mass value="1"/>'
        f'<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.09" iyz="0" izz="0.09"/></inertial></link>'
        for i in range(N + 1)
    )
    joints = "".join(
        f'<joint name="j{i:04d}" type="revolute"><parent link="l{i}"/><child link="l{i + 1}"/>'
        f'<origin xyz="{0.0 if i == 0 else 1.0} 0 0"/><axis xyz="0 {(i + 1) % 2} {i % 2}"/>'
        f'<limit lower="-3" upper="3" effort="1" velocity="1"/><dynamics damping="0.1"/></joint>'
        for i in range(N)
    )
    return f'<robot name="chain{N}">{links}{joints}</robot>'
