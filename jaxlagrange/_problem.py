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
  ``simulate`` takes it from the route table (``_route.decide``, which also looks at the batch and the transform);
  elsewhere it is decided once per problem at trace time (``routed``), from the size of ``L``'s program.

and one choice of how the evaluation is compiled: ``staged`` (set by ``simulate`` from the route table)
makes every evaluation of ``q̈`` its own compiled unit (see ``_motion._staged``).

Inputs (``simulate(..., controls=U)``): the forces then take the input, ``Q(q, q̇, t, u)``. The input is a property
of a whole step, not of a stage, so it is bound into the problem for that step (``with_input``): the step sees an
ordinary ``Q(q, q̇, t)`` with ``u`` held, every stage of an RK4 step and every substep of a variational step reads
the same ``u`` by construction, and neither the integrators nor the two evaluation routes need to know about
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
import jax.numpy as jnp

from ._pytree import partition
from ._route import entries_fit, fits_entries_size
from ._system import System

SOLVERS = ("cholesky", "lu", "pinv")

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
        size, trig, _ = program_facts(self, q, qdot, t)
        route = "entries" if entries_fit(q.shape[-1], size) else "arrays"
        return dataclasses.replace(self, route=route, fast_math=self.fast_math and route == "entries" and trig)

    def replace(self, **changes) -> Problem:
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


# What a trial trace found out about a program's structure (program_facts, _takes_input), by the key the compiled
# programs are cached under: a trace of L costs 5–15 ms, most of an eager simulate call on a small system, and the
# answer is the same for every call with the same structure. Bounded: cleared when full.
_FACTS: dict = {}
_FACTS_MAX = 1024


def structure_key(tree, *arrays):
    """A hashable key for ``tree`` and the shapes and dtypes of ``arrays``: ``tree``'s static part (its treedef,
    functions and ints, as ``_pytree.partition`` gives it: what the jit caches key on) with its data leaves'
    shapes and dtypes. Two trees with the same key trace to the same program: a closure over a different Python
    value is a different function object, hence a different key. ``None`` where something static is unhashable."""
    data, static = partition(tree)
    avals = tuple(None if x is None else (jnp.shape(x), jnp.result_type(x)) for x in data)
    key = (static, avals, tuple(None if a is None else (jnp.shape(a), jnp.result_type(a)) for a in arrays))
    try:
        hash(key)
    except TypeError:
        return None
    return key


def remembered(kind: str, key, compute):
    """``compute()``, remembered under ``(kind, key)`` (``key`` from ``structure_key``; ``None``: not remembered)."""
    if key is None:
        return compute()
    key = (kind, key)
    if key not in _FACTS:
        if len(_FACTS) >= _FACTS_MAX:
            _FACTS.clear()
        _FACTS[key] = compute()
    return _FACTS[key]


def _traces(f, *args) -> bool:
    """Whether ``f`` accepts these arguments: a ``TypeError`` is a call with the wrong arguments; any other error
    comes from inside ``f`` (a placeholder input of the wrong size, say), after the call itself was accepted."""
    try:
        jax.eval_shape(f, *args)
    except TypeError:
        return False
    except Exception:  # noqa: BLE001 (see the docstring: the signature matched)
        return True
    return True


def forces_take_input(problem: Problem, q, qdot, t, u) -> bool | None:
    """Whether the problem's forces take the input: ``True`` for ``Q(q, q̇, t, u)``, ``False`` for ``Q(q, q̇, t)``
    (``None`` without forces), decided by a trial trace (``jax.eval_shape``, nothing runs) with the shapes of one
    state and one input row ``u`` (``(k,)``; ``None``: a placeholder ``(1,)``). The signature the caller asks for is
    tried first, so forces that accept both (``u=None`` as a default) count as what is asked. When neither traces,
    the answer is the signature asked for: the caller's structure check then reports the forces' own error."""
    return None if problem.forces is None else _takes_input(problem.forces, q, qdot, t, u)


def _takes_input(Q: Callable, q, qdot, t, u) -> bool:
    return remembered("takes_input", structure_key(Q, q, qdot, u), lambda: _trial_signature(Q, q, qdot, t, u))


def _trial_signature(Q: Callable, q, qdot, t, u) -> bool:
    shape = lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x))  # noqa: E731
    q, qdot = shape(q), shape(qdot)
    t = jax.ShapeDtypeStruct((), q.dtype)
    u_like = jax.ShapeDtypeStruct((1,), q.dtype) if u is None else shape(u)
    want = u is not None
    tries = ((q, qdot, t, u_like), (q, qdot, t)) if want else ((q, qdot, t), (q, qdot, t, u_like))
    if _traces(Q, *tries[0]):
        return want
    if _traces(Q, *tries[1]):
        return not want
    return want


def call_forces(Q: Callable, q, qdot, t):
    """``Q(q, q̇, t)``: the one way the package evaluates forces without an input. Forces that take one,
    ``Q(q, q̇, t, u)``, fail there with a raw ``TypeError`` (a missing ``u``): they get a ``ValueError`` that says
    what to do instead. Only that error path traces anything (``_takes_input``): where the forces work it costs
    nothing."""
    try:
        return Q(q, qdot, t)
    except TypeError:
        if not _takes_input(Q, q, qdot, t, None):
            raise
    raise ValueError(
        "the forces take an input u, Q(q, qdot, t, u) (a robot after with_actuators(), say), and this call has none "
        "to give them: hold one with forces=lambda q, qdot, t: Q(q, qdot, t, u) (System.replace(forces=...)), or "
        "simulate with controls=U"
    )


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


def structured_terms(L: Callable) -> Callable | None:
    """The Lagrangian's own evaluation of its Euler–Lagrange terms, ``(q, q̇, t) -> (M, f)`` of ``M q̈ = f``
    without forces, when it carries one (the attribute ``euler_lagrange_terms``: a ``jl.multibody`` tree's
    Newton–Euler pass), else ``None``. A System is looked through to its ``lagrangian``. The engine then uses these
    terms on the array route in place of autodiff of ``L``; ``L`` stays the definition (and what the variational
    integrator and the energy differentiate)."""
    while isinstance(L, System):
        L = L.lagrangian
    return getattr(L, "euler_lagrange_terms", None)


def structured_dynamics(L: Callable) -> Callable | None:
    """The Lagrangian's own forward dynamics, ``(q, q̇, t, Q) -> q̈`` solving ``M q̈ = f + Q``, when it carries one
    (the attribute ``forward_dynamics``: a large ``jl.multibody`` tree's articulated-body algorithm), else
    ``None``; a System is looked through. Used for unconstrained motion on the array route."""
    while isinstance(L, System):
        L = L.lagrangian
    return getattr(L, "forward_dynamics", None)


def program_facts(problem: Problem, q, qdot, t) -> tuple[int | None, bool, bool]:
    """``(size, trig, lookup)``: the scalar operations of ``L``'s program at states shaped like ``q`` (``None``
    when ``n`` is too large for the entry route, untraced), whether ``L`` or the forces call ``sin`` or ``cos``,
    and whether they index an array by a traced value (``gather``, ``dynamic_slice``); what ``_route`` decides
    from. A Lagrangian with its own terms (``structured_terms``) is not traced: it takes the array route."""
    if not fits_entries_size(q.shape[-1]) or structured_terms(problem.lagrangian) is not None:
        return None, False, False  # the array route (own terms: nothing for the entry route to fuse)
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
            if not _takes_input(problem.forces, q, qdot, t, None):
                raise
    return jaxpr_size(jaxpr), bool(prims & {"sin", "cos"}), bool(prims & {"gather", "dynamic_slice"})
