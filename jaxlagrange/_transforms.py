"""Building Lagrangians from others: point transformations and composed subsystems."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp

from ._system import System


def _unwrap(L):
    # A System's Lagrangian is what gets transformed; constraints and forces live in q-space and do not carry over.
    return L.lagrangian if isinstance(L, System) else L


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PointTransformed:
    """``L'(s, ṡ, t) = L(F(s, t), ∂F/∂s ṡ + ∂F/∂t, t)``."""

    lagrangian: Callable
    transform: Callable

    def __call__(self, s, sdot, t):
        t = jnp.asarray(t, dtype=jnp.result_type(s))
        q, qdot = jax.jvp(self.transform, (s, t), (sdot, jnp.ones_like(t)))
        return self.lagrangian(q, qdot, t)


def point_transform(L: Callable, F: Callable) -> PointTransformed:
    """The Lagrangian in new coordinates ``s`` with ``q = F(s, t)`` (a point transformation, possibly
    time-dependent): ``L'(s, ṡ, t) = L(F(s, t), ∂F/∂s ṡ + ∂F/∂t, t)``.

    The velocity is one ``jvp`` of ``F`` along ``(ṡ, 1)``. Both ``L`` and ``F`` may be pytrees; their array
    leaves stay data.
    """
    return PointTransformed(_unwrap(L), F)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Composite:
    """``L = Σ_k L_k(q_k, q̇_k, t) − V(q, q̇, t)`` over stacked coordinates ``q = (q_1, q_2, …)``."""

    parts: tuple
    coupling: Callable | None = None
    sizes: tuple = dataclasses.field(default=(), metadata={"static": True})

    def __call__(self, q, qdot, t):
        total = jnp.zeros((), jnp.result_type(q))
        start = 0
        for Lk, nk in zip(self.parts, self.sizes):
            total = total + Lk(q[start : start + nk], qdot[start : start + nk], t)
            start += nk
        if self.coupling is not None:
            total = total - self.coupling(q, qdot, t)
        return total


def compose(parts: Sequence[Callable], sizes: Sequence[int], coupling: Callable | None = None) -> Composite:
    """Compose subsystems: ``L = L₀ − V`` with ``L₀ = L₁ + L₂ + …`` (the seed's "Lagrangians for Systems").

    ``parts[k]`` is the Lagrangian of subsystem ``k`` on its own ``sizes[k]`` coordinates, which are stacked in
    order. ``coupling(q, qdot, t)`` is the interaction potential ``V`` on the full coordinates (``None`` for
    non-interacting parts). Example, the helium atom: two Coulomb electrons plus ``V = q²/|r₁ − r₂|``.
    """
    parts = tuple(_unwrap(p) for p in parts)
    sizes = tuple(int(s) for s in sizes)
    if len(parts) != len(sizes):
        raise ValueError(f"compose: got {len(parts)} parts but {len(sizes)} sizes")
    if any(s < 1 for s in sizes):
        raise ValueError(f"compose: every size must be >= 1, got {sizes}")
    return Composite(parts, coupling, sizes)
