"""``jl.project``: move a state onto the constraint surface on request."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from ._constraints import project_state
from ._system import resolve, resolve_velocity


def project(
    L: Callable,
    constraints: Callable | None,
    q,
    qdot,
    t=0.0,
    *,
    iters: int = 8,
    velocity_constraints: Callable | None = None,
):
    """Project ``(q, q̇)`` onto ``C(q, t) = 0`` and ``J q̇ + ∂C/∂t = 0``, correcting in the kinetic metric ``M``.

    Velocity constraints ``D(q, q̇, t) = 0`` (a System's own by default) are imposed on ``q̇`` too.
    Returns ``(q, qdot)`` of the same shapes; leading axes are a batch. ``iters`` Newton steps on the positions
    (quadratic convergence near the surface); the velocity projection is exact.
    """
    L, constraints, _ = resolve(L, constraints)
    D = resolve_velocity(L, velocity_constraints)
    if constraints is None and D is None:
        raise ValueError("project needs constraints: pass constraints=C or a System that has them")
    q = jnp.asarray(q)
    qdot = jnp.asarray(qdot, dtype=q.dtype)
    if q.shape != qdot.shape:
        raise ValueError(f"q and qdot must have the same shape, got {q.shape} and {qdot.shape}")
    f = lambda a, b: project_state(L, constraints, a, b, t, iters, D)  # noqa: E731
    for _ in range(q.ndim - 1):
        f = jax.vmap(f)
    return f(q, qdot)
