"""The problem object: a Lagrangian with its constraints and forces, and the way its equations are solved.

Every public function takes a Lagrangian (or a ``jl.System``) and optional ``constraints`` ``C(q, t)``, ``forces``
``Q(q, q̇, t)`` and ``velocity_constraints`` ``D(q, q̇, t)``. They are resolved into one ``Problem`` at the public
boundary (``make_problem``), with a System's own constraints and forces as the defaults, and everything inside the
package takes ``(problem, q, qdot, t)``.

The problem also carries the two choices of how its equations ``M q̈ = f (+ Jᵀλ)`` are solved:

- ``solver``: ``"cholesky"`` (fast, for a symmetric positive definite ``M``), ``"lu"`` (any invertible ``M``,
  partial pivoting), ``"pinv"`` (least squares, as in Lagrangian Neural Networks);
- ``backend``: how the Euler–Lagrange terms are evaluated (``_backends``): scalar entries (one fused loop at run
  time, for small programs), autodiff on arrays (compile time grows slowly with ``n``), or the terms a Lagrangian
  carries itself (a kinematic tree). Its ``route`` (``"entries"`` or ``"arrays"``) is the route table's column.
  ``simulate`` takes the route from the table (``_route.decide``, which also looks at the batch and the transform)
  and sets it by name (``replace(route=...)``); elsewhere it is decided once per problem at trace time (``routed``),
  from the size of ``L``'s program. Either way ``_route`` maps the route and the Lagrangian to the backend.

and one choice of how the evaluation is compiled: ``staged`` (set by ``simulate`` from the route table)
makes every evaluation of ``q̈`` its own compiled unit (see ``_motion._staged``).

Inputs (``simulate(..., controls=U)``): the forces then take the input, ``Q(q, q̇, t, u)``. The input is a property
of a whole step, not of a stage, so it is bound into the problem for that step (``with_input``): the step sees an
ordinary ``Q(q, q̇, t)`` with ``u`` held, every stage of an RK4 step and every substep of a variational step reads
the same ``u`` by construction, and neither the integrators nor the backends need to know about
inputs. Which signature a System's forces have is decided by a trial trace (``forces_take_input``), not by
inspecting arguments: a ``Partial``, a dataclass with ``__call__`` or ``*args`` all answer a trace the same way.

A ``Problem`` is a pytree: array leaves inside the callables are data, so a new parameter value never recompiles.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax
import jax.extend.core

from . import _route
from ._backends import Backend
from ._calls import as_time
from ._facts import remembered, structure_key, takes_input
from ._system import System

SOLVERS = ("cholesky", "lu", "pinv")

@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Problem:
    """``L(q, q̇, t)`` with holonomic constraints ``C(q, t)``, forces ``Q(q, q̇, t)``, velocity constraints
    ``D(q, q̇, t)`` (each may be ``None``), the linear ``solver``, the ``backend`` (``None`` until ``routed``) and
    whether the entry route evaluates ``sin``/``cos`` with the plain-``jnp`` polynomials of ``_fastmath``, and
    whether each evaluation of ``q̈`` is compiled as its own unit (``staged``)."""

    lagrangian: Callable
    constraints: Callable | None = None
    forces: Callable | None = None
    velocity_constraints: Callable | None = None
    solver: str = dataclasses.field(default="cholesky", metadata={"static": True})
    backend: Backend | None = dataclasses.field(default=None, metadata={"static": True})
    fast_math: bool = dataclasses.field(default=False, metadata={"static": True})
    staged: bool = dataclasses.field(default=False, metadata={"static": True})

    @property
    def constrained(self) -> bool:
        return self.constraints is not None or self.velocity_constraints is not None

    @property
    def route(self) -> str:
        """The route table's name of the backend: ``"entries"`` or ``"arrays"``, ``"auto"`` until ``routed``."""
        return "auto" if self.backend is None else self.backend.route

    def routed(self, q, qdot, t) -> Problem:
        """This problem with its backend decided for states shaped like ``q`` (``_route.for_problem``); a no-op
        once decided. ``fast_math`` stays on only where it can pay: on the entry route, for a Lagrangian that calls
        ``sin`` or ``cos``."""
        if self.backend is not None:
            return self
        size, trig, _ = program_facts(self, q, qdot, t)
        backend, fast_math = _route.for_problem(self.lagrangian, q.shape[-1], size, trig, self.fast_math)
        return dataclasses.replace(self, backend=backend, fast_math=fast_math)

    def replace(self, **changes) -> Problem:
        """This problem with ``changes``; ``route="entries"``/``"arrays"`` (or ``"auto"``) sets the backend of that
        route for this problem's Lagrangian (``_route.backend``, with ``articulated``: whether a tree's
        articulated-body ``q̈`` may serve), as ``simulate`` does with the table's decision."""
        if "route" in changes:
            L = changes.get("lagrangian", self.lagrangian)
            changes["backend"] = _route.backend(changes.pop("route"), L, changes.pop("articulated", True))
        return dataclasses.replace(self, **changes)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class HeldInput:
    """``Q(q, q̇, t) = forces(q, q̇, t, u)`` with the input ``u`` held: the forces of one step of a controlled run.
    A pytree, so ``u`` (a traced value inside the loop) is data."""

    forces: Callable
    u: object

    def __call__(self, q, qdot, t):
        return self.forces(q, qdot, t, self.u)


