"""Damped Newton iteration for the analysis tools (inverse Legendre transform, equilibria).

``x ← x + α δ`` with the Newton direction ``δ = direction(x, r)`` for the residual ``r = F(x)``, and ``α`` halved
until ``‖F‖`` is finite and decreases (Armijo on ``½‖F‖²``, for which a Newton direction is always a descent
direction). The backtracking is what makes the relativistic particle's Legendre transform converge from ``q̇ = 0``:
a full first step can land outside ``|q̇| < c``, where ``L`` is not defined.

The loop is a ``lax.while_loop``, which reverse mode cannot differentiate. So the loop runs on stopped gradients
and the caller finishes with ``polish``: full Newton steps from the stopped solution, differentiated normally.
One such step gives the implicit-function derivative ``dx = −(∂F/∂x)⁻¹ ∂F/∂θ`` exactly (the derivative of a
Newton map in ``x`` vanishes at its fixed point); two give the exact second derivatives too.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
from jax import lax

_HALVINGS = 30


def default_tol(dtype) -> float:
    """The step tolerance: ``√eps`` of the dtype. Newton converges quadratically, so the polishing steps that
    follow bring the result to rounding."""
    return float(jnp.finfo(dtype).eps) ** 0.5


def _norm(r):
    return jnp.max(jnp.abs(r))


def newton(F: Callable, direction: Callable, x0, *, tol: float, max_steps: int):
    """Damped Newton on ``F(x) = 0`` from ``x0`` (one problem, no batch axes).

    Returns ``(x, converged, steps)``: converged where the last full Newton step was below ``tol (1 + ‖x‖∞)``
    and ``x`` is finite. No gradient flows through ``x`` (see ``polish``).
    """
    # Stopped inside the loop, not only after it: parameters that F closes over (a traced mass, a closure's
    # variable under jax.grad) would otherwise give the loop carry a tangent, which reverse mode cannot transpose.
    F_, direction_ = F, direction
    F = lambda x: lax.stop_gradient(F_(x))  # noqa: E731
    direction = lambda x, r: lax.stop_gradient(direction_(x, r))  # noqa: E731
    x0 = lax.stop_gradient(x0)

    def line_search(x, r, delta):
        """``(α, F(x + α δ))`` for the first ``α = 1, ½, ¼, …`` at which ``‖F‖`` is finite and decreases. One
        loop with one evaluation of ``F`` in it (``F`` is traced once here: its trace is most of the compile time)."""
        r_norm = _norm(r)

        def cond(c):
            _, _, k, ok = c
            return (~ok) & (k < _HALVINGS)

        def body(c):
            alpha, _, k, _ = c
            alpha = 0.5 * alpha
            r_try = F(x + alpha * delta)
            rn = _norm(r_try)
            return alpha, r_try, k + 1, jnp.isfinite(rn) & (rn <= (1.0 - 1e-4 * alpha) * r_norm)

        alpha, r_new, _, _ = lax.while_loop(cond, body, (jnp.full((), 2.0, x.dtype), r, 0, jnp.zeros((), bool)))
        return alpha, r_new

    def cond(c):
        _, _, k, done = c
        return (~done) & (k < max_steps)

    def body(c):
        x, r, k, _ = c
        delta = direction(x, r)
        alpha, r_new = line_search(x, r, delta)
        # a residual that is already zero needs no step (the line search could not decrease it)
        zero = _norm(r) == 0
        x_new = jnp.where(zero, x, x + alpha * delta)
        # judged on the full Newton step, which is small only near a root (at a spurious minimum of ‖F‖ with a
        # singular Jacobian it is large, even where the line search leaves x in place)
        done = (_norm(delta) <= tol * (1.0 + _norm(x_new))) | zero
        return x_new, jnp.where(zero, r, r_new), k + 1, done & jnp.all(jnp.isfinite(x_new))

    x, _, steps, converged = lax.while_loop(cond, body, (x0, F(x0), 0, jnp.zeros((), bool)))
    return x, converged, steps


def polish(F: Callable, direction: Callable, x, steps: int = 2):
    """``steps`` full Newton steps from ``x`` (whose gradient is stopped), differentiated normally (see the module
    docstring): the result carries exact first (one step) or second (two steps) derivatives."""
    x = lax.stop_gradient(x)
    for _ in range(steps):
        x = x + direction(x, F(x))
    return x
