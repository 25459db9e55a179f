"""The problem object: a Lagrangian with its constraints and forces, and the way its equations are solved.

Every public function takes a Lagrangian (or a ``jl.System``) and optional ``constraints`` ``C(q, t)``, ``forces``
``Q(q, q̇, t)`` and ``velocity_constraints`` ``D(q, q̇, t)``. They are resolved into one ``Problem`` at the public
boundary (``make_problem``), with a System's own constraints and forces as the defaults, and everything inside the
package takes ``(problem, q, qdot, t)``.

The problem also carries the two choices of how its equations ``M q̈ = f (+ Jᵀλ)`` are solved:

- ``solver``: ``"cholesky"`` (fast, for a symmetric positive definite ``M``), ``"lu"`` (any invertible ``M``,
  partial pivoting), ``"pinv"`` (least squares, as in Lagrangian Neural Networks);
- ``route``: ``"entries"`` (the Euler–Lagrange terms built scalar entry by scalar entry, ``_entries.py``: one fused
  loop at run time, for small programs) or ``"arrays"`` (``_dynamics.py``: compile time grows slowly with ``n``).
  It is decided once per problem at trace time (``routed``), from the size of ``L``'s program.

and one choice of how the evaluation is compiled: ``staged`` (set by ``simulate`` on its fast struct-of-arrays loop)
makes every evaluation of ``q̈`` its own compiled unit (see ``_motion._staged``).

A ``Problem`` is a pytree: array leaves inside the callables are data, so a new parameter value never recompiles.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp

from ._system import System

SOLVERS = ("cholesky", "lu", "pinv")

# The scalar-entry route is used when ``n ≤ _ENTRIES_MAX`` and the straight-line program stays small: its size is
# about ``K n (n + 3) / 2`` scalar operations for a Lagrangian of ``K`` scalar operations, and XLA's compile time
# grows faster than linearly in it. Beyond, the array route, whose trace and compile time grow slowly with ``n``.
_ENTRIES_MAX = 6
_ENTRIES_BUDGET = 400


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Problem:
    """``L(q, q̇, t)`` with holonomic constraints ``C(q, t)``, forces ``Q(q, q̇, t)``, velocity constraints
    ``D(q, q̇, t)`` (each may be ``None``), the linear ``solver``, the ``route`` (``"auto"`` until ``routed``) and
    whether the entry route evaluates ``sin``/``cos`` with the plain-``jnp`` polynomials of ``_fastmath``, and
    whether each evaluation of ``q̈`` is compiled as its own unit (``staged``)."""

    lagrangian: Callable
    constraints: Callable | None = None
    forces: Callable | None = None
    velocity_constraints: Callable | None = None
    solver: str = dataclasses.field(default="cholesky", metadata={"static": True})
    route: str = dataclasses.field(default="auto", metadata={"static": True})
    fast_math: bool = dataclasses.field(default=False, metadata={"static": True})
    staged: bool = dataclasses.field(default=False, metadata={"static": True})

    @property
    def constrained(self) -> bool:
        return self.constraints is not None or self.velocity_constraints is not None

    def routed(self, q, qdot, t) -> Problem:
        """This problem with its route decided for states shaped like ``q``; a no-op once decided. ``fast_math``
        stays on only where it can pay: on the entry route, for a Lagrangian that calls ``sin`` or ``cos``."""
        if self.route != "auto":
            return self
        route, trig = _choose_route(self, q, qdot, t)
        return dataclasses.replace(self, route=route, fast_math=self.fast_math and route == "entries" and trig)

    def replace(self, **changes) -> Problem:
        return dataclasses.replace(self, **changes)


def as_time(t, like):
    """``t`` as a scalar of ``like``'s dtype (the state's), so float64 runs stay float64 and float32 stay float32."""
    return jnp.asarray(t, dtype=jnp.result_type(like[0] if isinstance(like, tuple) else like))


def make_problem(
    L: Callable,
    constraints: Callable | None = None,
    forces: Callable | None = None,
    velocity_constraints: Callable | None = None,
    solver: str = "cholesky",
) -> Problem:
    """The one way in: resolve a Lagrangian or ``jl.System`` and the optional parts into a ``Problem``.

    A System's own constraints, forces and velocity constraints are used unless others are passed.
    """
    if isinstance(L, Problem):
        return L
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}: use one of {', '.join(map(repr, SOLVERS))}")
    if isinstance(L, System):
        constraints = L.constraints if constraints is None else constraints
        forces = L.forces if forces is None else forces
        velocity_constraints = L.velocity_constraints if velocity_constraints is None else velocity_constraints
    for name, f in (
        ("L", L),
        ("constraints", constraints),
        ("forces", forces),
        ("velocity_constraints", velocity_constraints),
    ):
        if f is not None and not callable(f):
            raise ValueError(f"{name} must be callable, got {type(f).__name__}")
    return Problem(L, constraints, forces, velocity_constraints, solver)


def jaxpr_size(jaxpr) -> int:
    """Scalar operations of a jaxpr: the entries of every equation's outputs, calls included."""
    k = 0
    for eqn in jaxpr.eqns:
        # a custom_jvp/custom_vjp call keeps its body under "call_jaxpr": count it too
        sub = eqn.params.get("jaxpr", eqn.params.get("call_jaxpr"))
        if isinstance(sub, jax.extend.core.ClosedJaxpr):
            k += jaxpr_size(sub.jaxpr)
            continue
        k += sum(math.prod(getattr(v.aval, "shape", ())) for v in eqn.outvars)
    return k


def _primitives(jaxpr) -> set:
    """The names of the primitives of a jaxpr, calls included."""
    out = set()
    for eqn in jaxpr.eqns:
        out.add(eqn.primitive.name)
        sub = eqn.params.get("jaxpr", eqn.params.get("call_jaxpr"))
        if isinstance(sub, jax.extend.core.ClosedJaxpr):
            out |= _primitives(sub.jaxpr)
    return out


def _choose_route(problem: Problem, q, qdot, t) -> tuple[str, bool]:
    """``(route, whether L calls sin or cos)``."""
    n = q.shape[-1]
    if n > _ENTRIES_MAX:
        return "arrays", False
    jaxpr = jax.make_jaxpr(problem.lagrangian)(q, qdot, as_time(t, q)).jaxpr
    route = "entries" if jaxpr_size(jaxpr) * n * (n + 3) // 2 <= _ENTRIES_BUDGET else "arrays"
    return route, bool(_primitives(jaxpr) & {"sin", "cos"})
