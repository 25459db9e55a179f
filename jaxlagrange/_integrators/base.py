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

from .._problem import Problem


@dataclasses.dataclass(frozen=True)
class AbstractIntegrator:
    """Base of the fixed-step integrators."""

    order: ClassVar[int]
    #: whether the method handles velocity (nonholonomic) constraints
    velocity_constraints: ClassVar[bool] = False
    #: whether ``init``/``step``/``observe`` also work on a state whose vectors are tuples of scalars (one per
    #: coordinate): ``simulate`` then carries a batch as one ``(B,)`` array per coordinate on the entry route
    entrywise: ClassVar[bool] = False

    def init(self, problem: Problem, q, qdot, t) -> Any:
        raise NotImplementedError

    def step(self, problem: Problem, state: Any, t, dt) -> tuple[Any, Any]:
        raise NotImplementedError

    def observe(self, problem: Problem, state: Any):
        raise NotImplementedError
