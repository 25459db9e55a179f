"""``jl.sweep``: one simulation per parameter value, sharded across devices."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._checks import check_dt, check_initial_state, check_save_every, check_states, check_steps, check_time
from ._events import as_events
from ._problem import make_problem, with_input
from ._pytree import is_tracer
from ._simulate import FromStep, _check_controls, _check_forces_input, _pad, save_grid, simulate
from ._trajectory import Trajectory

_AXIS = "sweep"


def _leading(params) -> int:
    leaves = jax.tree_util.tree_leaves(params)
    if not leaves:
        raise ValueError("sweep: params has no array leaves to sweep over")
    sizes = set()
    for leaf in leaves:
        shape = jnp.shape(leaf)
        if len(shape) < 1:
            raise ValueError(
                "sweep: every leaf of params needs a leading axis of P values, but one leaf is a scalar "
                f"(shape {shape})"
            )
        sizes.add(shape[0])
    if len(sizes) != 1:
        raise ValueError(f"sweep: the leaves of params must share one leading size P, got sizes {sorted(sizes)}")
    return sizes.pop()


@functools.partial(jax.jit, static_argnames=("model", "mesh", "steps", "shared", "options", "treedef"))
def _sweep_run(leaves, q0, qdot0, t0, dt, U, *, model, mesh, steps, shared, options, treedef):
    opts = dict(options)
    spec = PartitionSpec(_AXIS)

    # the runs are vmapped over the parameter values, which L may hide in a closure: simulate could not tell
    opts.setdefault("fast_math", False)

    def one(leaves, q, v, u):
        L = model(jax.tree_util.tree_unflatten(treedef, leaves))
        tr = simulate(L, q, v, dt=dt, steps=steps, t0=t0, check=False, controls=u, **opts)
        return tr.q, tr.qdot, tr.multipliers, tr.ok, tr.failed_at, tr.events

    # the controls are swept along their leading axis when they have one ((P, K, k)), else shared ((K, k))
    u_axis = 0 if U is not None and U.ndim == 3 else None

    def local(leaves, q, v, u):
        axes = (0, None if shared else 0, None if shared else 0, u_axis)
        return jax.vmap(one, in_axes=axes)(leaves, q, v, u)

    q_spec = PartitionSpec() if shared else spec
    u_spec = PartitionSpec() if u_axis is None else spec
    f = jax.shard_map(
        local, mesh=mesh, in_specs=([spec] * len(leaves), q_spec, q_spec, u_spec), out_specs=spec, check_vma=False
    )
    return f(leaves, q0, qdot0, U)


def sweep(
    model: Callable[[Any], Callable],
    params,
    q0,
    qdot0,
    *,
    dt,
    steps: int,
    t0=0.0,
    devices=None,
    controls=None,
    **simulate_options,
) -> Trajectory:
    """Simulate ``model(p)`` for each of ``P`` parameter values ``p``, sharded across devices.

    ``params`` is a pytree whose every leaf has a leading axis of size ``P``; value ``i`` is
    ``tree_map(lambda x: x[i], params)``. The ``P`` runs are split over the devices along that axis (a 1-D
    ``jax.sharding.Mesh`` and ``jax.shard_map``): each device integrates its share, vmapped. ``P`` need not divide
    by the device count: the axis is padded internally (with copies of the last value) and the padding stripped.
    Each run is the same computation as ``jl.simulate(model(p), q0, qdot0, dt=dt, steps=steps, ...)``.

    Args:
      model: ``model(p) -> Lagrangian or jl.System`` for one value ``p`` (leaves without the leading axis). It must
        be hashable (a function, not a fresh lambda per call, to reuse the compiled sweep).
      params: pytree of arrays with leading axis ``P``.
      q0, qdot0: ``(n,)`` shared by all values, or ``(P, n)`` one initial state per value.
      dt, steps, t0: as in ``jl.simulate``. simulate_options: ``method``, ``constraints``, ``forces``, ``events``,
        ``save_every``, ``save_from``, ... passed on to ``jl.simulate`` (they must be hashable).
      devices: the devices to shard over; default ``jax.devices()``, i.e. every local device on one host.
        Each run uses XLA's own ``sin``/``cos`` unless ``fast_math=True`` is passed (see ``jl.simulate``).
      controls: as in ``jl.simulate`` (the forces then take ``u``): ``(K, k)`` shared by every value, or
        ``(P, K, k)``, one control sequence per value, swept along with ``params``. (To sweep control sequences
        alone, sweep a parameter that ``model`` ignores, or call ``jl.simulate`` with ``(P, K, k)`` controls.)

    Returns:
      ``Trajectory(t (S,), q (P, S, n), qdot (P, S, n), multipliers (P, S, m) or None)``; ``q``, ``qdot`` and
        ``multipliers`` are sharded along ``P`` over the devices.

    Several hosts: start the same program on every host and call ``jax.distributed.initialize()`` (with the
    coordinator address, process count and id, or nothing on a cluster JAX detects) before anything else. Then
    ``jax.devices()`` lists the devices of all hosts, and this same ``sweep`` call, made by every process with the
    same arguments, shards the ``P`` values across all of them (multi-controller JAX: each process computes its own
    shards). The results are global ``jax.Array``s; ``jax.experimental.multihost_utils.process_allgather(traj)``
    collects the whole trajectory on every host, or each process reads its own part through
    ``traj.q.addressable_shards``.
    """
    # the stages: check and normalize the inputs, check each value's problem, place the values on the devices,
    # run (or one simulate per value, for a model that cannot be traced), assemble the Trajectory
    steps = check_steps(steps)
    check = simulate_options.pop("check", True)
    P, q0, qdot0, dtype, shared, U, options, saves = _inputs(
        params, q0, qdot0, dt, steps, t0, controls, simulate_options
    )
    if check:
        # the checks of simulate, for every value: structure from the first, values (mass matrix, constraints)
        # for each one that is concrete; inside the sharded call below everything is a tracer
        _check_values(model, params, P, q0, qdot0, t0, dtype, shared, options, U)
    mesh, leaves, treedef, q0, qdot0, U = _place(params, P, q0, qdot0, U, shared, devices)
    try:
        out = _sweep_run(
            leaves,
            q0,
            qdot0,
            jnp.asarray(t0, dtype),
            jnp.asarray(dt, dtype),
            U,
            model=model,
            mesh=mesh,
            steps=int(steps),
            shared=shared,
            options=tuple(sorted(options.items())),
            treedef=treedef,
        )
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerBoolConversionError):
        # the model looks at a parameter's value (``if l <= 0: raise``), so it cannot run on traced values:
        # one simulate per value instead (it compiles once when the model keeps its parameters as data)
        return _one_by_one(model, params, P, q0, qdot0, t0, dt, steps, shared, options, U)
    return _trajectory(out, P, t0, dt, dtype, saves)


def _inputs(params, q0, qdot0, dt, steps: int, t0, controls, options: dict):
    """The sweep's inputs checked: ``(P, q0, qdot0, dtype, shared, U, options, (first, n_saves, save_every))``,
    ``shared`` whether one initial state serves every value, and ``options`` simulate's, with the events a tuple
    and ``save_from`` resolved to a step."""
    if options.get("events") is not None:
        # hashable (the options key the compiled sweep): a tuple of jl.Event
        options["events"] = as_events(options["events"])
    P = _leading(params)
    q0, qdot0, dtype = check_states(q0, qdot0)
    check_dt(dt, dtype)
    check_time(t0)
    save_every = options.get("save_every", 1)
    if options.get("save_from") is None:
        save_every = check_save_every(save_every, steps)
        first, n_saves = 0, steps // save_every
    else:
        first, n_saves = save_grid(options["save_from"], t0, dt, steps, save_every)
        # resolved here, where t0 and dt are concrete (inside the compiled sweep they are traced)
        options = dict(options, save_from=FromStep(first))
    U = None
    if controls is not None:
        U, _ = _check_controls(controls, steps, dtype)
        if U.ndim not in (2, 3) or (U.ndim == 3 and U.shape[0] != P):
            raise ValueError(f"sweep: controls must have shape (K, k) or (P, K, k) with P = {P}, got {U.shape}")
    if q0.ndim == 1:
        shared = True
    elif q0.ndim == 2 and q0.shape[0] == P:
        shared = False
    else:
        raise ValueError(f"q0 and qdot0 must have shape (n,) or (P, n) with P = {P}, got {q0.shape}")
    return P, q0, qdot0, dtype, shared, U, options, (first, n_saves, save_every)


def _place(params, P: int, q0, qdot0, U, shared: bool, devices):
    """The mesh over ``devices`` (default every device), and the parameters' leaves (with their ``treedef``), the
    initial states and the controls padded to a multiple of the device count (copies of the last value: valid
    parameters, whose discarded results stay finite) and placed along the mesh where they are swept."""
    devices = jax.devices() if devices is None else list(devices)
    mesh = Mesh(np.asarray(devices), (_AXIS,))
    P_pad = -(-P // len(devices)) * len(devices)
    leaves, treedef = jax.tree_util.tree_flatten(params)
    leaves = [_pad(jnp.asarray(x), P_pad) for x in leaves]
    if not shared:
        q0, qdot0 = _pad(q0, P_pad), _pad(qdot0, P_pad)
    if U is not None and U.ndim == 3:
        U = _pad(U, P_pad)
    if not is_tracer(leaves, q0, qdot0, U):
        # Place the inputs before the call: with several processes this builds the global arrays from the
        # (identical) host values, and on one host it avoids a resharding copy.
        split = NamedSharding(mesh, PartitionSpec(_AXIS))
        leaves = [jax.device_put(x, split) for x in leaves]
        if not shared:
            q0, qdot0 = jax.device_put(q0, split), jax.device_put(qdot0, split)
        if U is not None and U.ndim == 3:
            U = jax.device_put(U, split)
    return mesh, leaves, treedef, q0, qdot0, U


def _trajectory(out, P: int, t0, dt, dtype, saves) -> Trajectory:
    """The ``Trajectory`` of the sweep's outputs, the padding stripped, at the saved times
    ``t0 + dt (first + i · save_every)``."""
    qs, vs, lam, ok, failed_at, events = out
    first, n_saves, save_every = saves
    ts = jnp.asarray(t0, dtype) + jnp.asarray(dt, dtype) * (first + jnp.arange(n_saves + 1, dtype=dtype) * save_every)
    if qs.shape[0] != P:
        qs, vs, ok, failed_at = qs[:P], vs[:P], ok[:P], failed_at[:P]
        lam = None if lam is None else lam[:P]
        events = None if events is None else jax.tree_util.tree_map(lambda x: x[:P], events)
    return Trajectory(ts, qs, vs, lam, ok, failed_at, events)


def _value(params, i: int):
    return jax.tree_util.tree_map(lambda x: x[i], params)


def _check_values(model, params, P, q0, qdot0, t0, dtype, shared, options, U) -> None:
    """``simulate``'s checks for each parameter value whose model can be built from concrete values."""
    names = ("constraints", "forces", "velocity_constraints", "solver")
    parts = {k: options[k] for k in names if k in options}
    n = q0.shape[-1]
    t = jnp.asarray(t0, dtype)
    for i in range(P):
        problem = make_problem(model(_value(params, i)), **parts)
        q, v = (q0, qdot0) if shared else (q0[i], qdot0[i])
        u = None if U is None else (U[0] if U.ndim == 2 else U[i, 0])
        _check_forces_input(problem, q, v, t, u)
        if U is not None:
            # the structure check traces Q(q, qdot, t): the input-taking forces at this value's first knot
            problem = with_input(problem, u)
        try:
            check_initial_state(problem, q.reshape(1, n), v.reshape(1, n), t)
        except ValueError as e:
            raise ValueError(f"sweep: parameter value {i}: {e}") from None
        if i >= 7 and P > 16:
            # the first values catch structural mistakes; beyond, one batched check would cost a compile per
            # value (the model's leaves differ), so the rest are left to the run's failure flags (Trajectory.ok)
            break


def _one_by_one(model, params, P, q0, qdot0, t0, dt, steps, shared, options, U) -> Trajectory:
    runs = [
        simulate(
            model(_value(params, i)),
            q0 if shared else q0[i],
            qdot0 if shared else qdot0[i],
            dt=dt,
            steps=steps,
            t0=t0,
            controls=None if U is None else (U if U.ndim == 2 else U[i]),
            **options,
        )
        for i in range(P)
    ]
    stack = lambda xs: None if xs[0] is None else jax.tree_util.tree_map(lambda *x: jnp.stack(x), *xs)  # noqa: E731
    return Trajectory(runs[0].t, *(stack([getattr(r, f) for r in runs]) for f in Trajectory._fields[1:]))
