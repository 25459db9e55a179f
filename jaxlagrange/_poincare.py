"""``jl.poincare_section``: the states where a trajectory crosses a surface ``section(q, q̇, t) = 0``.

Each step of the fixed-step integrator that changes the sign of ``σ = section(q, q̇, t)`` (in the asked direction)
holds a crossing. It is located inside the step on a cubic Hermite dense output, from ``q``, ``q̇`` and ``q̈`` at both
ends of the step (``h`` the step, ``θ ∈ [0, 1]``):

    ``q(θ) = h₀₀ q_a + h h₁₀ q̇_a + h₀₁ q_b + h h₁₁ q̇_b``,  ``q̇(θ) = h₀₀ q̇_a + h h₁₀ q̈_a + h₀₁ q̇_b + h h₁₁ q̈_b``,

``h₀₀ = 2θ³ − 3θ² + 1``, ``h₁₀ = θ³ − 2θ² + θ``, ``h₀₁ = 3θ² − 2θ³``, ``h₁₁ = θ³ − θ²``, and Newton's method on
``σ(q(θ), q̇(θ), t_a + θ h) = 0`` (safeguarded by the sign-change bracket). The interpolant's error is ``O(h⁴)``,
the global error of RK4, so the crossings are located to the integrator's order, and they lie on the section to
rounding (Newton converges on the interpolant itself).

Why the dense output and not a shortened step of the integrator: a shortened step would cost a full step (four
evaluations of ``q̈`` for RK4, a Newton solve for the variational method) per Newton iteration, and it is no more
accurate than the method's order; the Hermite cubic needs one evaluation of ``q̈`` per step (at its end, carried to
the next step) and only evaluations of ``σ`` in the Newton loop. It works the same for every integrator.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._checks import check_dt, check_states, check_steps, check_structure, check_time
from ._integrators import get_integrator
from ._motion import solve
from ._problem import make_problem
from ._pytree import combine, partition

__all__ = ["PoincareSection", "poincare_section"]

# Safeguarded Newton iterations on θ: quadratic convergence reaches rounding in about 5 from the secant guess; the
# rest keep the loop branch-free (a fixed count) with room for slow starts (a bisection step halves the bracket).
_NEWTON_ITERS = 12


class PoincareSection(NamedTuple):
    """The crossings of ``jl.poincare_section``; ``...`` is the batch shape of the initial states.

    t: ``(..., K)`` crossing times; q, qdot: ``(..., K, n)`` the states there; ``K = max_crossings``, slots beyond
      ``min(count, K)`` are NaN.
    count: ``(...)`` int, the number of crossings found (it may exceed ``K``: then only the first ``K`` are kept).
    overflow: ``(...)`` bool, ``count > K``: crossings were dropped.
    ok: ``(...)`` bool, the integration stayed finite (steps after a non-finite state are not searched).
    """

    t: jax.Array
    q: jax.Array
    qdot: jax.Array
    count: jax.Array
    overflow: jax.Array
    ok: jax.Array


def _hermite(theta, h, ya, dya, yb, dyb):
    t2, t3 = theta * theta, theta * theta * theta
    return (
        (2 * t3 - 3 * t2 + 1) * ya + h * (t3 - 2 * t2 + theta) * dya + (3 * t2 - 2 * t3) * yb + h * (t3 - t2) * dyb
    )


def _locate(sigma, qa, va, aa, qb, va_b, ab, ta, h, sa, sb):
    """``(θ, q, q̇)`` of the root of ``σ`` on the step's dense output, with ``σ(θ=0) = sa``, ``σ(θ=1) = sb`` of
    opposite signs (or one zero)."""

    def state(theta):
        return _hermite(theta, h, qa, va, qb, va_b), _hermite(theta, h, va, aa, va_b, ab)

    def g(theta):
        q, v = state(theta)
        return sigma(q, v, ta + theta * h)

    dg = jax.grad(g)
    denom = sa - sb
    theta0 = jnp.clip(jnp.where(denom != 0, sa / jnp.where(denom != 0, denom, 1.0), 0.5), 0.0, 1.0)
    positive_at_hi = sb > sa  # g rises across the bracket

    def body(_, c):
        theta, lo, hi = c
        gv, d = g(theta), dg(theta)
        # keep the bracket [lo, hi] around the sign change
        below = (gv < 0) == positive_at_hi
        lo, hi = jnp.where(below, theta, lo), jnp.where(below, hi, theta)
        step = jnp.where(d != 0, gv / jnp.where(d != 0, d, 1.0), 0.0)
        newton = theta - step
        # inclusive: at convergence the Newton step is below rounding and lands on the bracket end it just set
        inside = (newton >= lo) & (newton <= hi) & (d != 0)
        theta = jnp.where(gv == 0, theta, jnp.where(inside, newton, 0.5 * (lo + hi)))
        return theta, lo, hi

    theta = jax.lax.fori_loop(0, _NEWTON_ITERS, body, (theta0, jnp.zeros_like(theta0), jnp.ones_like(theta0)))[0]
    q, v = state(theta)
    return theta, q, v


@functools.partial(jax.jit, static_argnames=("static", "integrator", "steps", "K", "direction"))
def _run(data, q0, v0, t0, dt, *, static, integrator, steps, K, direction):
    problem, sigma = combine(data, static)
    problem = problem.routed(q0[0], v0[0], t0)
    B, n = q0.shape
    dtype = q0.dtype

    def accel(q, v, t):
        return solve(problem, q, v, t)[0]

    def one_step(k, s, q, v, a, sig):
        t = t0 + k * dt
        s_new, good = integrator.step(problem, s, t, dt)
        qb, vb = integrator.observe(problem, s_new)
        tb = t + dt
        ab = accel(qb, vb, tb)
        sb = sigma(qb, vb, tb)
        cross = (sig < 0) & (sb >= 0) if direction == 1 else (sig > 0) & (sb <= 0)
        if direction == 0:
            cross = ((sig < 0) & (sb >= 0)) | ((sig > 0) & (sb <= 0))
        good = good & jnp.all(jnp.isfinite(qb)) & jnp.all(jnp.isfinite(vb)) & jnp.isfinite(sb)
        return s_new, qb, vb, ab, sb, cross & good, good, t

    def step(carry, _):
        k, s, q, v, a, sig, alive, count, T, Qs, Vs = carry
        s_new, qb, vb, ab, sb, cross, good, t = jax.vmap(one_step, in_axes=(None, 0, 0, 0, 0, 0))(k, s, q, v, a, sig)
        cross = cross & alive

        def record(args):
            T, Qs, Vs = args
            theta, qc, vc = jax.vmap(_locate, in_axes=(None, 0, 0, 0, 0, 0, 0, None, None, 0, 0))(
                sigma, q, v, a, qb, vb, ab, t, dt, sig, sb
            )
            slot = jnp.minimum(count, K - 1)
            write = cross & (count < K)
            rows = jnp.arange(B)
            T = T.at[rows, slot].set(jnp.where(write, t + theta * dt, T[rows, slot]))
            Qs = Qs.at[rows, slot].set(jnp.where(write[:, None], qc, Qs[rows, slot]))
            Vs = Vs.at[rows, slot].set(jnp.where(write[:, None], vc, Vs[rows, slot]))
            return T, Qs, Vs

        # located only in the steps where some trajectory crosses (one batch-level predicate, not a per-element select)
        T, Qs, Vs = jax.lax.cond(jnp.any(cross), record, lambda args: args, (T, Qs, Vs))
        count = count + cross.astype(count.dtype)
        alive = alive & good
        return (k + 1, s_new, qb, vb, ab, sb, alive, count, T, Qs, Vs), None

    s0 = jax.vmap(lambda q, v: integrator.init(problem, q, v, t0))(q0, v0)
    a0 = jax.vmap(accel, in_axes=(0, 0, None))(q0, v0, t0)
    sig0 = jax.vmap(sigma, in_axes=(0, 0, None))(q0, v0, t0)
    nan = jnp.asarray(jnp.nan, dtype)
    carry = (
        jnp.zeros((), jnp.int32),
        s0,
        q0,
        v0,
        a0,
        sig0,
        jnp.ones((B,), bool),
        jnp.zeros((B,), jnp.int32),
        jnp.full((B, K), nan),
        jnp.full((B, K, n), nan),
        jnp.full((B, K, n), nan),
    )
    carry = jax.lax.scan(step, carry, None, length=steps)[0]
    *_, alive, count, T, Qs, Vs = carry
    return T, Qs, Vs, count, alive


def poincare_section(
    system: Callable,
    q0,
    qdot0,
    *,
    dt,
    steps: int,
    section: Callable,
    direction: int = 1,
    max_crossings: int,
    t0=0.0,
    method="rk4",
) -> PoincareSection:
    """The crossings of ``section(q, qdot, t) = 0`` by the trajectories from ``(q0, qdot0)``, over ``steps`` steps.

    Args:
      system: a ``jl.System`` or a Lagrangian ``L(q, qdot, t)`` (a System's constraints and forces are used).
      q0, qdot0: ``(..., n)``; leading axes are a batch, run in one call.
      dt, steps, t0, method: as in ``jl.simulate`` (``"rk4"``, ``"variational"`` or an integrator instance).
      section: ``σ(q, qdot, t) -> ()``, the surface ``σ = 0`` (``lambda q, v, t: q[0]`` for ``x = 0``).
      direction: ``1`` keeps the crossings where ``σ`` goes from negative to non-negative, ``-1`` the reverse, ``0``
        both.
      max_crossings: ``K``, the slots kept per trajectory.

    Returns:
      ``PoincareSection(t (..., K), q (..., K, n), qdot (..., K, n), count (...), overflow (...), ok (...))``:
      slots beyond ``count`` are NaN; ``overflow`` flags a trajectory with more than ``K`` crossings (the first
      ``K`` are kept, ``count`` is the number found). Each crossing is located inside its step on a cubic Hermite
      dense output of ``(q, q̇, q̈)`` at both ends, by Newton's method (module docstring): on the section to
      rounding, accurate to the integrator's order (``O(dt⁴)`` for RK4). With constraints the located state is the
      interpolant's, off the surface by ``O(dt⁴)``.
    """
    problem = make_problem(system)
    integrator = get_integrator(method)
    if not callable(section):
        raise ValueError(f"section must be callable as section(q, qdot, t) -> (), got {type(section).__name__}")
    if direction not in (1, -1, 0):
        raise ValueError(f"direction must be 1, -1 or 0, got {direction!r}")
    if not isinstance(max_crossings, int) or isinstance(max_crossings, bool) or max_crossings < 1:
        raise ValueError(f"max_crossings must be an integer >= 1, got {max_crossings!r}")
    steps = check_steps(steps)
    q0, qdot0, dtype = check_states(q0, qdot0)
    check_dt(dt, dtype)
    check_time(t0)
    batch, n = q0.shape[:-1], q0.shape[-1]
    B = math.prod(batch)
    qf, vf = q0.reshape(B, n), qdot0.reshape(B, n)
    t0 = jnp.asarray(t0, dtype)
    dt = jnp.asarray(dt, dtype)
    check_structure(problem, qf[0], vf[0], t0)
    try:
        out = jax.eval_shape(section, qf[0], vf[0], t0)
    except (TypeError, IndexError, AttributeError) as e:
        raise ValueError(f"section(q, qdot, t) failed on a state of shape ({n},): {type(e).__name__}: {e}") from None
    if not isinstance(out, jax.ShapeDtypeStruct) or out.shape != ():
        raise ValueError(f"section(q, qdot, t) must return a scalar, got {getattr(out, 'shape', out)}")
    data, static = partition((problem, section))
    T, Qs, Vs, count, alive = _run(
        data, qf, vf, t0, dt, static=static, integrator=integrator, steps=steps, K=max_crossings, direction=direction
    )
    K = max_crossings
    overflow = count > K
    return PoincareSection(
        T.reshape(*batch, K),
        Qs.reshape(*batch, K, n),
        Vs.reshape(*batch, K, n),
        count.reshape(batch),
        overflow.reshape(batch),
        alive.reshape(batch),
    )
