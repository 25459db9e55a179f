"""The array backend: the Euler–Lagrange terms by autodiff of ``L`` on ``(n,)`` arrays.

``M = ∂²L/∂q̇∂q̇`` is ``jacfwd`` of ``p = ∂L/∂q̇`` in ``q̇`` alone, and ``f = ∂L/∂q − (∂p/∂q) q̇ − ∂p/∂t + Q`` takes
the Coriolis and explicit-time term as one ``jvp`` of ``p`` along ``(q̇, 1)`` in ``(q, t)``. (Pushing all ``n + 1``
tangents through one ``linearize`` in ``(q, q̇, t)`` costs more: ``n`` of them carry zero ``q``-tangents through
the whole linear map.) Trace and compile time grow slowly with ``n``, so this is the route for programs too large
for the scalar entries (``_route``). Solves on arrays (``_linalg.solve``); constraints by ``dense``.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, ClassVar

import jax
import jax.numpy as jnp

from .._calls import force
from . import dense

if TYPE_CHECKING:
    from .._problem import Problem


@dataclasses.dataclass(frozen=True)
class Arrays(dense.Solves):
    """The array backend (module docstring)."""

    name: ClassVar[str] = "arrays"
    route: ClassVar[str] = "arrays"
    # the stages fuse into one straight-line program (``_route``'s table)
    stages_in_loop: ClassVar[bool] = False

    def mass(self, problem: Problem, q, qdot, t):
        grad_v = jax.grad(problem.lagrangian, argnums=1)
        return jax.jacfwd(grad_v, argnums=1)(q, qdot, t)

    def el_terms(self, problem: Problem, q, qdot, t):
        L = problem.lagrangian
        grad_v = jax.grad(L, argnums=1)
        M = jax.jacfwd(grad_v, argnums=1)(q, qdot, t)
        M = 0.5 * (M + M.T)
        dp = jax.jvp(lambda q_, t_: grad_v(q_, qdot, t_), (q, t), (qdot, jnp.ones_like(t)))[1]
        f = jax.grad(L, argnums=0)(q, qdot, t) - dp + force(problem, q, qdot, t)
        return M, f


ARRAYS = Arrays()
