"""``jl.poincare_section``: the states where a trajectory crosses a surface ``section(q, q̇, t) = 0``.

A section is an event that records and does not reset (``_events``): each step of the fixed-step integrator that
changes the sign of ``σ = section(q, q̇, t)`` (in the asked direction) holds a crossing, located by the one
crossing locator of ``_events.locate``: Newton's method on ``σ`` along the integrator's own step of length ``τ``
from the step's start, ``σ(Φ_τ(q, q̇, t), t + τ) = 0``, safeguarded by the sign-change bracket. The crossing lies
on the section to rounding and on the integrator's own discrete trajectory (its local error ``O(τ^{p+1})``), and
its derivative is the implicit-function one.

The search runs only in the steps where some trajectory of the batch crosses (one batch-level ``cond``); each of
its Newton iterations costs one integrator step and its ``jvp``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._checks import check_dt, check_state, check_states, check_steps, check_structure, check_time, memory_limit
from ._events import _as_direction, crossed, locate
from ._integrators import get_integrator
from ._problem import make_problem
from ._pytree import combine, partition

__all__ = ["PoincareSection", "poincare_section"]

class PoincareSection(NamedTuple):
    """The crossings of ``jl.poincare_section``; ``...`` is the batch shape of the initial states, ``K`` is
    ``max_crossings``, and slots beyond ``min(count, K)`` are NaN.

    Attributes:
      t: ``(..., K)``, the crossing times.
      q: ``(..., K, n)``, the positions there.
      qdot: ``(..., K, n)``, the velocities there.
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


