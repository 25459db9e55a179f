"""Generalized forces from a dissipation function.

Rayleigh's dissipation function ``F(q, q̇, t)`` gives the generalized friction forces ``Q = −∂F/∂q̇``, which enter
``d/dt ∂L/∂q̇ − ∂L/∂q = Q``. For ``F = ½ q̇ᵀ B(q) q̇`` (quadratic in ``q̇``), Euler's theorem gives the power
balance ``dE/dt = Q·q̇ = −2F`` for a Lagrangian without explicit time dependence.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RayleighForces:
    """``Q(q, q̇, t) = −∂F/∂q̇``, shape ``(n,)``. A pytree: the array leaves of a pytree ``F`` (a ``Partial``, a
    dataclass) are data, so a new damping coefficient does not recompile a simulation."""

    dissipation: Callable

    def __call__(self, q, qdot, t):
        F, pullback = jax.vjp(lambda v: self.dissipation(q, v, t), qdot)
        if jnp.shape(F) != ():
            raise ValueError(
                f"rayleigh: the dissipation function F(q, qdot, t) must return a scalar, got shape {jnp.shape(F)} "
                "(for forces Q(q, qdot, t) of shape (n,), pass them as forces= directly)"
            )
        return -pullback(jnp.ones_like(F))[0]


def rayleigh(F: Callable) -> RayleighForces:
    """Forces ``Q = −∂F/∂q̇`` from a dissipation function ``F(q, qdot, t) -> ()``, for ``forces=``.

    ``jl.simulate(L, q0, v0, dt=..., steps=..., forces=jl.rayleigh(lambda q, v, t: 0.5 * b * v @ v))`` is the
    linearly damped system ``d/dt ∂L/∂q̇ − ∂L/∂q = −b q̇``.
    """
    return RayleighForces(F)
