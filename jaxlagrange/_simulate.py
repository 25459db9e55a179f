"""``jl.simulate``: fixed-step integration in ``lax.scan``, batched over leading axes."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._integrators import METHODS, AbstractIntegrator, Problem
from ._pytree import combine, is_tracer, partition
from ._system import resolve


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


@functools.partial(
    jax.jit, static_argnames=("static", "integrator", "steps", "save_every", "chunk")
)
def _run(data, q0, qdot0, t0, dt, *, static, integrator, steps, save_every, chunk):
    L, C, Q = combine(data, static)
    problem = Problem(L, C, Q)
    n_saves = steps // save_every

    def one(q, qdot):
        state = integrator.init(problem, q, qdot, t0)

        def step(carry):
            k, s = carry
            return k + 1, integrator.step(problem, s, t0 + k * dt, dt)

        def save(carry, _):
            carry = _scan_steps(step, carry, save_every, chunk)
            return carry, integrator.observe(problem, carry[1])

        _, (qs, vs) = jax.lax.scan(save, (jnp.zeros((), jnp.int32), state), None, length=n_saves)
        qs = jnp.concatenate([q[None], qs])
        vs = jnp.concatenate([qdot[None], vs])
        return qs, vs

    qs, vs = jax.vmap(one)(q0, qdot0)
    ts = t0 + dt * jnp.arange(n_saves + 1, dtype=q0.dtype) * save_every
    lam = None
    if C is not None:
        lam = jax.vmap(jax.vmap(problem.multipliers, in_axes=(0, 0, 0)), in_axes=(0, 0, None))(qs, vs, ts)
    return ts, qs, vs, lam


def _auto_chunk(save_every: int, checkpoint) -> int | None:
    if checkpoint is False or checkpoint == 0:
        return None
    if checkpoint is None or checkpoint is True:
        # √k chunks: reverse-mode memory ~ 2√k states instead of k; no cost at all in forward-only runs.
        return None if save_every < 64 else max(1, math.isqrt(save_every))
    if not isinstance(checkpoint, int) or checkpoint < 1:
        raise ValueError(f"checkpoint must be None, a bool or a positive int chunk length, got {checkpoint!r}")
    return checkpoint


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
      save_every: keep every ``save_every``-th state (must divide ``steps``).
      checkpoint: chunk length for reverse-mode checkpointing of the steps between saves; ``None`` picks
        ``√save_every`` when ``save_every ≥ 64``, ``False`` stores every step. It changes memory, not results.
      check: validate concrete inputs (shapes, finiteness, mass matrix, constraints) before running.

    Returns:
      ``Trajectory(t (S,), q (..., S, n), qdot (..., S, n), multipliers (..., S, m) or None)``,
      ``S = steps // save_every + 1``, in the dtype of ``q0``/``qdot0``.
    """
    L, C, Q = resolve(L, constraints, forces)
    integrator = get_integrator(method)
    if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    if not isinstance(save_every, (int, np.integer)) or save_every < 1 or steps % save_every:
        raise ValueError(f"save_every must be a positive integer that divides steps={steps}, got {save_every!r}")
    steps, save_every = int(steps), int(save_every)
    chunk = _auto_chunk(save_every, checkpoint)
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
        raise ValueError(f"q0 must have shape (..., n), got a scalar; use shape (1,) for one coordinate")
    if q0.shape != qdot0.shape:
        raise ValueError(f"q0 and qdot0 must have the same shape, got {q0.shape} and {qdot0.shape}")
    batch, n = q0.shape[:-1], q0.shape[-1]
    qf, vf = q0.reshape(-1, n), qdot0.reshape(-1, n)
    t0 = jnp.asarray(t0, dtype)
    dt = jnp.asarray(dt, dtype)

    data, static = partition((L, C, Q))
    if check:
        from ._checks import check_initial_state

        check_initial_state(L, C, Q, qf, vf, t0, data=data, static=static)

    ts, qs, vs, lam = _run(
        data, qf, vf, t0, dt, static=static, integrator=integrator, steps=steps, save_every=save_every, chunk=chunk
    )
    S = ts.shape[0]
    qs = qs.reshape(*batch, S, n)
    vs = vs.reshape(*batch, S, n)
    if lam is not None:
        lam = lam.reshape(*batch, S, lam.shape[-1])
    return Trajectory(ts, qs, vs, lam)
