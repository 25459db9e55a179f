"""How the package calls the user's functions: ``t`` in the state's dtype, and the forces ``Q(q, q̇, t)``.

Every evaluation of ``L(q, q̇, t)``, ``C(q, t)``, ``Q(q, q̇, t)`` and ``D(q, q̇, t)`` inside the package takes
``t`` as a scalar of the state's dtype (``as_time``: float64 runs stay float64, float32 stay float32), and the
forces go through ``call_forces``, which turns a missing input into a ``ValueError`` that says what to do.

This module sits below ``_problem`` and the backends (``_backends``), which all evaluate forces.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import jax.numpy as jnp

from ._facts import takes_input

if TYPE_CHECKING:
    from ._problem import Problem


def as_time(t, like):
    """``t`` as a scalar of ``like``'s dtype (the state's), so float64 runs stay float64 and float32 stay float32."""
    return jnp.asarray(t, dtype=jnp.result_type(like[0] if isinstance(like, tuple) else like))


def call_forces(Q: Callable, q, qdot, t):
    """``Q(q, q̇, t)``: the one way the package evaluates forces without an input. Forces that take one,
    ``Q(q, q̇, t, u)``, fail there with a raw ``TypeError`` (a missing ``u``): they get a ``ValueError`` that says
    what to do instead. Only that error path traces anything (``_facts.takes_input``): where the forces work it
    costs nothing."""
    try:
        return Q(q, qdot, t)
    except TypeError:
        if not takes_input(Q, q, qdot, t, None):
            raise
    raise ValueError(
        "the forces take an input u, Q(q, qdot, t, u) (a robot after with_actuators(), say), and this call has none "
        "to give them: hold one with forces=lambda q, qdot, t: Q(q, qdot, t, u) (System.replace(forces=...)), or "
        "simulate with controls=U"
    )


def force(problem: Problem, q, qdot, t):
    """``Q(q, q̇, t)`` in ``q``'s dtype, zeros without forces."""
    Q = problem.forces
    return jnp.zeros_like(q) if Q is None else jnp.asarray(call_forces(Q, q, qdot, t), dtype=q.dtype)
