"""Conserved quantities: the energy function (in ``_dynamics``), Noether charges and cyclic coordinates."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._dynamics import _t, momenta
from ._system import resolve


def noether_charge(L: Callable, generator: Callable) -> Callable:
    """The Noether charge ``J(q, q̇, t) = ∂L/∂q̇ · δq`` of a symmetry with generator ``δq = generator(q, t)``.

    If the point transformations ``q → q + ε δq(q, t)`` leave ``L`` invariant, ``J`` is conserved along the motion.
    Examples: ``δq = e_i`` for a cyclic coordinate ``q^i`` gives its momentum ``p_i``; ``δr = ẑ × r`` for a
    rotation about ``z`` gives the angular momentum ``L_z``.
    """
    L, _, _ = resolve(L)
    p = momenta(L)

    def J(q, qdot, t):
        return jnp.dot(p(q, qdot, t), generator(q, _t(t, q)))

    return J


def cyclic_coordinates(L: Callable, q, qdot, t=0.0, *, samples: int = 8, scale: float = 0.5, seed: int = 0, rtol=1e-10):
    """Indices ``i`` of the coordinates that do not appear in ``L`` (``∂L/∂q^i = 0``), whose momenta ``p_i`` are
    then conserved (absent forces and constraints that involve them).

    Decided numerically on concrete inputs: ``∂L/∂q^i`` must vanish, relative to the size of ``∂L/∂q``, at
    ``samples`` random states spread by ``scale`` around ``(q, q̇)``.
    """
    L, _, _ = resolve(L)
    q = np.asarray(q, dtype=float)
    qdot = np.asarray(qdot, dtype=float)
    rng = np.random.default_rng(seed)
    qs = q + scale * rng.standard_normal((samples, q.size))
    vs = qdot + scale * rng.standard_normal((samples, q.size))
    Lq = np.abs(np.asarray(jax.vmap(jax.grad(L, argnums=0), (0, 0, None))(jnp.asarray(qs), jnp.asarray(vs), t)))
    Lv = np.abs(np.asarray(jax.vmap(jax.grad(L, argnums=1), (0, 0, None))(jnp.asarray(qs), jnp.asarray(vs), t)))
    size = max(Lq.max(), Lv.max(), np.finfo(Lq.dtype).tiny)
    return tuple(int(i) for i in np.flatnonzero(np.all(Lq <= rtol * size, axis=0)))
