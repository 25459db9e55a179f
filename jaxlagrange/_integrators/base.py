"""The one integrator interface shared by every method.

An integrator is an immutable, hashable dataclass of hyperparameters with three pure functions of a problem
(``_problem.Problem``, its route already decided):

- ``init(problem, q, q̇, t) -> state``;
- ``step(problem, state, t, dt) -> (state, ok)``, where ``ok`` is a boolean scalar: ``False`` when the step could
  not be trusted (an implicit solve that did not converge, a constraint residual left above tolerance), so that
  ``simulate`` can flag the trajectory instead of returning garbage;
- ``observe(problem, state) -> (q, q̇)``.

``simulate`` drives any of them the same way inside ``lax.scan``; ``order`` is the global order of accuracy.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax.numpy as jnp

from .._problem import Problem


@dataclasses.dataclass(frozen=True)
class AbstractIntegrator:
    """Base of the fixed-step integrators."""

    order: ClassVar[int]
    #: whether the method handles velocity (nonholonomic) constraints
    velocity_constraints: ClassVar[bool] = False

    def init(self, problem: Problem, q, qdot, t) -> Any:
        raise NotImplementedError

    def step(self, problem: Problem, state: Any, t, dt) -> tuple[Any, Any]:
        raise NotImplementedError

    def observe(self, problem: Problem, state: Any):
        raise NotImplementedError


def constraint_tolerance(dtype) -> float:
    """How far off ``C = 0`` a state may be, relative to ``max(1, |q|)``: ``10⁴ ε`` of the dtype (2e-12 in float64,
    1e-3 in float32). Used for initial states and for the residual left after each projection."""
    return float(1e4 * jnp.finfo(dtype).eps)


def on_surface(problem: Problem, q, t):
    """Whether ``C(q, t) = 0`` holds to ``constraint_tolerance`` (``True`` without holonomic constraints)."""
    if problem.constraints is None:
        return jnp.ones((), bool)
    c = jnp.asarray(problem.constraints(q, t), q.dtype)
    scale = jnp.maximum(1.0, jnp.max(jnp.abs(q)))
    return jnp.max(jnp.abs(c)) <= constraint_tolerance(q.dtype) * scale