@functools.partial(jax.jit, static_argnames=("static", "integrator", "steps", "K", "direction"))
def _run(data, q0, v0, t0, dt, *, static, integrator, steps, K, direction):
    problem, sigma = combine(data, static)
    problem = problem.routed(q0[0], v0[0], t0)
    B, n = q0.shape
    dtype = q0.dtype

    def section_of(s, t):
        q, v = integrator.observe(problem, s)
        return sigma(q, v, t)

    def one_step(s, sig, t):
        s_new, good = integrator.step(problem, s, t, dt)
        qb, vb = integrator.observe(problem, s_new)
        sb = sigma(qb, vb, t + dt)
        good = good & jnp.all(jnp.isfinite(qb)) & jnp.all(jnp.isfinite(vb)) & jnp.isfinite(sb)
        return s_new, sb, crossed(direction, sig, sb) & good, good

    def locate_one(s, t, sa, sb):
        # the crossing on the integrator's own step of length θ dt from the step's start (t is the batch's
        # shared time: mapped over nothing)
        def G(theta, s):
            return section_of(integrator.step(problem, s, t, theta * dt)[0], t + theta * dt)

        theta = locate(G, s, sa, sb)
        qc, vc = integrator.observe(problem, integrator.step(problem, s, t, theta * dt)[0])
        return t + theta * dt, qc, vc

    def step(carry, _):
        k, s, sig, alive, count, T, Qs, Vs = carry
        t = t0 + k * dt
        s_new, sb, cross, good = jax.vmap(one_step, in_axes=(0, 0, None))(s, sig, t)
        cross = cross & alive

        def record(args):
            T, Qs, Vs = args
            tc, qc, vc = jax.vmap(locate_one, in_axes=(0, None, 0, 0))(s, t, sig, sb)
            slot = jnp.minimum(count, K - 1)
            write = cross & (count < K)
            rows = jnp.arange(B)
            T = T.at[rows, slot].set(jnp.where(write, tc, T[rows, slot]))
            Qs = Qs.at[rows, slot].set(jnp.where(write[:, None], qc, Qs[rows, slot]))
            Vs = Vs.at[rows, slot].set(jnp.where(write[:, None], vc, Vs[rows, slot]))
            return T, Qs, Vs

        # located only in the steps where some trajectory crosses (one batch-level predicate, not a per-element select)
        T, Qs, Vs = jax.lax.cond(jnp.any(cross), record, lambda args: args, (T, Qs, Vs))
        count = count + cross.astype(count.dtype)
        alive = alive & good
        return (k + 1, s_new, sb, alive, count, T, Qs, Vs), None

    s0 = jax.vmap(lambda q, v: integrator.init(problem, q, v, t0))(q0, v0)
    sig0 = jax.vmap(sigma, in_axes=(0, 0, None))(q0, v0, t0)
    nan = jnp.asarray(jnp.nan, dtype)
    carry = (
        jnp.zeros((), jnp.int32),
        s0,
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
    max_output_bytes: int | None = None,
) -> PoincareSection:
    """The crossings of ``section(q, qdot, t) = 0`` by the trajectories from ``(q0, qdot0)``, over ``steps`` steps.

    Each crossing is located inside its step by Newton's method on ``section`` along the integrator's own step of
    length ``τ`` (the locator that ``simulate(events=...)`` uses, see the concept page "Events and impacts"): on
    the section to rounding, accurate to the integrator's order (``O(dt⁴)`` for RK4), and on the integrator's
    discrete trajectory (a section in ``t`` alone, ``sin(ω t / 2)``, gives the states a run saving at those times
    gives). With constraints, the located state is the integrator's (projected) state.

    Args:
      system: a ``jl.System`` or a Lagrangian ``L(q, qdot, t)`` (a System's constraints and forces are used).
      q0, qdot0: ``(..., n)``; leading axes are a batch, run in one call.
      dt, steps, t0, method: as in ``jl.simulate`` (``"rk4"``, ``"variational"`` or an integrator instance).
      section: ``σ(q, qdot, t) -> ()``, a real scalar: the surface ``σ = 0`` (``lambda q, v, t: q[0]`` for
        ``x = 0``; ``lambda q, v, t: jnp.sin(ω * t / 2)`` for the stroboscopic section of a drive of period
        ``2π/ω``). The compiled run is cached per function object: a new ``lambda`` on every call compiles anew,
        so define it once.
      direction: ``1`` keeps the crossings where ``σ`` goes from negative to non-negative, ``-1`` the reverse, ``0``
        both.
      max_crossings: ``K``, the slots kept per trajectory.
      max_output_bytes: refuse up front (``ValueError``) a result larger than this; default half the physical
        memory.

    Returns:
      PoincareSection: the crossings, ``t (..., K)``, ``q`` and ``qdot (..., K, n)``, ``count``, ``overflow`` and
        ``ok (...)``. Slots beyond ``count`` are NaN; ``overflow`` flags a trajectory with more than ``K``
        crossings (the first ``K`` are kept, ``count`` is the number found).
    """
    problem = make_problem(system)
    integrator = get_integrator(method)
    if not callable(section):
        raise ValueError(f"section must be callable as section(q, qdot, t) -> (), got {type(section).__name__}")
    direction = _as_direction(direction)
    if isinstance(max_crossings, bool) or not isinstance(max_crossings, (int, np.integer)) or max_crossings < 1:
        raise ValueError(f"max_crossings must be an integer >= 1, got {max_crossings!r}")
    K = int(max_crossings)
    steps = check_steps(steps)
    q0, qdot0, dtype = check_states(q0, qdot0)
    check_dt(dt, dtype)
    check_time(t0)
    batch, n = q0.shape[:-1], q0.shape[-1]
    B = math.prod(batch)
    limit = memory_limit() if max_output_bytes is None else max_output_bytes
    need = B * K * (2 * n + 1) * np.dtype(dtype).itemsize
    if need > limit:
        raise ValueError(
            f"max_crossings={K} would take {need / 2**30:.3g} GiB ({B} trajector{'y' if B == 1 else 'ies'} × {K} "
            f"slots × {2 * n + 1} values), more than the limit of {limit / 2**30:.3g} GiB: pass a smaller "
            "max_crossings (or raise max_output_bytes)"
        )
    qf, vf = q0.reshape(B, n), qdot0.reshape(B, n)
    t0 = jnp.asarray(t0, dtype)
    dt = jnp.asarray(dt, dtype)
    check_structure(problem, qf[0], vf[0], t0)
    try:
        out = jax.eval_shape(section, qf[0], vf[0], t0)
    except (TypeError, IndexError, AttributeError, ValueError) as e:
        raise ValueError(f"section(q, qdot, t) failed on a state of shape ({n},): {type(e).__name__}: {e}") from None
    if not isinstance(out, jax.ShapeDtypeStruct) or out.shape != ():
        raise ValueError(f"section(q, qdot, t) must return a scalar, got {getattr(out, 'shape', out)}")
    if not jnp.issubdtype(out.dtype, jnp.floating):
        raise ValueError(
            f"section(q, qdot, t) must return a real floating scalar (its sign changes are located by Newton's "
            f"method), got dtype {out.dtype}"
        )
    check_state(problem, qf, vf, t0)  # finite states, a solvable mass matrix, on the constraint surface
    data, static = partition((problem, section))
    T, Qs, Vs, count, alive = _run(
        data, qf, vf, t0, dt, static=static, integrator=integrator, steps=steps, K=K, direction=direction
    )
    overflow = count > K
    return PoincareSection(
        T.reshape(*batch, K),
        Qs.reshape(*batch, K, n),
        Vs.reshape(*batch, K, n),
        count.reshape(batch),
        overflow.reshape(batch),
        alive.reshape(batch),
    )
