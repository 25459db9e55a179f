"""A stiff spring for the failure-reporting tests: L = ½ m ẋ² − ½ k x², at rest at its equilibrium by default.

With k = 1e6 (ω = 1000) and dt = 0.1, ω dt = 100 lies far outside classical RK4's stability interval (|ω dt| ≤ 2.83):
every state but the equilibrium itself grows by |R(iω dt)| ≈ (ω dt)⁴/24 per step until it overflows.
"""

import jax.numpy as jnp

import jaxlagrange as jl


def spring(m=1.0, k=1e6):
    return jl.System(
        lambda q, qdot, t: 0.5 * m * jnp.sum(qdot**2) - 0.5 * k * jnp.sum(q**2),
        q0=jnp.zeros(1),
        qdot0=jnp.zeros(1),
        params={"m": m, "k": k},
        coords=("x",),
        name="stiff_spring",
    )
