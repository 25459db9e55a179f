"""``jl.project``: move a state onto the constraint surface on request."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._constraints import constraint_tolerance, project_state
from ._problem import make_problem
from ._pytree import is_tracer


def project(
    L: Callable,
    constraints: Callable | None,
    q,
    qdot,
    t=0.0,
    *,
    iters: int = 8,
    velocity_constraints: Callable | None = None,
    solver: str = "cholesky",
):
    """Project ``(q, q̇)`` onto ``C(q, t) = 0`` and ``J q̇ + ∂C/∂t = 0``, correcting in the kinetic metric ``M``.

    Velocity constraints ``D(q, q̇, t) = 0`` (a System's own by default) are imposed on ``q̇`` too.
    Returns ``(q, qdot)`` of the same shapes; leading axes are a batch. ``iters`` Newton steps on the positions
    (quadratic convergence near the surface); the velocity projection is exact. On concrete inputs, a surface that
    the Newton steps do not reach (``|C| > 10⁴ ε`` after ``iters`` steps) raises ``ValueError``.
    """
    problem = make_problem(L, constraints, velocity_constraints=velocity_constraints, solver=solver)
    if not problem.constrained:
        raise ValueError("project needs constraints: pass constraints=C or a System that has them")
    q = jnp.asarray(q)
    if not jnp.issubdtype(q.dtype, jnp.floating):
        q = q.astype(jnp.result_type(float))
    qdot = jnp.asarray(qdot, dtype=q.dtype)
    if q.shape != qdot.shape:
        raise ValueError(f"q and qdot must have the same shape, got {q.shape} and {qdot.shape}")
    f = lambda a, b: project_state(problem, a, b, t, iters)  # noqa: E731
    for _ in range(q.ndim - 1):
        f = jax.vmap(f)
    q1, v1 = f(q, qdot)
    if problem.constraints is not None and not is_tracer(q1, t):
        C = problem.constraints
        g = lambda a: jnp.asarray(C(a, t), q.dtype)  # noqa: E731
        for _ in range(q.ndim - 1):
            g = jax.vmap(g)
        c = np.asarray(g(q1))
        off = np.max(np.abs(c), axis=-1) if c.size else np.zeros(q.shape[:-1])
        scale = np.maximum(1.0, np.max(np.abs(np.asarray(q1)), axis=-1))
        bad = ~(off <= constraint_tolerance(q.dtype) * scale)
        if np.any(bad):
            # NaN where the Newton steps left the domain of C: said so, without NumPy's all-NaN warning
            finite = off[np.isfinite(off)]
            size = f"max |C| = {finite.max():.3g}" if finite.size == off.size else "C is not finite (NaN or inf)"
            raise ValueError(
                f"project: the constraint surface was not reached from this state: {size} "
                f"after {iters} Newton steps (the surface may not exist near it, or be unreachable: check C, or "
                "start closer to C = 0, or raise iters)"
            )
    return q1, v1
