"""The backend of a Lagrangian that carries its own Euler–Lagrange terms: a ``jl.multibody`` tree.

Such a Lagrangian (a ``multibody.Model``, a ``Coupled`` one) has the attribute ``euler_lagrange_terms``,
``(q, q̇, t) -> (M, f)`` of ``M q̈ = f`` without forces: ``M = ∂²L/∂q̇∂q̇`` by the composite-rigid-body algorithm and
``f = ∂L/∂q − (∂²L/∂q̇∂q) q̇`` by recursive Newton–Euler (the tree's own choice of unrolled or loops is
``_route.tree_backend``, made when the Model is built). They are the same terms as autodiff of ``L`` gives, at a
cost that grows with the tree rather than with ``L``'s program; ``L`` stays the definition (what the variational
integrator and the energy differentiate). A large tree also carries ``forward_dynamics``,
``(q, q̇, t, Q) -> q̈`` solving ``M q̈ = f + Q`` by the articulated-body algorithm (O(N) per state, no ``M``
formed): with it the unconstrained ``q̈`` takes that algorithm (``articulated``). A ``jl.System`` is looked
through to its ``lagrangian``.

Constrained motion and the projection use the terms with the dense solves (``dense``), except where the only
constraints are a tree's own unit quaternions, ``C_j = |quat_j|² − 1`` (a floating base), and ``L`` is the tree's
alone (``Model.quaternion_weights``). There ``quat_j`` is an eigenvector of ``M`` (eigenvalue ``k_j |quat_j|²``),
so with ``A_j = 2 quat_jᵀ`` and ``b_j = 2 |quaṫ_j|²`` the dense formulas close: ``M⁻¹Aᵀ`` is ``A`` scaled, the
Schur complement ``A M⁻¹ Aᵀ`` is ``diag(4/k_j)``, and

    q̈ = a₀ − Σ_j quat_j (quat_j·a₀ + |quaṫ_j|²) / |quat_j|²,    λ_j = −(k_j/2) (quat_j·a₀ + |quaṫ_j|²),

with ``a₀ = M⁻¹ f`` the unconstrained accelerations (the articulated-body algorithm where the tree has it): one
solve instead of three, and the constraints move only each quaternion's radial component. The projection's Newton
step becomes ``quat ← quat − quat (|quat|² − 1) / (2|quat|²)`` and its velocity step ``quaṫ ← quaṫ − quat
(quat·quaṫ)/|quat|²``, with no ``M`` at all (the same steps as the dense ones: ``M`` enters them only through
``M⁻¹Jᵀ``, which is radial). ``tests/test_multibody_tree.py`` checks both against the dense solves.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING, ClassVar

import jax.numpy as jnp

from .._calls import force
from .._system import System
from . import dense

if TYPE_CHECKING:
    from .._problem import Problem


def _own(L, attribute: str) -> Callable | None:
    while isinstance(L, System):
        L = L.lagrangian
    return getattr(L, attribute, None)


def structured_terms(L) -> Callable | None:
    """``L``'s own ``(q, q̇, t) -> (M, f)`` (the attribute ``euler_lagrange_terms``), else ``None``."""
    return _own(L, "euler_lagrange_terms")


def structured_dynamics(L) -> Callable | None:
    """``L``'s own ``(q, q̇, t, Q) -> q̈`` (the attribute ``forward_dynamics``), else ``None``."""
    return _own(L, "forward_dynamics")


@dataclasses.dataclass(frozen=True)
class Tree(dense.Solves):
    """The backend of a Lagrangian's own terms; ``articulated``: its unconstrained ``q̈`` by its own forward
    dynamics (module docstring)."""

    articulated: bool = False
    #: RK4's four stages as one loop body (``_route``'s table): set where the terms run loops over the links
    #: (``Model.evaluation == "loops"``, and the articulated-body ``q̈``), which gain nothing from being traced four
    #: times; the step's program is then a quarter the size
    stages_in_loop: bool = False
    # the route table's array column: the tree's terms take the place of autodiff there
    route: ClassVar[str] = "arrays"

    @property
    def name(self) -> str:
        return "articulated" if self.articulated else "tree"

    def mass(self, problem: Problem, q, qdot, t):
        return structured_terms(problem.lagrangian)(q, qdot, t)[0]

    def el_terms(self, problem: Problem, q, qdot, t):
        M, f = structured_terms(problem.lagrangian)(q, qdot, t)
        return M, f + force(problem, q, qdot, t)

    def accelerations(self, problem: Problem, q, qdot, t):
        if self.articulated:
            return structured_dynamics(problem.lagrangian)(q, qdot, t, force(problem, q, qdot, t))
        return super().accelerations(problem, q, qdot, t)

    def constrained_accelerations(self, problem: Problem, q, qdot, t):
        weights = _quaternion_weights(problem)
        if weights is None:
            return super().constrained_accelerations(problem, q, qdot, t)
        a = self.accelerations(problem, q, qdot, t)
        lam = []
        for k, w in zip(problem.constraints.unit_quaternions, weights):  # module docstring
            quat, rate = q[k : k + 4], qdot[k : k + 4]
            s = jnp.dot(quat, a[k : k + 4]) + jnp.dot(rate, rate)
            a = a.at[k : k + 4].add(-(s / jnp.dot(quat, quat)) * quat)
            lam.append(-0.5 * jnp.asarray(w, q.dtype) * s)
        return a, jnp.stack(lam)

    def project_state(self, problem: Problem, q, qdot, t, iters: int):
        if _quaternion_weights(problem) is None:
            return super().project_state(problem, q, qdot, t, iters)
        for k in problem.constraints.unit_quaternions:  # module docstring
            for _ in range(iters):
                quat = q[k : k + 4]
                q = q.at[k : k + 4].add(-(0.5 * (jnp.dot(quat, quat) - 1.0) / jnp.dot(quat, quat)) * quat)
            quat = q[k : k + 4]
            qdot = qdot.at[k : k + 4].add(-(jnp.dot(quat, qdot[k : k + 4]) / jnp.dot(quat, quat)) * quat)
        return q, qdot


def _quaternion_weights(problem: Problem) -> tuple | None:
    """The regularizing weights ``k_j`` where the closed forms of the module docstring hold, else ``None``."""
    if problem.velocity_constraints is not None:
        return None
    weights = _own(problem.lagrangian, "quaternion_weights")
    return None if weights is None else weights(problem.constraints)


TREE = Tree()
LOOPS = Tree(stages_in_loop=True)
ARTICULATED = Tree(articulated=True, stages_in_loop=True)


def of(L, articulated: bool = True) -> Tree | None:
    """The tree backend for ``L`` if it carries its own terms (``ARTICULATED`` when it also carries its forward
    dynamics and ``articulated`` is on; ``LOOPS`` when its terms run loops over the links, ``L.evaluation``), else
    ``None``."""
    if structured_terms(L) is None:
        return None
    if articulated and structured_dynamics(L) is not None:
        return ARTICULATED
    return LOOPS if _own(L, "evaluation") == "loops" else TREE
