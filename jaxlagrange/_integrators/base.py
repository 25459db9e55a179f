"""The one integrator interface shared by every method.

An integrator is an immutable, hashable dataclass of hyperparameters with three pure functions:
``init(problem, q, q̇, t) -> state``, ``step(problem, state, t, dt) -> state`` and
``observe(problem, state) -> (q, q̇)``. ``simulate`` drives any of them the same way inside ``lax.scan``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, ClassVar

import jax.numpy as jnp

from .._constraints import constrained_accelerations, project_state
from .._dynamics import el_accelerations, mass_matrix


@dataclasses.dataclass(frozen=True)
class Problem:
    """A Lagrangian with its (optional) holonomic constraints and generalized forces, for one trajectory."""

    lagrangian: Callable
    constraints: Callable | None = None
    forces: Callable | None = None
    velocity_constraints: Callable | None = None

    @property
    def constrained(self) -> bool:
        return self.constraints is not None or self.velocity_constraints is not None

    def accelerations(self, q, qdot, t):
        if not self.constrained:
            return el_accelerations(self.lagrangian, self.forces, q, qdot, t)
        return self.solve(q, qdot, t)[0]

    def multipliers(self, q, qdot, t):
        return self.solve(q, qdot, t)[1]

    def solve(self, q, qdot, t):
        """``(q̈, λ)`` of the constrained equations."""
        return constrained_accelerations(
            self.lagrangian, self.constraints, self.forces, q, qdot, t, self.velocity_constraints
        )

    def mass(self, q, qdot, t):
        return mass_matrix(self.lagrangian)(q, qdot, t)

    def project(self, q, qdot, t, iters):
        return project_state(self.lagrangian, self.constraints, q, qdot, t, iters, self.velocity_constraints)


@dataclasses.dataclass(frozen=True)
class AbstractIntegrator:
    """Base of the fixed-step integrators. ``order`` is the global order of accuracy."""

    order: ClassVar[int]

    def init(self, problem: Problem, q, qdot, t) -> Any:
        raise NotImplementedError

    def step(self, problem: Problem, state: Any, t, dt) -> Any:
        raise NotImplementedError

    def observe(self, problem: Problem, state: Any):
        raise NotImplementedError


def as_dtype(x, like):
    return jnp.asarray(x, dtype=jnp.result_type(like))
