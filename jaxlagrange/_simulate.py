"""``jl.simulate``: fixed-step integration in ``lax.scan``, batched over leading axes."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._integrators import METHODS, RK4, AbstractIntegrator, Problem
from ._pytree import combine, is_tracer, partition
from ._system import resolve, resolve_velocity


class Trajectory(NamedTuple):
    """A simulated (or measured) trajectory. ``S`` saved times, index 0 the initial state.

    t: ``(S,)``; q, qdot: ``(..., S, n)``; multipliers: ``(..., S, m)`` when constrained, else ``None``.
    """

    t: Any
    q: Any
    qdot: Any
    multipliers: Any = None


def get_integrator(method) -> AbstractIntegrator:
    if isinstance(method, AbstractIntegrator):
        return method
    if isinstance(method, str) and method in METHODS:
        return METHODS[method]()
    raise ValueError(f"unknown method {method!r}: use one of {sorted(METHODS)} or an integrator instance")


def _scan_steps(step, carry, n: int, chunk: int | None):
    """Apply ``step`` ``n`` times. With ``chunk``, steps run in checkpointed chunks of ``chunk`` steps, so reverse
    mode stores one state per chunk plus one chunk's intermediates instead of every step's."""

    def body(c, _):
        return step(c), None

    if chunk is None or chunk >= n:
        return jax.lax.scan(body, carry, None, length=n)[0]
    n_chunks, rest = divmod(n, chunk)

    @jax.checkpoint
    def run_chunk(c, _):
        return jax.lax.scan(body, c, None, length=chunk)[0], None

    carry = jax.lax.scan(run_chunk, carry, None, length=n_chunks)[0]
    if rest:
        carry = jax.lax.scan(body, carry, None, length=rest)[0]
    return carry


def _scan_saves(save, carry, n: int, block: int | None):
    """``lax.scan(save, carry, None, length=n)``. With ``block``, the saves run in checkpointed blocks of ``block``
    saves: reverse mode then keeps the saved outputs and one carry per block, and recomputes one block at a time,
    instead of keeping every step's intermediates."""
    if block is None or block >= n:
        return jax.lax.scan(save, carry, None, length=n)
    n_blocks, rest = divmod(n, block)

    @jax.checkpoint
    def run_block(c, _):
        return jax.lax.scan(save, c, None, length=block)

    carry, ys = jax.lax.scan(run_block, carry, None, length=n_blocks)
    ys = jax.tree_util.tree_map(lambda y: y.reshape(n_blocks * block, *y.shape[2:]), ys)
    if rest:
        # fewer than ``block`` saves left: their intermediates are within one block's worth
        carry, ys_rest = jax.lax.scan(save, carry, None, length=rest)
        ys = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), ys, ys_rest)
    return carry, ys


@functools.partial(jax.jit, static_argnames=("static", "integrator", "steps", "save_every", "plan"))
def _run(data, q0, qdot0, t0, dt, *, static, integrator, steps, save_every, plan):
    L, C, Q, D = combine(data, static)
    problem = Problem(L, C, Q, D)
    n_saves = steps // save_every
    block, chunk = plan

    def one(q, qdot):
        state = integrator.init(problem, q, qdot, t0)

        def step(carry):
            k, s = carry
            return k + 1, integrator.step(problem, s, t0 + k * dt, dt)

        if block is not None or chunk is not None:
            # reverse mode then recomputes each step next to its transpose instead of storing the step's
            # intermediates across the segment: faster on CPU, and a segment costs its carries only
            step = jax.checkpoint(step)

        def save(carry, _):
            carry = _scan_steps(step, carry, save_every, chunk)
            return carry, integrator.observe(problem, carry[1])

        _, (qs, vs) = _scan_saves(save, (jnp.zeros((), jnp.int32), state), n_saves, block)
        qs = jnp.concatenate([q[None], qs])
        vs = jnp.concatenate([qdot[None], vs])
        return qs, vs

    qs, vs = jax.vmap(one)(q0, qdot0)
    ts = t0 + dt * jnp.arange(n_saves + 1, dtype=q0.dtype) * save_every
    lam = None
    if problem.constrained:
        lam = jax.vmap(jax.vmap(problem.multipliers, in_axes=(0, 0, 0)), in_axes=(0, 0, None))(qs, vs, ts)
    return ts, qs, vs, lam


# Below this many steps reverse mode stores every step: a few MB at most, and recomputation would only cost time.
_MIN_CHECKPOINT_STEPS = 256


