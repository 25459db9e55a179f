"""``jl.state_space``: the first-order linear model ``ẋ = A x + B u`` of a system with inputs.

About a reference state ``(q₀, q̇₀)`` and input ``u₀``, ``jl.linearize`` gives ``M δq̈ + C δq̇ + K δq = 0`` with the
forces held at ``u₀``, and the input enters the Euler–Lagrange equations ``d/dt ∂L/∂q̇ − ∂L/∂q = Q(q, q̇, t, u)``
through ``∂Q/∂u``. With ``x = (δq, δq̇)`` and ``δu = u − u₀``:

    ``A = [[0, I], [−M⁻¹K, −M⁻¹C]]``,  ``B = [[0], [M⁻¹ ∂Q/∂u]]``,

every matrix by autodiff at the reference, so ``(A, B)`` are the exact Jacobians of ``(q̇, q̈(q, q̇, t, u))``.
With holonomic constraints the same holds in the coordinates ``δs`` of the constraint surface's tangent space
(``δq = T δs``, ``T = Linearization.basis``): ``M, C, K`` are ``linearize``'s reduced matrices, ``∂Q/∂u`` becomes
``Tᵀ ∂Q/∂u`` (the multipliers' variation ``Jᵀ δλ`` drops out, ``Tᵀ Jᵀ = 0``), and ``x = (δs, δṡ)``.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._analysis import _linearization, _real, _state
from ._checks import check_input_width
from ._problem import HeldInput, forces_take_input, make_problem
from ._pytree import combine, is_tracer, partition

__all__ = ["state_space"]


def state_space(system: Callable, q_eq, qdot_eq=None, u_eq=None, t=0.0) -> tuple[jax.Array, jax.Array]:
    """``(A, B)`` of ``ẋ = A x + B u`` linearized about ``(q_eq, qdot_eq, u_eq)`` at ``t``, with ``x = (q, q̇)``.

    Args:
      system: a ``jl.System`` (or a Lagrangian ``L(q, qdot, t)``, then without forces) whose forces may take the
        input, ``Q(q, qdot, t, u) -> (n,)``.
      q_eq, qdot_eq: ``(n,)``, the reference state (``qdot_eq`` default zeros).
      u_eq: ``(k,)``, the reference input, needed when the forces take one (it sets ``k``); ``None`` for a system
        without inputs (``B`` then has no columns).
      t: the time of the reference.

    Returns:
      A: ``(2d, 2d)``, the exact Jacobian of ``ẋ = (q̇, q̈(q, q̇, t, u))`` in ``x`` at the reference (by autodiff,
          through ``jl.linearize``), ``d = n`` without constraints. With holonomic constraints ``d = n − m`` and
          ``x = (δs, δṡ)`` are the coordinates of the tangent space of ``jl.linearize``, ``δq = basis @ δs`` with
          ``basis = jl.linearize(...).basis`` (``(n, n − m)``, orthonormal); the reference must then be at rest on
          the surface.
      B: ``(2d, k)``, the Jacobian of the same ``ẋ`` in the input ``u``, ``k`` its width.

    For the cart-pole at the top, ``A`` and ``B`` are the textbook model for LQR
    (``scipy.linalg.solve_continuous_are(A, B, Q, R)``).
    """
    problem = make_problem(system)
    q, qdot = _state("state_space", q_eq, qdot_eq)
    u = None if u_eq is None else jnp.atleast_1d(_real("state_space", "u_eq", u_eq).astype(q.dtype))
    if u is not None and u.ndim != 1:
        raise ValueError(f"state_space: u_eq must have shape (k,), got {u.shape}")
    if u is not None and not is_tracer(u) and not np.all(np.isfinite(np.asarray(u))):
        raise ValueError(f"state_space: u_eq must be finite, got {np.asarray(u)}")
    # asked with an input row (a placeholder without u_eq): forces that accept an input, optionally too, take it
    takes = forces_take_input(problem, q, qdot, t, jnp.zeros(1, q.dtype) if u is None else u)
    if takes and u is None:
        raise ValueError(
            "state_space: the forces take an input (Q(q, qdot, t, u)); pass u_eq, the (k,) input to linearize "
            "about (zeros for an unforced equilibrium)"
        )
    if u is not None and not takes:
        raise ValueError(
            "state_space: u_eq was given, but the system has no forces that take an input Q(q, qdot, t, u)"
            if takes is None
            else "state_space: u_eq was given, but the forces take no input: they accept Q(q, qdot, t) only"
        )
    Q = problem.forces
    if takes:
        check_input_width(Q, q, qdot, jnp.asarray(t, q.dtype), u, name="u_eq")
    held = HeldInput(Q, u) if takes else Q
    lin, qddot = _linearization("state_space", problem.lagrangian, q, qdot, t, problem.constraints, held, drift=True)
    if not is_tracer(qdot, qddot):
        _warn_if_drifting(np.asarray(qdot), np.asarray(qddot), q.dtype)
    data, static = partition(Q if takes else None)
    return _assemble(data, lin.M, lin.C, lin.K, lin.basis, q, qdot, jnp.asarray(t, q.dtype), u, static=static)


@functools.partial(jax.jit, static_argnames=("static",))
def _assemble(data, M, Cv, K, T, q, qdot, t, u, *, static):
    Q = combine(data, static)
    d = M.shape[0]
    if Q is None:
        Qu = jnp.zeros((q.shape[0], 0), q.dtype)
    else:
        Qu = jax.jacfwd(lambda w: jnp.asarray(Q(q, qdot, t, w), dtype=q.dtype))(u)  # ∂Q/∂u, (n, k)
    # one solve for the three blocks M⁻¹ [K, C, Tᵀ ∂Q/∂u]
    MinvK, MinvC, MinvB = jnp.split(jnp.linalg.solve(M, jnp.concatenate([K, Cv, T.T @ Qu], axis=1)), [d, 2 * d], 1)
    zero, eye = jnp.zeros((d, d), q.dtype), jnp.eye(d, dtype=q.dtype)
    A = jnp.block([[zero, eye], [-MinvK, -MinvC]])
    B = jnp.concatenate([jnp.zeros((d, Qu.shape[1]), q.dtype), MinvB])
    return A, B


def _warn_if_drifting(qdot, qddot, dtype) -> None:
    """Warn where the reference is not an equilibrium: ``(A, B)`` describe ``δẋ = A δx + B δu`` about the motion
    through it, and the drift ``ẋ₀ = (q̇₀, q̈₀)`` itself is not in ``A x + B u``."""
    tol = float(np.sqrt(jnp.finfo(dtype).eps))  # an equilibrium from jl.equilibria is one to far better than this
    drift = max(float(np.max(np.abs(qdot), initial=0.0)), float(np.max(np.abs(qddot), initial=0.0)))
    if not drift <= tol:  # NaN too
        warnings.warn(
            f"state_space: the reference is not an equilibrium (max |(q̇₀, q̈₀)| = {drift:.3g}): ẋ ≈ ẋ₀ + A δx + B δu, "
            "and A, B leave the drift ẋ₀ out; use jl.equilibria (with the forces held at u_eq) for a rest point",
            stacklevel=3,
        )
