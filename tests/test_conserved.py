"""Conserved quantities: Noether charges and cyclic momenta stay constant along simulated motion."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl


def kepler_cylindrical(q, v, t):
    # free particle in a central potential, cylindrical (ρ, θ, z): θ is cyclic, so p_θ = m ρ² θ̇ is conserved
    rho, _, z = q
    return 0.5 * (v[0] ** 2 + rho**2 * v[1] ** 2 + v[2] ** 2) + 1.0 / jnp.sqrt(rho**2 + z**2)


@pytest.mark.slow
def test_cyclic_coordinate_found_and_its_momentum_conserved():
    q0, v0 = jnp.array([1.0, 0.0, 0.2]), jnp.array([0.1, 0.9, 0.0])
    assert jl.cyclic_coordinates(kepler_cylindrical, q0, v0) == (1,)
    # the rolling constraint acts on x and y, and phi: only the heading keeps its momentum
    from jaxlagrange import systems

    disk = systems.catalog()["rolling_disk"]()
    assert jl.cyclic_coordinates(disk, disk.q0, disk.qdot0) == (2,)
    tr = jl.simulate(kepler_cylindrical, q0, v0, dt=1e-3, steps=3000, save_every=300)
    p_theta = tr.q[:, 0] ** 2 * tr.qdot[:, 1]  # closed form m ρ² θ̇
    np.testing.assert_allclose(p_theta, p_theta[0], rtol=1e-9)
    np.testing.assert_allclose(
        jax.vmap(jl.momenta(kepler_cylindrical), (0, 0, None))(tr.q, tr.qdot, 0.0)[:, 1], p_theta, rtol=1e-13
    )


def test_noether_charge_of_rotations_is_angular_momentum():
    # δr = ẑ × r leaves a central-force Lagrangian invariant: its charge is L_z = x ẏ − y ẋ, conserved.
    L = lambda r, v, t: 0.5 * v @ v + 1.0 / jnp.linalg.norm(r)  # noqa: E731
    Jz = jl.noether_charge(L, lambda r, t: jnp.array([-r[1], r[0], 0.0]))
    r0, v0 = jnp.array([1.0, 0.0, 0.3]), jnp.array([0.0, 0.8, 0.1])
    np.testing.assert_allclose(Jz(r0, v0, 0.0), r0[0] * v0[1] - r0[1] * v0[0])
    tr = jl.simulate(L, r0, v0, dt=1e-3, steps=2000, method="variational", save_every=200)
    Js = jax.vmap(Jz, (0, 0, None))(tr.q, tr.qdot, 0.0)
    np.testing.assert_allclose(
        Js, Js[0], rtol=1e-11
    )  # the variational integrator conserves it exactly (discrete Noether)
    assert jl.cyclic_coordinates(L, r0, v0) == ()