def _auto_chunk(steps: int, save_every: int, checkpoint) -> tuple[int | None, int | None]:
    """The checkpointing plan ``(block, chunk)`` for reverse mode: ``block`` saves per checkpointed block of the
    save loop, or ``chunk`` steps per checkpointed chunk of the steps between two saves (``None``: not used).

    A segment of ``c`` steps (``√steps`` by default) is the unit of recomputation. When saves are closer than ``c``
    steps, blocks of ``c // save_every`` saves are checkpointed; otherwise the steps between saves run in
    checkpointed chunks of ``c``. Either way reverse mode keeps the saved outputs, about ``steps / c`` carried
    states and one segment's intermediates: ``O(√steps)`` states beyond the outputs instead of ``O(steps)``.
    """
    if checkpoint is None:
        if steps < _MIN_CHECKPOINT_STEPS:
            return None, None
        checkpoint = True
    if checkpoint is False or (isinstance(checkpoint, (int, np.integer)) and checkpoint == 0):
        return None, None
    if checkpoint is True:
        c = max(1, math.isqrt(steps))
    elif isinstance(checkpoint, (int, np.integer)) and checkpoint >= 1:
        c = int(checkpoint)
    else:
        raise ValueError(
            f"checkpoint must be None, a bool or a positive int segment length in steps, got {checkpoint!r}"
        )
    if save_every > c:
        return None, _near_divisor(save_every, c)
    return _near_divisor(steps // save_every, max(1, c // save_every)), None


def _near_divisor(n: int, target: int) -> int:
    """A divisor of ``n`` within a factor 2 of ``target`` (the closest), else ``target``: with a divisor there is
    no remainder loop, so the step is compiled once instead of twice."""
    divisors = [d for d in range(max(1, target // 2), min(n, 2 * target) + 1) if n % d == 0]
    if not divisors:
        return target
    return min(divisors, key=lambda d: abs(math.log(d / target)))


def check_run_inputs(q0, qdot0, dt, steps):
    """Check ``steps``, ``dt`` (when concrete) and the shapes of ``q0``/``q̇0``; return them as arrays of their
    common floating dtype, with that dtype."""
    if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    if not is_tracer(dt):
        dt_val = np.asarray(dt)
        if dt_val.shape != () or not np.isfinite(dt_val) or not dt_val > 0:
            raise ValueError(f"dt must be a positive, finite scalar, got {dt!r}")
    q0 = jnp.asarray(q0)
    qdot0 = jnp.asarray(qdot0)
    dtype = jnp.result_type(q0, qdot0)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    q0, qdot0 = q0.astype(dtype), qdot0.astype(dtype)
    if q0.ndim < 1:
        raise ValueError("q0 must have shape (..., n), got a scalar; use shape (1,) for one coordinate")
    if q0.shape != qdot0.shape:
        raise ValueError(f"q0 and qdot0 must have the same shape, got {q0.shape} and {qdot0.shape}")
    return q0, qdot0, dtype


def simulate(
    L: Callable,
    q0,
    qdot0,
    *,
    dt,
    steps: int,
    t0=0.0,
    method="rk4",
    constraints: Callable | None = None,
    forces: Callable | None = None,
    velocity_constraints: Callable | None = None,
    save_every: int = 1,
    checkpoint=None,
    check: bool = True,
) -> Trajectory:
    """Integrate the Euler–Lagrange equations of ``L`` from ``(q0, q̇0)`` at ``t0`` for ``steps`` steps of ``dt``.

    Args:
      L: a Lagrangian ``L(q, qdot, t)`` or a ``jl.System`` (whose constraints and forces are the defaults).
      q0, qdot0: ``(..., n)``; leading axes are a batch of independent initial conditions.
      dt: step, positive and finite. steps: number of steps (≥ 1). t0: initial time.
      method: ``"rk4"``, ``"variational"`` or an integrator instance (``jl.RK4(...)``, ``jl.Variational(...)``).
      constraints: holonomic ``C(q, t) -> (m,)``. forces: ``Q(q, qdot, t) -> (n,)``.
      velocity_constraints: nonholonomic ``D(q, qdot, t) -> (k,)``, affine in ``qdot``; ``"rk4"`` only.
      save_every: keep every ``save_every``-th state (must divide ``steps``).
      checkpoint: reverse-mode memory against time. The run is cut into segments of ``c`` steps, and reverse mode
        (``jax.grad``, ``jax.vjp``) keeps one state per segment plus the saved outputs, recomputing one segment at
        a time on the way back: peak memory grows like ``√steps`` instead of ``steps``, for one extra forward pass.
        ``None`` (default): ``c = √steps`` when ``steps ≥ 256``, else no checkpointing. ``True``: ``c = √steps``.
        An int: ``c`` itself. ``False``: keep every step (fastest reverse pass, memory ∝ steps; about 90 KB per
        step for 64 double pendulums in float64). Results, forward-mode and forward-only runs are unaffected.
        With ``save_every=1`` and many saves the stored outputs themselves (and their cotangents) set the floor.
      check: validate concrete inputs (shapes, finiteness, mass matrix, constraints) before running.

    Returns:
      ``Trajectory(t (S,), q (..., S, n), qdot (..., S, n), multipliers (..., S, m) or None)``,
      ``S = steps // save_every + 1``, in the dtype of ``q0``/``qdot0``.
    """
    L, C, Q = resolve(L, constraints, forces)
    D = resolve_velocity(L, velocity_constraints)
    integrator = get_integrator(method)
    if D is not None and not isinstance(integrator, RK4):
        raise ValueError(
            "velocity (nonholonomic) constraints need method='rk4': the variational integrator handles holonomic "
            "constraints only"
        )
    q0, qdot0, dtype = check_run_inputs(q0, qdot0, dt, steps)
    if not isinstance(save_every, (int, np.integer)) or save_every < 1 or steps % save_every:
        raise ValueError(f"save_every must be a positive integer that divides steps={steps}, got {save_every!r}")
    steps, save_every = int(steps), int(save_every)
    plan = _auto_chunk(steps, save_every, checkpoint)
    batch, n = q0.shape[:-1], q0.shape[-1]
    qf, vf = q0.reshape(-1, n), qdot0.reshape(-1, n)
    t0 = jnp.asarray(t0, dtype)
    dt = jnp.asarray(dt, dtype)

    data, static = partition((L, C, Q, D))
    if check:
        from ._checks import check_initial_state

        check_initial_state(L, C, Q, D, qf, vf, t0, data=data, static=static)

    ts, qs, vs, lam = _run(
        data, qf, vf, t0, dt, static=static, integrator=integrator, steps=steps, save_every=save_every, plan=plan
    )
    S = ts.shape[0]
    qs = qs.reshape(*batch, S, n)
    vs = vs.reshape(*batch, S, n)
    if lam is not None:
        lam = lam.reshape(*batch, S, lam.shape[-1])
    return Trajectory(ts, qs, vs, lam)
