"""The equations of motion of a problem: ``q̈`` and, when constrained, the multipliers ``λ``.

``solve`` is the one place where the constrained and unconstrained cases part: the integrators, the public
``accelerations``/``multipliers``/``constraint_forces`` and the analysis tools all call it.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._checks import check_state
from ._constraints import constrained_accelerations, stacked_terms
from ._dynamics import el_accelerations, state_pair
from ._problem import Problem, make_problem
from ._pytree import is_tracer


def solve(problem: Problem, q, qdot, t):
    """``(q̈, λ)``: the accelerations and the multipliers (``None`` without constraints)."""
    if problem.staged:
        return _staged(problem, q, qdot, t)
    if not problem.constrained:
        return el_accelerations(problem, q, qdot, t), None
    return constrained_accelerations(problem, q, qdot, t)


def _staged(problem: Problem, q, qdot, t):
    """``solve`` as its own compiled unit: the body of a ``lax.cond`` on ``t`` being finite (NaN otherwise, which
    the caller flags as a failed step).

    Why: on the entry route one step of a batch is one large elementwise program, and XLA:CPU's loop fusion
    duplicates shared producers into each consumer fusion, so that every output of an RK4 step recomputed the
    earlier stages (the double pendulum's step evaluated 55 ``sincos`` instead of 12). A conditional's outputs are
    materialized, so each evaluation of ``q̈`` is computed once; measured on the double pendulum, batch 8192: 1.6×
    the steps per second. (``lax.optimization_barrier`` does not do this: XLA:CPU removes it before fusion.) The
    predicate is a runtime value, so that XLA keeps the conditional; under ``vmap`` ``t`` is the same for the whole
    batch and the conditional stays one.
    """
    inner = problem.replace(staged=False)

    def run():
        return solve(inner, q, qdot, t)

    def refuse():
        return jax.tree_util.tree_map(lambda s: jnp.full(s.shape, jnp.nan, s.dtype), jax.eval_shape(run))

    return jax.lax.cond(jnp.isfinite(t), run, refuse)


def _refuse_nan(name: str, problem: Problem, out, q, qdot, t):
    """On concrete inputs, refuse what ``simulate`` refuses, with the same message (a mass matrix the solver cannot
    take, dependent constraints), and never return NaN from finite inputs. Under a transformation the values are
    unknown and this is skipped."""
    if is_tracer(out, q, qdot, t):
        return out
    q, qdot = jnp.asarray(q), jnp.asarray(qdot, dtype=jnp.result_type(q))
    if q.ndim != 1 or not (np.all(np.isfinite(q)) and np.all(np.isfinite(qdot)) and np.isfinite(t)):
        return out
    try:
        check_state(problem, q[None], qdot[None], jnp.asarray(t, q.dtype), surface=False)
    except ValueError as e:
        raise ValueError(f"{name}: {e}".replace("at the initial state", "at this state")) from None
    if not np.all(np.isfinite(np.asarray(out))):
        raise ValueError(f"{name}: the result is not finite at this state (L or its derivatives are not finite)")
    return out


def accelerations(
    L: Callable,
    constraints: Callable | None = None,
    forces: Callable | None = None,
    *,
    velocity_constraints: Callable | None = None,
    solver: str = "cholesky",
) -> Callable:
    """``q̈(q, q̇, t)`` from the Euler–Lagrange equations, shape ``(n,)``.

    Unconstrained: ``q̈ = M⁻¹ (∂L/∂q − (∂²L/∂q̇∂q) q̇ − ∂²L/∂q̇∂t + Q)``. With ``constraints`` (or
    ``velocity_constraints``) the multiplier equations are solved too (see ``jl.multipliers``). ``solver``:
    ``"cholesky"`` (default, symmetric positive definite ``M``), ``"lu"`` (any invertible ``M``), ``"pinv"``
    (least squares ``M⁺``, as in Lagrangian Neural Networks; it takes a singular ``M``). On concrete inputs a
    failed solve raises ``ValueError`` instead of returning NaN. Under ``jax.jit``, ``vmap`` or ``grad`` the values
    are not known when the function is traced, so nothing can be raised: there a mass matrix the solver cannot take
    gives NaN or inf entries, as the solve does. What holds under tracing is a flag, not a raise:
    ``jl.simulate``'s ``Trajectory.ok`` is computed inside the compiled loop (check ``jnp.isfinite`` of the result
    yourself in a jitted function of your own).
    """
    problem = make_problem(L, constraints, forces, velocity_constraints, solver)

    def a(q, qdot, t):
        q, qdot = state_pair("accelerations", q, qdot)
        return _refuse_nan("accelerations", problem, solve(problem, q, qdot, t)[0], q, qdot, t)

    return a


def multipliers(
    L: Callable,
    constraints: Callable | None = None,
    forces: Callable | None = None,
    *,
    velocity_constraints: Callable | None = None,
    solver: str = "cholesky",
) -> Callable:
    """``λ(q, q̇, t)``, shape ``(m,)``: the Lagrange multipliers of ``L̃ = L + λ^α C_α``.

    For the plane pendulum in Cartesian coordinates, ``λ = −(m / 2l²)(ẋ² + ẏ² − g y)``. With velocity
    constraints, their multipliers follow the holonomic ones (shape ``(m + k,)``).
    """
    problem = make_problem(L, constraints, forces, velocity_constraints, solver)
    if not problem.constrained:
        raise ValueError("multipliers needs constraints: pass constraints=C or a System that has them")

    def lam(q, qdot, t):
        q, qdot = state_pair("multipliers", q, qdot)
        return _refuse_nan("multipliers", problem, solve(problem, q, qdot, t)[1], q, qdot, t)

    return lam


def constraint_forces(
    L: Callable,
    constraints: Callable | None = None,
    forces: Callable | None = None,
    *,
    velocity_constraints: Callable | None = None,
    solver: str = "cholesky",
) -> Callable:
    """``F(q, q̇, t) = λ^α ∂C_α/∂q``, shape ``(n,)``: the generalized force that holds the motion on ``C = 0``
    (plus ``λ^β ∂D_β/∂q̇`` for velocity constraints ``D``)."""
    problem = make_problem(L, constraints, forces, velocity_constraints, solver)
    if not problem.constrained:
        raise ValueError("constraint_forces needs constraints: pass constraints=C or a System that has them")

    def F(q, qdot, t):
        q, qdot = state_pair("constraint_forces", q, qdot)
        A = stacked_terms(problem, q, qdot, t)[0]
        out = A.T @ solve(problem, q, qdot, t)[1]
        return _refuse_nan("constraint_forces", problem, out, q, qdot, t)

    return F