def with_input(problem: Problem, u) -> Problem:
    """``problem`` with its input-taking forces ``Q(q, q̇, t, u)`` evaluated at the held input ``u``."""
    return problem.replace(forces=HeldInput(problem.forces, u))


def forces_take_input(problem: Problem, q, qdot, t, u) -> bool | None:
    """Whether the problem's forces take the input: ``True`` for ``Q(q, q̇, t, u)``, ``False`` for ``Q(q, q̇, t)``
    (``None`` without forces), decided by a trial trace (``jax.eval_shape``, nothing runs) with the shapes of one
    state and one input row ``u`` (``(k,)``; ``None``: a placeholder ``(1,)``). The signature the caller asks for is
    tried first, so forces that accept both (``u=None`` as a default) count as what is asked. When neither traces,
    the answer is the signature asked for: the caller's structure check then reports the forces' own error."""
    return None if problem.forces is None else takes_input(problem.forces, q, qdot, t, u)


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


def program_facts(problem: Problem, q, qdot, t) -> tuple[int | None, bool, bool]:
    """``(size, trig, lookup)``: the scalar operations of ``L``'s program at states shaped like ``q`` (``None``
    when ``n`` is too large for the entry route, untraced), whether ``L`` or the forces call ``sin`` or ``cos``,
    and whether they index an array by a traced value (``gather``, ``dynamic_slice``); what ``_route`` decides
    from. Traced only where the entry route could take ``L`` (``_route.measured``): a large ``n``, or a Lagrangian
    that carries its own terms (a kinematic tree), takes the array route untraced."""
    if not _route.measured(q.shape[-1], problem.lagrangian):
        return None, False, False
    t = as_time(t, q)
    return remembered("program_facts", structure_key(problem, q, qdot, t), lambda: _traced_facts(problem, q, qdot, t))


def _traced_facts(problem: Problem, q, qdot, t) -> tuple[int | None, bool, bool]:
    jaxpr = jax.make_jaxpr(problem.lagrangian)(q, qdot, t).jaxpr
    prims = _primitives(jaxpr)
    if problem.forces is not None:
        try:
            prims |= _primitives(jax.make_jaxpr(problem.forces)(q, qdot, t).jaxpr)
        except TypeError:
            # Forces Q(q, q̇, t, u) run only with an input held (``with_input``; ``simulate`` decides from that
            # problem): without one they are left out, so that what needs no forces (M = ∂²L/∂q̇², the Legendre
            # map) works, and what does evaluate them says why it cannot (``call_forces``).
            if not takes_input(problem.forces, q, qdot, t, None):
                raise
    return jaxpr_size(jaxpr), bool(prims & {"sin", "cos"}), bool(prims & {"gather", "dynamic_slice"})
