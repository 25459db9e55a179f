"""Interop with diffrax: the equations of motion as a first-order vector field.

diffrax brings what a fixed-step engine does not have: adaptive step control (``PIDController``), dense output and
events. ``jl.vector_field(L)`` hands it ``f(t, y, args)`` with ``y = (q, q̇)`` and ``f = (q̇, q̈)``, ``q̈`` from
``jl.accelerations`` (constrained where constraints are given). diffrax is never imported here: the vector field is
a plain callable, so it also suits any solver that takes ``f(t, y, args)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp

from ._motion import accelerations
from ._project import project


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class VectorField:
    """``f(t, y, args) = (q̇, q̈(q, q̇, t))`` for ``y = (q, q̇)``, each ``(n,)``; ``args`` is not used (put
    parameters in ``L``: this object is a pytree, so the array leaves of a pytree ``L`` stay data under
    ``equinox.filter_jit``, as diffrax traces them).

    ``project(t, y)`` moves states back onto the constraint surface (``jl.project``), for use after a solve:
    diffrax integrates the index-reduced equations ``C̈ = 0``, whose drift off ``C = 0`` grows with time.
    """

    lagrangian: Callable
    constraints: Callable | None = None
    forces: Callable | None = None
    velocity_constraints: Callable | None = None

    def __call__(self, t, y, args=None):
        if not (isinstance(y, (tuple, list)) and len(y) == 2):
            raise ValueError(
                f"vector_field: y must be the pair (q, qdot) of arrays of shape (n,), got {type(y).__name__}"
                + (f" of length {len(y)}" if isinstance(y, (tuple, list)) else f" of shape {jnp.shape(y)}")
            )
        q, qdot = y
        a = accelerations(
            self.lagrangian, self.constraints, self.forces, velocity_constraints=self.velocity_constraints
        )
        return qdot, a(q, qdot, t)

    def project(self, t, y, *, iters: int = 8):
        """``(q, q̇)`` projected onto ``C(q, t) = 0`` and ``J q̇ + ∂C/∂t = 0`` in the kinetic metric.

        ``y = (q, q̇)`` with shapes ``(..., n)``; ``t`` a scalar or an array of the leading shape of ``q`` (as
        ``sol.ts`` and ``sol.ys`` of a ``diffrax.SaveAt(ts=...)``).
        """
        q, qdot = (jnp.asarray(x) for x in y)
        t = jnp.asarray(t, dtype=q.dtype)
        if t.shape != q.shape[: t.ndim]:
            raise ValueError(f"project: t of shape {t.shape} does not match the leading axes of q {q.shape}")
        f = lambda t_, q_, v_: project(self.lagrangian, self.constraints, q_, v_, t_, iters=iters)  # noqa: E731
        for _ in range(t.ndim):
            f = jax.vmap(f)
        return f(t, q, qdot)


def vector_field(
    L: Callable,
    *,
    constraints: Callable | None = None,
    forces: Callable | None = None,
    velocity_constraints: Callable | None = None,
) -> VectorField:
    """The Euler–Lagrange equations as ``f(t, y, args) -> (q̇, q̈)`` with ``y = (q, q̇)``, for ``diffrax.ODETerm``.

    ``q̈ = jl.accelerations(L, constraints, forces, velocity_constraints=D)(q, q̇, t)``; a System's own
    constraints, forces and velocity constraints are the defaults. With constraints, project the solution
    afterwards with ``f.project(sol.ts, sol.ys)``.

        term = diffrax.ODETerm(jl.vector_field(L))
        sol = diffrax.diffeqsolve(term, diffrax.Tsit5(), t0, t1, dt0, (q0, qdot0),
                                  stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-10))
    """
    return VectorField(L, constraints, forces, velocity_constraints)
