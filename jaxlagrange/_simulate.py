"""``jl.simulate``: fixed-step integration in ``lax.scan``, batched over leading axes.

The loop is a scan over steps of the whole batch (each step vmapped over the batch), which lets a step make
batch-level decisions (one predicate for the batch, not a per-element ``where``). Every step also reports whether
it could be trusted; the first failed step of each trajectory is kept in the carry and comes back as
``Trajectory.ok`` and ``Trajectory.failed_at``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import _events, _route
from ._checks import (
    check_dt,
    check_input_width,
    check_output_size,
    check_save_every,
    check_state,
    check_states,
    check_steps,
    check_structure,
    check_time,
    check_time_grid,
)
from ._constraints import on_surface
from ._fastmath import has_fast_path
from ._integrators import get_integrator
from ._motion import solve
from ._problem import Problem, forces_take_input, make_problem, program_facts, with_input
from ._progress import NoProgressMeter, as_progress_meter
from ._pytree import combine, is_batched, is_reverse, is_tracer, partition
from ._system import System
from ._trajectory import Trajectory

__all__ = ["simulate"]


def _scan_steps(step, carry, n: int, chunk: int | None):
    """Apply ``step`` ``n`` times. With ``chunk``, steps run in checkpointed chunks of ``chunk`` steps, so reverse
    mode stores one state per chunk plus one chunk's intermediates instead of every step's."""

    def body(c, _):
        return step(c), None

    if n == 1:  # a loop of one trip would cost a loop's overhead per step (and twice that under grad)
        return step(carry)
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


def _routed(data, static, q, qdot, t) -> Problem:
    """The problem, its route decided for one state shaped like a batch element of ``q``."""
    return combine(data, static).routed(q[0], qdot[0], t)


@functools.partial(jax.jit, static_argnames=("static", "integrator"))
def _init(data, q0, qdot0, t0, *, static, integrator):
    problem = _routed(data, static, q0, qdot0, t0)
    return jax.vmap(lambda q, v: integrator.init(problem, q, v, t0))(q0, qdot0)


def _knot(U, k, hold: int):
    """The input held over global step ``k``: row ``k // hold`` of ``U`` (``(K, k)`` shared, or ``(B, K, k)`` one
    sequence per trajectory), by integer step count, so that every stage of a step (and a step that ends on a knot
    boundary) reads its own knot, never the next one. The index is an integer, not a function of ``t``.

    ``U`` stays one array that the loop indexes (``dynamic_slice``) rather than a per-step copy: measured, the
    reverse pass of a 2000-step scan costs the same at K = 10 and K = 2000 knots (XLA turns the transposed slice
    into an in-place update of ``U``'s cotangent), and the per-step inputs never take ``steps × B × k`` memory."""
    if U is None:
        return None
    return jax.lax.dynamic_index_in_dim(U, k // hold, axis=U.ndim - 2, keepdims=False)


@functools.partial(
    jax.jit, static_argnames=("static", "integrator", "steps", "save_every", "plan", "mesh", "hold", "ev_static")
)
def _run(
    data,
    state,
    failed,
    k0,
    t0,
    dt,
    U,
    ev_data=None,
    rec=None,
    *,
    static,
    integrator,
    steps,
    save_every,
    plan,
    mesh,
    hold,
    ev_static=None,
):
    """``steps`` steps of the batch from ``state`` at step ``k0``; returns the final ``state``, ``failed`` (the
    1-based step of each element's first failure, ``-1`` while none) and the ``steps // save_every`` saves.
    ``U``: the controls (``None``, ``(K, k)`` or ``(B, K, k)``), knot ``j`` held over the ``hold`` steps from
    ``j · hold``. ``ev_data``/``ev_static``: the events (partitioned), ``rec`` their carried record
    (``_events.empty_record``), both ``None`` without events: the program is then the one without events.

    With a ``mesh``, the batch axis is split over its devices (``shard_map``): each device integrates its own
    trajectories with the same per-element program, so the results are those of one device.
    """
    local = functools.partial(
        _run_local,
        static=static,
        integrator=integrator,
        steps=steps,
        save_every=save_every,
        plan=plan,
        hold=hold,
        ev_static=ev_static,
    )
    if mesh is None:
        return local(data, state, failed, k0, t0, dt, U, ev_data, rec)
    split, same = PartitionSpec(_BATCH), PartitionSpec()
    return jax.shard_map(
        local,
        mesh=mesh,
        in_specs=(same, split, split, same, same, same, split if U is not None and U.ndim == 3 else same, same, split),
        out_specs=(split, split, split, split, split),
        check_vma=False,
    )(data, state, failed, k0, t0, dt, U, ev_data, rec)


def _columns(x) -> tuple:
    return tuple(x[:, i] for i in range(x.shape[-1]))


# A step whose state grows by more than this factor is flagged as a runaway. The size of a state is
# ``max|q| + |dt| max|q̇|``, in units of q. A resolved step changes it by a factor of a few at most (free flight
# from q = 0 doubles it; a force switched on as tᵖ from rest grows it by about 2ᵖ⁺²/(p + 3) in the second step);
# RK4 outside its stability interval multiplies it by about (ω dt)⁴/24 per step: 4·10⁶ for ω dt = 100, flagged
# at the first step instead of ~50 steps later at overflow. Physically unstable motion grows as e^{λ dt} per step:
# 10³ is λ dt ≈ 7. A state of size 0 (at rest at q = 0) has nothing to compare with. Checked here, on the observed
# states before and after each step, so that it holds for every integrator alike (benchmarks/bench_runaway.py:
# within noise on the double pendulum's fast loop).
_GROWTH = 1e3


def _amax(x):
    """Per batch element, ``max |x|`` over the coordinates: ``x`` is ``(B, n)``, or a tuple of ``(B,)`` columns."""
    cols = [jnp.abs(c) if isinstance(x, tuple) else jnp.max(jnp.abs(c), axis=-1) for c in jax.tree_util.tree_leaves(x)]
    return functools.reduce(jnp.maximum, cols)


def _ran_away(before, after, dt):
    """``(B,)``: whether each element's state grew more than ``_GROWTH``-fold in the step (see above)."""
    size0 = _amax(before[0]) + jnp.abs(dt) * _amax(before[1])
    return (_amax(after[0]) > _GROWTH * size0) & (size0 > 0)


def _all_finite(x):
    """Per batch element: every entry of ``x`` (``(B, n)``, or a tuple of ``(B,)``) is finite."""
    if isinstance(x, tuple):
        return functools.reduce(jnp.logical_and, [jnp.isfinite(c) for c in x])
    return jnp.all(jnp.isfinite(x), axis=-1)


def _run_local(
    data, state, failed, k0, t0, dt, U, ev_data, rec, *, static, integrator, steps, save_every, plan, hold, ev_static
):
    # the route (``_route.decide``) is already in the problem: its route, fast_math and staged
    problem = combine(data, static)
    events = None if ev_static is None else combine(ev_data, ev_static)
    # With the fast sin/cos the batch is carried as one (B,) array per coordinate (see ``_entries``): measured on
    # the double pendulum, that layout is what lets XLA vectorize the polynomials (1.8× faster than (B, n) rows),
    # while with XLA's own sin/cos calls the (B, n) layout is faster (1.8×), so each route keeps its best layout
    entrywise = plan.columns
    if entrywise:
        state = jax.tree_util.tree_map(_columns, state)
    step = _step(problem, integrator, events, t0, dt, U, hold)
    if plan.remat:
        # reverse mode then recomputes each step next to its transpose instead of storing the step's
        # intermediates: faster on CPU (``_route``), and a segment costs its carries only
        step = jax.checkpoint(step)
    save = _save(problem, integrator, step, t0, dt, save_every, plan.chunk, entrywise)
    (k, state, failed, rec), (qs, vs) = _scan_saves(save, (k0, state, failed, rec), steps // save_every, plan.block)
    if entrywise:
        state = _stack_state(state)
    # saves come out as (S, B, n): batch first, as Trajectory has it
    return state, failed, jnp.swapaxes(qs, 0, 1), jnp.swapaxes(vs, 0, 1), rec


def _step(problem: Problem, integrator, events, t0, dt, U, hold: int | None) -> Callable:
    """The loop's step of the batch, ``(k, s, failed, rec) -> (k + 1, s', failed', rec')``: the integrator's step
    from ``t = t0 + k dt`` with knot ``k // hold`` of ``U`` held over it, redone exactly where the fast sin/cos
    failed, cut at the events' crossings, and each element's first failed step (non-finite, not converged, run
    away) kept in ``failed`` (1-based, ``-1`` while none)."""
    exact = problem.replace(fast_math=False, staged=False)

    def step(carry):
        k, s, failed, rec = carry
        t = t0 + k * dt
        u = _knot(U, k, hold)
        s_new, good = _advance(integrator, problem, s, t, dt, u)
        if problem.fast_math:
            # the fast sin/cos give NaN outside their range: redo the whole batch's step exactly, under one
            # batch-level cond, when an element that has not failed before came out non-finite
            redo = jnp.any(~good & (failed < 0))
            s_new, good = jax.lax.cond(redo, lambda: _advance(integrator, exact, s, t, dt, u), lambda: (s_new, good))
        if events is not None:
            s_new, good, rec = _cut_at_events(integrator, problem, events, s, s_new, good, t, t0, dt, u, rec)
        good = good & ~_ran_away(_sides(integrator, problem, s), _sides(integrator, problem, s_new), dt)
        failed = jnp.where((failed < 0) & ~good, k + 1, failed)
        return k + 1, s_new, failed, rec

    return step


def _advance(integrator, prob: Problem, s, t, dt, u):
    """The integrator's step of the batch ``s`` from ``t`` along ``d/dt ∂L/∂q̇ − ∂L/∂q = Q(q, q̇, t)`` (with the
    constraints' forces), and whether each element's step can be trusted (it converged and came out finite).
    With controls, ``Q(q, q̇, t, u)`` at the step's input ``u`` (``(k,)`` shared, ``(B, k)`` one row per element),
    bound into the problem for the whole step (``with_input``)."""
    if u is None:
        s, ok = jax.vmap(lambda x: integrator.step(prob, x, t, dt))(s)
    elif u.ndim == 1:
        s, ok = jax.vmap(lambda x: integrator.step(with_input(prob, u), x, t, dt))(s)
    else:
        s, ok = jax.vmap(lambda x, ui: integrator.step(with_input(prob, ui), x, t, dt))(s, u)
    q, v = jax.vmap(lambda x: integrator.observe(prob, x))(s)
    return s, ok & _all_finite(q) & _all_finite(v)


def _sides(integrator, problem: Problem, s):
    """``(q, q̇)`` of the batch ``s`` in the state's own layout: ``(B, n)`` arrays, or ``(B,)`` columns on the entry
    route."""
    return jax.vmap(lambda x: integrator.observe(problem, x))(s)


def _where(mask, a, b):
    """Per trajectory, ``a`` where ``mask`` (``(B,)``) else ``b``, on ``(B, n)`` rows and ``(B,)`` columns alike."""

    def pick(a, b):
        return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)

    return jax.tree_util.tree_map(pick, a, b)


def _cut_at_events(integrator, problem: Problem, events, s, s_new, good, t, t0, dt, u, rec):
    """The step from ``s`` at ``t`` to ``s_new`` redone for the trajectories whose guards crossed in it
    (``_events.cut_compacted``), under one batch-level cond: a step in which no guard fires costs two guard
    evaluations per trajectory. Returns the step's state, whether it can be trusted, and the events' record."""
    # the array route: the located steps are few, and the entry route's fused programs would multiply the
    # compile time by the locator's many traced steps
    arrays = problem.replace(fast_math=False, staged=False).replace(route="arrays")
    stopped = rec[7]
    s_new = _where(stopped, s, s_new)
    g0 = jax.vmap(lambda x: _events.guards(events, x, t))(s)
    g1 = jax.vmap(lambda x: _events.guards(events, x, t + dt))(s_new)
    crossing = jax.vmap(lambda a, b: _events.fired(events, a, b))(g0, g1)
    # a run that starts on a guard (a stride map, just after an impact) leaves it without firing it
    crossing = crossing & ~((jnp.round((t - t0) / dt) == 0) & _events.on_guard(g0))
    fire = jnp.any(crossing, axis=-1) & ~stopped

    def handle():
        def step_of(prob, x, t, h):
            # the search's steps with their stages in a loop: a quarter of the program, which the locator traces
            # about ten times (compass gait, one trajectory, the CLI's run: 18.3 -> 8.6 s; the elbow stop at
            # 4096 x 1000: first call 21-31 -> 17-19 s, the run the same, 0.60-0.65 s, load 1.3-1.6)
            return integrator.step(prob, x, t, h, stages_in_loop=True)[0]

        x_ev, rec_ev = _events.cut_compacted(
            lambda ui: arrays if ui is None else with_input(arrays, ui),
            events,
            step_of,
            s,
            t,
            dt,
            u,
            None if u is None or u.ndim == 1 else 0,
            rec,
            fire,
        )
        return _where(fire, x_ev, s_new), rec_ev

    # checkpointed: under reverse mode a cond stores the residuals of both branches, the untaken one's as zeros, so
    # the search's (the compacted passes, the record) were written on every step, fired or not; checkpointed, they
    # are its inputs, and a step that fires recomputes its search on the way back. Measured (1024 double pendulums,
    # 300 steps, a guard that never fires, load 1): the gradient 1.14 -> 0.14 s (8x), 21.7 -> 5.4 x its forward run
    # (5.0-5.7 x without events); with the elbow stop 1.75 -> 1.50 s
    s_new, rec = jax.lax.cond(jnp.any(fire), jax.checkpoint(handle), lambda: (s_new, rec))
    q, v = _sides(integrator, problem, s_new)
    return s_new, good & _all_finite(q) & _all_finite(v), rec


def _save(problem: Problem, integrator, step, t0, dt, save_every: int, chunk: int | None, entrywise: bool):
    """The body of the scan over saves: ``save_every`` steps (checkpointed in chunks of ``chunk``), then the saved
    ``(q, q̇)`` as ``(B, n)`` rows, and with holonomic constraints the drift check of the saved state."""

    def save(carry, _):
        k, s, failed, rec = _scan_steps(step, carry, save_every, chunk)
        q, v = jax.vmap(lambda x: integrator.observe(problem, x))(s)
        if entrywise:
            q, v = jnp.stack(q, axis=-1), jnp.stack(v, axis=-1)
        if problem.constraints is not None:
            # the constraint drift is checked at every save (once per save, not per step: the drift of a
            # projecting integrator does not come and go between saves)
            held = jax.vmap(lambda x: on_surface(problem, x, t0 + k * dt))(q)
            failed = jnp.where((failed < 0) & ~held, k, failed)
        return (k, s, failed, rec), (q, v)

    return save


def _stack_state(state):
    """The inverse of the per-coordinate split: every tuple of ``(B,)`` columns back to one ``(B, n)`` array."""
    return jax.tree_util.tree_map(
        lambda cols: jnp.stack(cols, axis=-1),
        state,
        is_leaf=lambda x: isinstance(x, tuple) and not any(isinstance(c, tuple) for c in x),
    )


@functools.partial(jax.jit, static_argnames=("static", "save_every", "batch", "hold", "first"))
def _finish(data, q_parts, v_parts, failed, t0, dt, U, *, static, save_every, batch, hold, first):
    """The saves joined into a ``Trajectory`` (multipliers and failure report included) in one compiled call:
    done op by op, this post-processing cost a fresh process more than a short run itself."""
    B = math.prod(batch)
    qs = jnp.concatenate(q_parts, axis=1)[:B]
    vs = jnp.concatenate(v_parts, axis=1)[:B]
    failed = failed[:B]
    S, n = qs.shape[1], qs.shape[2]
    # saved index i is the state after step first + i · save_every
    steps_at = first + jnp.arange(S) * save_every
    ts = t0 + dt * steps_at.astype(qs.dtype)
    problem = combine(data, static).replace(fast_math=False, staged=False)
    lam = None
    if problem.constrained:
        problem = problem.routed(qs[0, 0], vs[0, 0], ts[0])
        if U is None:
            over_batch = jax.vmap(lambda q, v, t: solve(problem, q, v, t)[1], in_axes=(0, 0, None))
            lam = jax.vmap(over_batch, in_axes=(1, 1, 0), out_axes=1)(qs, vs, ts)
        else:
            # the multipliers of a saved state are those of the step that starts there (the last knot at the end)
            knots = jnp.minimum(steps_at // hold, U.shape[-2] - 1)
            us = U[knots] if U.ndim == 2 else U[:B][:, knots]
            axis = None if U.ndim == 2 else 0
            over_batch = jax.vmap(
                lambda q, v, t, u: solve(with_input(problem, u), q, v, t)[1], in_axes=(0, 0, None, axis)
            )
            lam = jax.vmap(over_batch, in_axes=(1, 1, 0, 0 if U.ndim == 2 else 1), out_axes=1)(qs, vs, ts, us)
        lam = lam.reshape(*batch, S, lam.shape[-1])
    # the first save at or after the failed step (the first save, for a failure in the transient)
    failed_at = jnp.where(failed < 0, -1, jnp.maximum(0, failed - first + save_every - 1) // save_every)
    return Trajectory(
        ts,
        qs.reshape(*batch, S, n),
        vs.reshape(*batch, S, n),
        lam,
        (failed < 0).reshape(batch),
        failed_at.reshape(batch),
    )


_BATCH = "batch"
# ``_route.decide``'s forced choices (``{"route": "arrays"}``): set by benchmarks/workloads.py and tests only
_FORCED: dict = {}
_LANES = 8
# Fewer trajectories than this per device are run on one device: the split would only add a copy.
_MIN_PER_DEVICE = 16


def _batch_mesh(B: int, devices, traced: bool) -> Mesh | None:
    """The 1-D mesh the batch is split over: every local device (or ``devices``) when the batch is large enough
    and the run is not itself traced (inside an outer ``jit`` the caller decides the placement)."""
    if traced or devices is False:
        return None
    devs = jax.local_devices() if devices is None or devices is True else list(devices)
    if len(devs) < 2 or (devices is None and B < _MIN_PER_DEVICE * len(devs)):
        return None
    return Mesh(np.asarray(devs), (_BATCH,))


@dataclasses.dataclass(frozen=True)
class FromStep:
    """``save_from`` given as the step index of the first save (``jl.sweep`` resolves the time once, outside its
    compiled call, where ``t0`` and ``dt`` are traced)."""

    step: int


def save_grid(save_from, t0, dt, steps: int, save_every) -> tuple[int, int]:
    """``(first, n_saves)`` for ``save_from``: ``first`` the first step ``k`` whose grid time ``t0 + k dt`` is
    ``≥ save_from`` (a time within ``10⁻⁹`` steps of a grid time counts as that grid time, so that ``save_from=1.0``
    with ``dt=0.01`` is step 100, not 101 by rounding), then ``n_saves`` saves every ``save_every`` steps up to
    ``steps``. ``save_every`` need not divide ``steps``: the run ends at the last save."""
    if not isinstance(save_every, (int, np.integer)) or isinstance(save_every, bool) or save_every < 1:
        raise ValueError(f"save_every must be a positive integer, got {save_every!r}")
    if isinstance(save_from, FromStep):
        return save_from.step, (steps - save_from.step) // int(save_every)
    if is_tracer(save_from, t0, dt):
        raise ValueError("save_from needs concrete save_from, t0 and dt (it decides how many states are stored)")
    if isinstance(save_from, (str, bytes, bool, np.bool_)):
        # float('0.5') and float(True) would pass: a time is a number, and a switch is not a time
        kind = type(save_from).__name__
        raise ValueError(f"save_from must be a finite real number (a time), got {save_from!r} ({kind})")
    try:
        ts = float(save_from)
    except (TypeError, ValueError):
        raise ValueError(f"save_from must be a finite real number (a time), got {save_from!r}") from None
    if not math.isfinite(ts):
        raise ValueError(f"save_from must be finite, got {save_from!r}")
    t0, dt = float(t0), float(dt)
    end = t0 + steps * dt
    x = (ts - t0) / dt
    first = 0 if x <= 0 else (round(x) if abs(x - round(x)) <= 1e-9 * max(1.0, abs(x)) else math.ceil(x))
    if first > steps:
        raise ValueError(
            f"save_from={save_from!r} is beyond the end of the run (t0 + steps·dt = {end:g}): nothing would be saved"
        )
    return first, (steps - first) // int(save_every)


def _check_controls(controls, steps: int, dtype):
    """``controls`` as an array ``(..., K, k)`` of the state's dtype, with ``K`` dividing ``steps``; finite where
    concrete. Returns ``(U, hold)``, ``hold = steps // K`` the steps each knot is held over."""
    try:
        U = jnp.asarray(controls)
    except (TypeError, ValueError) as e:  # ValueError: a ragged list
        first = str(e).splitlines()[0]
        raise ValueError(f"controls must be an array of numbers of shape (K, k) or (..., K, k): {first}") from None
    if not (jnp.issubdtype(U.dtype, jnp.floating) or jnp.issubdtype(U.dtype, jnp.integer)):
        raise ValueError(f"controls must be real numbers, got dtype {U.dtype}")
    if U.ndim < 2 or 0 in U.shape:
        raise ValueError(
            f"controls must have shape (K, k) (K knots of k inputs) or (..., K, k) with batch axes, got {U.shape}"
        )
    K = U.shape[-2]
    if steps % K:
        raise ValueError(
            f"steps={steps} must be a multiple of the number of control knots K={K} (controls shape {U.shape}): "
            "each knot is held over a whole number of steps"
        )
    if not is_tracer(U) and not np.all(np.isfinite(np.asarray(U))):
        raise ValueError("controls contains non-finite values (NaN or inf)")
    return U.astype(dtype), steps // K


def _check_forces_input(problem: Problem, q, qdot, t, u) -> None:
    """Refuse forces whose signature does not match ``controls``: ``Q(q, qdot, t, u)`` with, ``Q(q, qdot, t)``
    without (decided by a trial trace, ``_problem.forces_take_input``)."""
    takes = forces_take_input(problem, q, qdot, t, u)
    if u is not None and takes is None:
        raise ValueError("controls= needs forces Q(q, qdot, t, u) that take the input: pass forces= (or a System's)")
    if u is not None and not takes:
        raise ValueError(
            "controls= was given, but the forces take no input: they accept Q(q, qdot, t) and not "
            "Q(q, qdot, t, u). Write the forces as Q(q, qdot, t, u) with u the (k,) input row"
        )
    if u is None and takes:
        raise ValueError(
            "the forces take an input (Q(q, qdot, t, u) and not Q(q, qdot, t)), but no controls= were given: "
            "pass controls=U, shape (K, k), knot j held over steps j·steps/K … (j+1)·steps/K − 1"
        )
    if u is not None:
        check_input_width(problem.forces, q, qdot, t, u)


def _pad(x, B_pad: int):
    # copies of the last trajectory: valid states, whose discarded results stay finite
    B = x.shape[0]
    return x if B_pad == B else jnp.concatenate([x, jnp.repeat(x[-1:], B_pad - B, axis=0)])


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
    solver: str = "cholesky",
    checkpoint=None,
    check: bool = True,
    progress=None,
    max_output_bytes: int | None = None,
    devices=None,
    fast_math: bool | None = None,
    controls=None,
    save_from=None,
    events=None,
    max_events: int = _events.MAX_EVENTS,
) -> Trajectory:
    """Integrate the Euler–Lagrange equations of ``L`` from ``(q0, q̇0)`` at ``t0`` for ``steps`` steps of ``dt``.

    Args:
      L: a Lagrangian ``L(q, qdot, t)`` or a ``jl.System`` (whose constraints and forces are the defaults).
      q0, qdot0: ``(..., n)``; leading axes are a batch of independent initial conditions.
      dt: step, positive and finite. steps: number of steps (≥ 1). t0: initial time.
      method: ``"rk4"``, ``"variational"`` or an integrator instance (``jl.RK4(...)``, ``jl.Variational(...)``).
      constraints: holonomic ``C(q, t) -> (m,)``. forces: ``Q(q, qdot, t) -> (n,)``, or ``Q(q, qdot, t, u)``
        with ``controls``.
      velocity_constraints: nonholonomic ``D(q, qdot, t) -> (k,)``, affine in ``qdot``; ``"rk4"`` only.
      save_every: keep every ``save_every``-th state (must divide ``steps``, except with ``save_from``).
      solver: how ``M q̈ = f`` is solved: ``"cholesky"`` (default; symmetric positive definite ``M``), ``"lu"``
        (any invertible ``M``), ``"pinv"`` (least squares).
      checkpoint: reverse-mode (``jax.grad``, ``jax.vjp``) memory against time. ``None`` (default): each step is
        recomputed next to its transpose instead of storing its intermediates, and the run is cut into segments of
        ``√steps`` steps, one state per segment kept, recomputing one segment at a time (peak memory ``∝ √steps``
        beyond the saved outputs, for one extra forward pass); while the carried states of the whole run fit in
        4 MB (one double pendulum: 1.3·10⁵ steps), a batch of 16 or more trajectories, or a run whose ``L`` or
        forces look up a table by a traced index, keeps one state per step in one flat scan instead (not with
        holonomic ``constraints``). ``True``: the segments always; an int ``c``: segments of ``c`` steps.
        ``False``: store every step's intermediates (memory ``∝ steps``). Measured (``benchmarks/workloads.py``,
        near idle): the default is the fastest or within noise of it on every gradient row; the segments run one
        double pendulum 1.5–2.6× faster than the flat scan at 1000 steps, the flat scan the swing-up (a table
        looked up by ``t``) 1.4× faster; ``False`` is 1.1–8× slower (XLA:CPU stores a step's many small
        intermediates more slowly than it recomputes them).
      check: validate concrete inputs (shapes, finiteness, mass matrix, constraints) before running. Values that
        are traced (under ``jit``/``grad``/``vmap``, or closed over by ``L``) are skipped, never an error.
      progress: ``None``/``False`` (default), ``True`` for a tqdm bar, or a meter (``jl.TqdmProgressMeter(...)``):
        the run is then split into a few equal chunks and the meter told after each.
      max_output_bytes: refuse up front (``ValueError``) a run whose saved states need more memory than this;
        default half the physical memory.
      devices: where the batch runs. ``None`` (default): split over every local device when there are several and
        at least 16 trajectories per device (on a CPU, ``jax.config.update("jax_num_cpu_devices", os.cpu_count())``
        before any computation gives one device per core); ``False``: one device; a list of devices: those.
        The per-trajectory results do not depend on the split.
      fast_math: evaluate the ``sin``/``cos`` of ``L`` and the forces (on the scalar-entry route, small systems) by
        plain-``jnp`` polynomials within 1 ulp of ``jnp.sin``/``jnp.cos`` (``_fastmath``), several times cheaper
        than XLA:CPU's float64 calls. A step in which one of them is out of range (``|x| > 10⁶``, NaN, inf) is redone
        exactly for the whole batch. ``None`` (default): on for float64 (and float32, with x64 on) on a CPU for
        batches of at least 16 trajectories per device, also under ``jit``, ``grad`` and ``jvp``; off for smaller
        batches (there the per-step redo and staging cost more than the polynomials save, and a gradient whose
        forces look up a table by ``t`` takes the array route) and under an outer ``vmap`` (as in ``jl.fit`` and
        ``jl.sweep``). ``True``: on wherever the scalar-entry route can take ``L`` (under ``grad`` too);
        ``False``: off. The whole decision is the table in ``jaxlagrange/_route.py``.
      controls: a piecewise-constant input ``U``, shape ``(K, k)`` (``K`` knots of ``k`` inputs, shared by the
        batch) or ``(..., K, k)`` (batch axes, broadcast against those of ``q0``). ``steps`` must be a multiple of
        ``K``: knot ``j`` is held over the whole steps ``j·steps/K … (j+1)·steps/K − 1``, so every stage of an RK4
        step and every substep of a variational step sees the same ``u`` (a zero-order hold, as a DAC does, and
        RK4 keeps its order on each interval). The forces then take the input, ``Q(q, qdot, t, u) -> (n,)``; a
        System's forces may have either signature, and the one that traces with the shapes given (a trial trace
        by ``jax.eval_shape``) must match whether ``controls`` is passed, else ``ValueError``; so must ``k``, where
        the forces declare their width (``input_width``: a robot's after ``with_actuators``), and ``U`` may have no
        column that the forces' trial trace on the first row fails on or never reads. Differentiable in ``U`` in
        reverse and forward mode, with the same checkpointed memory bound.
      save_from: a time ``t_s``: nothing before it is stored. The steps up to the first grid time
        ``t0 + k dt ≥ t_s`` run in a loop without outputs (the transient costs no memory, also in reverse mode
        beyond its checkpoints), the first save is that state and the next ones follow every ``save_every`` steps
        (which then need not divide ``steps``: the run ends at the last save). ``Trajectory.t`` gives the saved
        times; ``failed_at`` is 0 for a failure in the transient.
      events: a list of ``jl.Event``, guards with a reset or a restitution (default: a System's own ``events``);
        ``method="rk4"`` only, without ``constraints``. A step in which a guard crosses zero in its direction is
        cut there: the event time is the root of the guard along RK4's own step of length ``τ`` (Newton, with
        the exact implicit-function derivative), the reset is applied and the rest of the step integrated, up to
        8 events per step (more is flagged as Zeno, ``events.zeno``). A terminal event stops the trajectory: the
        later saves hold the post-reset state. See the concept page "Events and impacts".
      max_events: the slots of ``Trajectory.events`` per trajectory (default 32); more events are counted and
        flagged (``events.overflow``), not kept.

    Returns:
      ``Trajectory(t (S,), q (..., S, n), qdot (..., S, n), multipliers (..., S, m) or None, ok (...),
        failed_at (...))``, ``S = steps // save_every + 1`` (with ``save_from``:
        ``(steps − k_s) // save_every + 1``), in the dtype of ``q0``/``qdot0``. A trajectory whose state went
        non-finite, whose implicit step did not converge or whose constraints drifted off tolerance has
        ``ok = False``; ``jl.raise_if_failed(traj)`` turns that into an error. With ``events``, ``traj.events``
        is a ``jl.EventRecord`` (``t (..., K)``, ``q``, ``qdot``, ``qdot_before`` ``(..., K, n)``,
        ``which (..., K)``, ``count``, ``overflow``, ``zeno``, ``stopped`` ``(...)``), else ``None``.
    """
    # the stages: check and normalize the inputs, decide the route, place the batch (the step itself is built
    # inside the compiled loop, ``_step``), run the loop, assemble the Trajectory
    problem, integrator, events = _resolve(
        L, method, constraints, forces, velocity_constraints, solver, fast_math, events
    )
    x = _normalize(q0, qdot0, dt, steps, t0, save_every, save_from, controls)
    max_events = _check_inputs(problem, events, x, check, max_output_bytes, max_events)
    problem, plan, route_of, mesh, traced, batched = _decide(problem, integrator, x, devices, fast_math, checkpoint)
    qf, vf, U, rec = _place(problem, events, x, mesh, batched, max_events)
    data, static, failed, rec, qs, vs = _loop(
        problem, integrator, events, x, qf, vf, U, rec, mesh, plan, route_of, progress, traced
    )
    traj = _finish(
        data,
        qs,
        vs,
        failed,
        x.t0,
        x.dt,
        U,
        static=static,
        save_every=x.save_every,
        batch=x.batch,
        hold=x.hold,
        first=x.first,
    )
    return traj if rec is None else traj._replace(events=_events.finish_record(rec, math.prod(x.batch), x.batch))


class _Inputs(NamedTuple):
    """``simulate``'s inputs, checked and normalized: the batch flattened to ``qf``, ``vf`` ``(B, n)`` (``batch`` its
    shape), ``t0`` and ``dt`` in their ``dtype``, the saves (the first after step ``first``, then ``n_saves`` more
    every ``save_every`` steps), the controls ``U`` (``None``, ``(K, k)`` or ``(B, K, k)``, each knot held over
    ``hold`` steps), and ``rows``: one state ``(q, q̇)`` and one input row (or ``None``) to trace the problem with."""

    qf: Any
    vf: Any
    batch: tuple
    dtype: Any
    t0: Any
    dt: Any
    steps: int
    save_every: int
    first: int
    n_saves: int
    U: Any
    hold: int | None
    rows: tuple


def _resolve(L, method, constraints, forces, velocity_constraints, solver, fast_math, events):
    """The problem (``make_problem``), the integrator and the events (a System's own by default), refused where
    they do not go together."""
    problem = make_problem(L, constraints, forces, velocity_constraints, solver)
    integrator = get_integrator(method)
    if fast_math not in (None, True, False):
        raise ValueError(f"fast_math must be None, True or False, got {fast_math!r}")
    if problem.velocity_constraints is not None and not integrator.velocity_constraints:
        raise ValueError(
            f"velocity (nonholonomic) constraints need method='rk4': {type(integrator).__name__} handles holonomic "
            "constraints only"
        )
    if events is None and isinstance(L, System) and L.events:
        events = L.events  # a System's own events, as its constraints and forces
    events = _events.as_events(events)
    if events is not None:
        _events.refuse_events(integrator, problem)
    return problem, integrator, events


def _normalize(q0, qdot0, dt, steps, t0, save_every, save_from, controls) -> _Inputs:
    """The states, time grid, saves and controls checked, and the batch (broadcast against the controls' batch
    axes) flattened to ``(B, n)``."""
    steps = check_steps(steps)
    q0, qdot0, dtype = check_states(q0, qdot0)
    check_dt(dt, dtype)
    check_time(t0)
    check_time_grid(t0, dt, steps, dtype)
    if save_from is None:
        save_every = check_save_every(save_every, steps)
        first, n_saves = 0, steps // save_every
    else:
        first, n_saves = save_grid(save_from, t0, dt, steps, save_every)
    U, hold = (None, None) if controls is None else _check_controls(controls, steps, dtype)
    if U is not None and U.ndim > 2:
        try:
            shape = np.broadcast_shapes(q0.shape[:-1], U.shape[:-2])
        except ValueError:
            raise ValueError(
                f"the batch axes of controls {U.shape[:-2]} (shape {U.shape}) and of q0 {q0.shape[:-1]} do not "
                "broadcast"
            ) from None
        q0, qdot0 = (jnp.broadcast_to(x, (*shape, q0.shape[-1])) for x in (q0, qdot0))
        U = jnp.broadcast_to(U, (*shape, *U.shape[-2:])).reshape(math.prod(shape), *U.shape[-2:])
    batch, n = q0.shape[:-1], q0.shape[-1]
    B = math.prod(batch)
    qf, vf = q0.reshape(B, n), qdot0.reshape(B, n)
    t0 = jnp.asarray(t0, dtype)
    dt = jnp.asarray(dt, dtype)
    # one state and one input row for the checks and the route, which only trace them (their shapes and dtypes
    # matter, not their values): NumPy zeros where nothing is traced, as an eager slice costs a dispatch each
    rows = tuple(
        None if x is None else x.reshape(-1, x.shape[-1])[0] if is_tracer(x) else np.zeros(x.shape[-1:], x.dtype)
        for x in (qf, vf, U)
    )
    return _Inputs(qf, vf, batch, dtype, t0, dt, steps, save_every, first, n_saves, U, hold, rows)


def _check_inputs(problem: Problem, events, x: _Inputs, check: bool, max_output_bytes, max_events) -> int:
    """The problem traced on one state (forces against the controls, structure), the output's size, the events,
    and with ``check`` the concrete states' values. Returns ``max_events``, checked."""
    q_row, v_row, u_row = x.rows
    B, n = x.qf.shape
    _check_forces_input(problem, q_row, v_row, x.t0, u_row)
    m = check_structure(problem if x.U is None else with_input(problem, u_row), q_row, v_row, x.t0)
    check_output_size(B, x.n_saves + 1, n, m if problem.constrained else 0, x.dtype, max_output_bytes, x.save_every)
    if events is not None:
        max_events = _events.check_max_events(max_events, B, n, x.dtype, max_output_bytes)
        _events.check_events(events, x.qf[0], x.vf[0], x.t0)
    if check:
        check_state(problem, x.qf, x.vf, x.t0)  # the structure was checked just above
    return max_events


def _decide(problem: Problem, integrator, x: _Inputs, devices, fast_math, checkpoint):
    """The route of the run (``_route.decide``, from what a trial trace of the problem found out): returns the
    problem with its route, fast_math and staging set, the plan of the saves' run (``None`` without saves),
    ``route_of(steps, save_every)`` for runs of other lengths, the mesh the batch is split over (or ``None``), and
    whether the run is traced (inside an outer ``jit``) and batched (under an outer ``vmap``)."""
    qf, vf, t0, dt, U = x.qf, x.vf, x.t0, x.dt, x.U
    q_row, v_row, u_row = x.rows
    B, n = qf.shape
    traced = is_tracer(qf, vf, t0, dt, U)
    batched = is_batched(qf, vf, t0, dt, problem, U)
    mesh = _batch_mesh(B, devices, traced)
    size, trig, lookup = program_facts(problem if U is None else with_input(problem, u_row), q_row, v_row, t0)
    workload = functools.partial(
        _route.Workload,
        batch=-(-B // (1 if mesh is None else mesh.size)),
        n=n,
        state_bytes=2 * n * jnp.dtype(x.dtype).itemsize,
        size=size,
        trig=trig,
        lookup=lookup,
        fast_dtype=has_fast_path(x.dtype) and jax.default_backend() == "cpu",
        reverse=is_reverse(qf, vf, t0, dt, problem, U),
        batched=batched,
        entrywise=integrator.entrywise,
        constrained=problem.constraints is not None,
    )

    def route_of(run_steps: int, every: int = x.save_every) -> _route.Route:
        return _route.decide(
            workload(steps=run_steps, save_every=every), fast_math=fast_math, checkpoint=checkpoint, **_FORCED
        )

    plan = route_of(x.n_saves * x.save_every) if x.n_saves else None
    decided = plan or route_of(max(x.first, 1))
    problem = problem.replace(
        route=decided.route, articulated=decided.articulated, fast_math=decided.fast_math, staged=decided.staged
    )
    return problem, plan, route_of, mesh, traced, batched


def _place(problem: Problem, events, x: _Inputs, mesh, batched: bool, max_events: int):
    """The batch ``qf``, ``vf`` (and per-trajectory controls) padded for the loop and split over the mesh's
    devices, and the events' empty record (``None`` without events)."""
    # Each device's share is padded to a multiple of _LANES when the fast polynomials run: XLA:CPU evaluates a
    # vectorized loop's remainder with scalar code that rounds differently (measured: the 19th of 19 trajectories
    # differed in the last bits from the same trajectory in a batch of 48), so without the padding a
    # trajectory's last bits would depend on the batch size and on the split over devices.
    per = _LANES if problem.fast_math and not batched else 1
    unit = per * (1 if mesh is None else mesh.size)
    B, n = x.qf.shape
    B_run = -(-B // unit) * unit
    qf, vf, U = _pad(x.qf, B_run), _pad(x.vf, B_run), x.U
    per_element = U is not None and U.ndim == 3
    if per_element:
        U = _pad(U, B_run)
    rec = None if events is None else _events.empty_record(B_run, max_events, n, x.dtype)
    if mesh is not None:
        split = NamedSharding(mesh, PartitionSpec(_BATCH))
        qf, vf = jax.device_put(qf, split), jax.device_put(vf, split)
        if per_element:
            U = jax.device_put(U, split)
        if rec is not None:
            rec = jax.device_put(rec, split)
    return qf, vf, U, rec


def _loop(problem: Problem, integrator, events, x: _Inputs, qf, vf, U, rec, mesh, plan, route_of, progress, traced):
    """The run, in compiled calls of ``_run``: the transient up to ``save_from`` (its last state the first save),
    then the saves, in a few equal chunks when a progress meter is told after each. Returns the problem's
    ``data`` and ``static``, the final ``failed`` and ``rec``, and the saved parts of ``q`` and ``q̇``."""
    meter = as_progress_meter(progress)
    n_saves, save_every = x.n_saves, x.save_every
    chunks = 1 if traced or isinstance(meter, NoProgressMeter) else max(1, min(meter.chunks, n_saves))
    per = _route.near_divisor(n_saves, max(1, n_saves // chunks))
    sizes = [per] * (n_saves // per) + ([n_saves % per] if n_saves % per else [])
    data, static = partition(problem)
    ev_data, ev_static = (None, None) if events is None else partition(events)
    state = _init(data, qf, vf, x.t0, static=static, integrator=integrator)
    failed = np.full((qf.shape[0],), -1, np.int32)  # NumPy: no dispatch until the first jitted call takes them
    k = np.zeros((), np.int32)
    qs, vs = [jnp.expand_dims(qf, 1)], [jnp.expand_dims(vf, 1)]

    def run(state, failed, k, rec, steps, every, plan):
        return _run(
            data, state, failed, k, x.t0, x.dt, U, ev_data, rec, ev_static=ev_static, static=static,
            integrator=integrator, steps=steps, save_every=every, plan=plan, mesh=mesh, hold=x.hold,
        )  # fmt: skip

    handle = None if chunks == 1 else meter.start(x.steps, f"{type(integrator).__name__} dt={float(x.dt):g}")
    try:
        if x.first:
            # the transient: one save of its last state, the steps in between in a scan with no outputs
            state, failed, q_c, v_c, rec = run(state, failed, k, rec, x.first, x.first, route_of(x.first, x.first))
            k = k + x.first
            qs, vs = [q_c], [v_c]
            if handle is not None:
                handle.update(int(k))
        for size in sizes:
            n = size * save_every
            state, failed, q_c, v_c, rec = run(
                state, failed, k, rec, n, save_every, plan if len(sizes) == 1 else route_of(n)
            )
            k = k + n
            qs.append(q_c)
            vs.append(v_c)
            if handle is not None:
                jax.block_until_ready(q_c)
                handle.update(int(k))
    finally:
        if handle is not None:
            handle.close()
    return data, static, failed, rec, tuple(qs), tuple(vs)
