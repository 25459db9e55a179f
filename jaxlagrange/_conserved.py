"""Conserved quantities: the energy function (in ``_dynamics``), Noether charges and cyclic coordinates
(``_diagnostics`` holds the numerical tests behind the latter)."""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp

from ._calls import as_time
from ._dynamics import momenta
from ._problem import make_problem


def noether_charge(L: Callable, generator: Callable) -> Callable:
    """The Noether charge ``J(q, q̇, t) = ∂L/∂q̇ · δq`` of a symmetry with generator ``δq = generator(q, t)``.

    If the point transformations ``q → q + ε δq(q, t)`` leave ``L`` invariant, ``J`` is conserved along the motion.
    Examples: ``δq = e_i`` for a cyclic coordinate ``q^i`` gives its momentum ``p_i``; ``δr = ẑ × r`` for a
    rotation about ``z`` gives the angular momentum ``L_z``.
    """
    p = momenta(make_problem(L).lagrangian)

    def J(q, qdot, t):
        return jnp.dot(p(q, qdot, t), generator(q, as_time(t, q)))

    return J


def cyclic_coordinates(
    L: Callable, q, qdot, *, constraints=None, forces=None, velocity_constraints=None
) -> tuple[int, ...]:
    """Indices ``i`` of the coordinates whose momenta ``p_i = ∂L/∂q̇_i`` are conserved: ``∂L/∂q^i = 0`` (the
    coordinate is cyclic) and no generalized or constraint force acts on it (``Q_i = 0``, ``∂C/∂q^i = 0``,
    ``∂D/∂q̇^i = 0``). A System's own constraints and forces are used by default.

    Decided numerically on concrete inputs: the derivatives must vanish to rounding at a few random states near
    ``(q, q̇)``.
    """
    from ._diagnostics import conservation

    return conservation(
        L, q, qdot, constraints=constraints, forces=forces, velocity_constraints=velocity_constraints
    ).cyclic
