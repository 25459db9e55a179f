"""``jl.periodic_orbit``: a fixed point of a return map, and its stability.

A periodic orbit of a hybrid system (a walker's gait, a wheel's roll) is a fixed point ``x* = P(x*)`` of its
return map: one event-terminated stride, ``simulate(..., events=[jl.Event(..., terminal=True)])`` from just after
an impact to just after the next. Newton's method on ``F(x) = P(x) − x`` with the Jacobian ``DP`` by forward-mode
autodiff (``jax.jacfwd``, exact through the event times: ``_events.locate``),

    ``x ← x − (DP(x) − I)⁻¹ (P(x) − x)``,

converges quadratically; the eigenvalues of ``DP(x*)`` (the Floquet multipliers) say whether the orbit is stable
(all ``|λ| < 1``). A state constrained to a surface by the map (the post-impact states of a walker lie on its
guard, and shifting a state along the flow changes nothing at the next impact) gives zero multipliers.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["PeriodicOrbit", "periodic_orbit"]


class PeriodicOrbit(NamedTuple):
    """The result of ``jl.periodic_orbit``.

    Attributes:
      x: ``(d,)``, the fixed point ``x* = P(x*)``.
      multipliers: ``(d,)`` complex, the eigenvalues of ``DP(x*)``, largest modulus first.
      jacobian: ``(d, d)``, ``DP(x*)``.
      residual: ``|P(x*) − x*|``, the max norm.
      iterations: the Newton steps taken.
      converged: whether the residual fell below ``tol``.
    """

    x: np.ndarray
    multipliers: np.ndarray
    jacobian: np.ndarray
    residual: float
    iterations: int
    converged: bool


def periodic_orbit(return_map: Callable, x0, *, tol: float = 1e-11, max_iter: int = 20) -> PeriodicOrbit:
    """The fixed point of ``return_map`` near ``x0`` by Newton's method, with its multipliers.

    Args:
      return_map: ``P(x) -> (d,)`` for ``x`` of shape ``(d,)``, differentiable in forward mode (a jitted
        ``simulate`` with a terminal event is; ``systems.impacts.stride`` is one).
      x0: ``(d,)``, the first guess.
      tol: stop when ``max |P(x) − x| ≤ tol · max(1, max |x|)``.
      max_iter: Newton steps at most.

    Returns:
      PeriodicOrbit: the fixed point, the multipliers (eigenvalues of ``DP``), ``DP``, the residual, the steps
        taken and whether they converged.

    Examples:
        The period map of a damped oscillator ``q̈ = −q − 0.2 q̇`` over ``T = 2π`` fixes the rest state, and its
        multipliers are ``exp((−0.1 ± i √0.99) T)``, of modulus ``exp(−0.1 T) = 0.5335``:

        >>> import jax, jax.numpy as jnp
        >>> import jaxlagrange as jl
        >>> L = lambda q, v, t: 0.5 * v @ v - 0.5 * q @ q
        >>> def period_map(x):
        ...     run = jl.simulate(L, x[:1], x[1:], dt=2 * jnp.pi / 200, steps=200, save_every=200,
        ...                       forces=lambda q, v, t: -0.2 * v, check=False)
        ...     return jnp.concatenate([run.q[-1], run.qdot[-1]])
        >>> orbit = jl.periodic_orbit(period_map, jnp.array([0.3, -0.1]))
        >>> bool(orbit.converged), [round(float(abs(m)), 4) for m in orbit.multipliers]
        (True, [0.5335, 0.5335])
    """
    x = jnp.asarray(x0)
    if x.ndim != 1 or x.shape[0] == 0 or not jnp.issubdtype(x.dtype, jnp.floating):
        raise ValueError(f"x0 must be a non-empty (d,) array of floats, got shape {x.shape} and dtype {x.dtype}")
    if not np.all(np.isfinite(np.asarray(x))):
        raise ValueError("x0 must be finite")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    if not (isinstance(tol, (int, float, np.floating)) and tol > 0):
        raise ValueError(f"tol must be a positive number, got {tol!r}")

    @jax.jit
    def value_and_jacobian(x):
        Px = return_map(x)
        if jnp.shape(Px) != x.shape:
            raise ValueError(f"return_map must return the shape of x, {x.shape}, got {jnp.shape(Px)}")
        return Px, jax.jacfwd(return_map)(x)

    eye = np.eye(x.shape[0])
    it, converged = 0, False
    while True:
        Px, J = (np.asarray(a) for a in value_and_jacobian(x))
        xn = np.asarray(x)
        r = Px - xn
        res = float(np.max(np.abs(r)))
        if not np.isfinite(res):
            break
        if res <= tol * max(1.0, float(np.max(np.abs(xn)))):
            converged = True
            break
        if it == max_iter:
            break
        x = jnp.asarray(xn - np.linalg.solve(J - eye, r), x.dtype)
        it += 1
    mult = np.linalg.eigvals(J)
    mult = mult[np.argsort(-np.abs(mult), kind="stable")]
    return PeriodicOrbit(np.asarray(x), mult, J, res, it, converged)
