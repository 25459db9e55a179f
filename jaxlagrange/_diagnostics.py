"""What a trajectory should conserve, found numerically, and how well it did.

Noether's theorem in the seed's notation: with ``d/dt ∂L/∂q̇ − ∂L/∂q = Q + λ^α ∂C_α/∂q``,

- the energy function ``h = q̇·∂L/∂q̇ − L`` obeys ``dh/dt = −∂L/∂t + q̇·Q + λ^α q̇·∂C_α/∂q``; on the motion
  ``q̇·∂C_α/∂q = −∂C_α/∂t``, so ``h`` is conserved when ``∂L/∂t = 0``, ``Q = 0`` and ``∂C/∂t = 0``;
- the momentum ``p_i = ∂L/∂q̇_i`` of a cyclic coordinate obeys ``ṗ_i = ∂L/∂q_i + Q_i + λ^α ∂C_α/∂q_i``, so it is
  conserved when all three vanish identically.

Velocity constraints ``D(q, q̇, t) = A(q, t) q̇ + a(q, t) = 0`` add the force ``λ^β ∂D_β/∂q̇``: its power
``λ·A q̇ = −λ·a`` vanishes when ``a = D(q, 0, t) = 0``, and it acts on ``q_i`` unless ``∂D/∂q̇_i = 0``.

"Identically" is tested at a few random states near the system's default state: autodiff of an expression that
does not involve ``t`` (or ``q_i``) gives zero to rounding.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._calls import call_forces
from ._dynamics import energy, momenta
from ._problem import make_problem

_PROBES = 5
_RTOL = 1e-9


class Conservation(NamedTuple):
    """energy: whether ``h`` is conserved; why_not: the reason when it is not; cyclic: indices of coordinates whose
    momenta are conserved."""

    energy: bool
    why_not: str
    cyclic: tuple[int, ...]


def _probe_states(q0, qdot0, seed: int = 0):
    rng = np.random.default_rng(seed)
    q0, v0 = np.asarray(q0, dtype=float), np.asarray(qdot0, dtype=float)
    q = q0 + 0.2 * (1.0 + np.abs(q0)) * rng.standard_normal((_PROBES, q0.size))
    v = v0 + 0.5 * (1.0 + np.abs(v0)) * rng.standard_normal((_PROBES, q0.size))
    t = rng.uniform(0.1, 2.0, _PROBES)
    return q, v, t


def conservation(L: Callable, q0, qdot0, *, constraints=None, forces=None, velocity_constraints=None) -> Conservation:
    """Which of energy and the cyclic momenta ``L`` conserves, tested at random states near ``(q0, q̇0)``."""
    problem = make_problem(L, constraints, forces, velocity_constraints)
    L, C, Q, D = problem.lagrangian, problem.constraints, problem.forces, problem.velocity_constraints
    dtype = jnp.result_type(jnp.asarray(q0), jnp.asarray(qdot0), float)
    q, v, t = (jnp.asarray(x, dtype) for x in _probe_states(q0, qdot0))
    n = q.shape[-1]

    def probe(q, v, t):
        Lq, Lv, Lt = jax.grad(L, argnums=(0, 1, 2))(q, v, t)
        out = {"L": L(q, v, t), "Lq": Lq, "Lv": Lv, "Lt": Lt}
        if Q is not None:
            out["Q"] = jnp.asarray(call_forces(Q, q, v, t), dtype)
        if C is not None:
            Cq, Ct = jax.jacfwd(C, argnums=(0, 1))(q, t)
            out.update(Cq=Cq, Ct=Ct, C=C(q, t))
        if D is not None:
            out.update(Dv=jax.jacfwd(D, argnums=1)(q, v, t), D0=D(q, jnp.zeros_like(v), t))
        return out

    r = jax.tree_util.tree_map(np.asarray, jax.jit(jax.vmap(probe))(q, v, t))
    finite = all(np.all(np.isfinite(x)) for x in r.values())
    if not finite:
        # The probes hit a singular point of the coordinates; claim nothing rather than something false.
        return Conservation(False, "could not be tested (non-finite values near the default state)", ())
    scale = 1.0 + np.max(np.abs(r["L"])) + np.max(np.abs(r["Lq"])) + np.max(np.abs(r["Lv"]))
    tol = _RTOL * scale

    why = []
    if np.max(np.abs(r["Lt"])) > tol:
        why.append("L depends on t")
    if "Q" in r and np.max(np.abs(r["Q"])) > tol:
        why.append("forces act")
    if "Ct" in r and np.max(np.abs(r["Ct"])) > _RTOL * (1.0 + np.max(np.abs(r["Cq"])) + np.max(np.abs(r["C"]))):
        why.append("constraints depend on t")
    if "D0" in r and np.max(np.abs(r["D0"])) > _RTOL * (1.0 + np.max(np.abs(r["Dv"]))):
        why.append("velocity constraints do work")

    free = np.max(np.abs(r["Lq"]), axis=0) <= tol
    if "Q" in r:
        free &= np.max(np.abs(r["Q"]), axis=0) <= tol
    if "Cq" in r:
        free &= np.max(np.abs(r["Cq"]), axis=(0, 1)) <= _RTOL * (1.0 + np.max(np.abs(r["Cq"])))
    if "Dv" in r:
        free &= np.max(np.abs(r["Dv"]), axis=(0, 1)) <= _RTOL * (1.0 + np.max(np.abs(r["Dv"])))
    return Conservation(not why, ", ".join(why), tuple(int(i) for i in np.flatnonzero(free[:n])))


def _over_states(f, q, v, t):
    """Apply ``f(q, v, t)`` to every saved state: ``q, v (..., S, n)``, ``t (S,)``."""
    g = jax.vmap(f, in_axes=(0, 0, 0))
    for _ in range(q.ndim - 2):
        g = jax.vmap(g, in_axes=(0, 0, None))
    return np.asarray(jax.jit(g)(q, v, t))


def energies(L: Callable, traj) -> np.ndarray:
    """``h(q, q̇, t)`` at every saved state, ``(..., S)``."""
    return _over_states(energy(L), jnp.asarray(traj.q), jnp.asarray(traj.qdot), jnp.asarray(traj.t))


def momenta_along(L: Callable, traj) -> np.ndarray:
    """``p = ∂L/∂q̇`` at every saved state, ``(..., S, n)``."""
    return _over_states(momenta(L), jnp.asarray(traj.q), jnp.asarray(traj.qdot), jnp.asarray(traj.t))


def constraint_values(C: Callable, traj) -> np.ndarray:
    """``C(q, t)`` at every saved state, ``(..., S, m)``."""
    return _over_states(lambda q, v, t: C(q, t), jnp.asarray(traj.q), jnp.asarray(traj.qdot), jnp.asarray(traj.t))


def relative_energy_error(E: np.ndarray) -> tuple[np.ndarray, bool]:
    """``(E − E0)/|E0|`` along the last axis, or ``E − E0`` when ``E0`` is (near) zero; and whether it is relative."""
    E0 = E[..., :1]
    if np.all(np.abs(E0) > 1e-12 * (1.0 + np.max(np.abs(E)))):
        return (E - E0) / np.abs(E0), True
    return E - E0, False


def point_positions(positions: Callable, traj) -> np.ndarray:
    """``positions(q, t)`` at every saved state, ``(..., S, k, d)``."""
    return _over_states(
        lambda q, v, t: jnp.asarray(positions(q, t)), jnp.asarray(traj.q), jnp.asarray(traj.qdot), jnp.asarray(traj.t)
    )
