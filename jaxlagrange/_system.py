"""``jl.System``: a Lagrangian together with its constraints, forces, initial state and drawing map."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class System:
    """A mechanical system, callable as its Lagrangian ``L(q, q̇, t)``.

    Fields:
      lagrangian: ``L(q, qdot, t) -> ()``.
      constraints: holonomic ``C(q, t) -> (m,)``, motion held on ``C = 0``; or ``None``.
      forces: generalized forces ``Q(q, qdot, t) -> (n,)`` entering ``d/dt ∂L/∂q̇ − ∂L/∂q = Q``; or ``None``.
      velocity_constraints: nonholonomic ``D(q, qdot, t) -> (k,)``, affine in ``qdot`` (``A(q, t) q̇ + a(q, t)``),
        motion held on ``D = 0`` (rolling without slipping); or ``None``.
      q0, qdot0: default initial state, ``(n,)``.
      positions: ``positions(q, t) -> (k, d)`` Cartesian points (``d`` = 2 or 3) for drawing; or ``None``.
      events: a tuple of ``jl.Event`` (impacts, switches), used by ``simulate`` unless the caller passes others;
        ``()`` for none.
      params: the physical parameters the system was built from (a dict of scalars), for display.
      links: pairs ``(i, j)`` of point indices drawn as rods; ``-1`` stands for the fixed origin.
      coords: names of the generalized coordinates.
      name: catalog name.

    Array leaves (``q0``, ``params`` and any arrays inside the callables, such as a ``Partial``'s arguments) are
    data: changing their values does not recompile a simulation.
    """

    lagrangian: Callable
    _: dataclasses.KW_ONLY
    constraints: Callable | None = None
    forces: Callable | None = None
    velocity_constraints: Callable | None = None
    q0: Any = None
    qdot0: Any = None
    positions: Callable | None = None
    events: tuple = ()
    params: dict = dataclasses.field(default_factory=dict)
    links: tuple = dataclasses.field(default=(), metadata={"static": True})
    coords: tuple = dataclasses.field(default=(), metadata={"static": True})
    name: str = dataclasses.field(default="", metadata={"static": True})

    def __call__(self, q, qdot, t):
        return self.lagrangian(q, qdot, t)

    @property
    def n(self) -> int:
        """Number of generalized coordinates (from ``q0``)."""
        return int(jnp.shape(self.q0)[-1])

    @property
    def m(self) -> int:
        """Number of holonomic constraints."""
        if self.constraints is None:
            return 0
        return int(jax.eval_shape(self.constraints, jnp.asarray(self.q0), 0.0).shape[0])

    def replace(self, **changes) -> System:
        return dataclasses.replace(self, **changes)
