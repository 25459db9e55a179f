"""The interface every backend answers: the Euler–Lagrange terms, the unconstrained and constrained ``q̈``, and
the mass-weighted projection onto the constraints.

Each method takes ``(problem, q, qdot, t)`` with the problem already routed to this backend and ``t`` a scalar of
the state's dtype (``_calls.as_time``): the dispatchers in ``_dynamics`` and ``_constraints`` do both, once.
A backend holds no data: it is a static, hashable value (a frozen dataclass), part of ``Problem``'s static
metadata, so it keys the jit caches and adds nothing to what is traced.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    import jax

    from .._problem import Problem


class Backend(Protocol):
    """How one representation evaluates ``M q̈ = f`` (seed notation, see the package docstring).

    ``name`` is the backend's own name; ``route`` the route table's column it serves (``"entries"`` or
    ``"arrays"``: what ``Problem.route`` reports and what ``simulate``'s forced ``route`` names);
    ``stages_in_loop``: whether a multi-stage step (RK4) evaluates its stages as one loop body rather than tracing
    ``q̈`` once per stage (``_route``'s table)."""

    name: str
    route: str
    stages_in_loop: bool

    def mass(self, problem: Problem, q, qdot, t) -> jax.Array:
        """``M = ∂²L/∂q̇∂q̇``, ``(n, n)``."""
        ...

    def el_terms(self, problem: Problem, q, qdot, t) -> tuple[jax.Array, jax.Array]:
        """``(M, f)`` of the Euler–Lagrange equations ``M q̈ = f``, forces ``Q`` included in ``f``."""
        ...

    def accelerations(self, problem: Problem, q, qdot, t):
        """``q̈ = M⁻¹ f`` of the unconstrained problem, in ``q``'s form (an ``(n,)`` array or a tuple of ``n``
        scalars)."""
        ...

    def constrained_accelerations(self, problem: Problem, q, qdot, t):
        """``(q̈, λ)`` solving ``M q̈ = f + Aᵀλ``, ``A q̈ + b = 0`` (``_constraints`` for ``A`` and ``b``)."""
        ...

    def project_state(self, problem: Problem, q, qdot, t, iters: int):
        """``(q, q̇)`` projected onto ``C = 0`` (``iters`` Newton steps in the metric ``M``) and onto the
        velocity-level constraints ``A q̇ + … = 0`` (exactly)."""
        ...
