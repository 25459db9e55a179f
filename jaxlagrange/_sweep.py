"""``jl.sweep``: one simulation per parameter value, sharded across devices."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._pytree import is_tracer
from ._simulate import Trajectory, simulate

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


def _pad(x, P_pad: int):
    # Repeat the last value: a valid parameter, so the padded lanes compute finite, discarded results.
    P = x.shape[0]
    if P_pad == P:
        return x
    return jnp.concatenate([x, jnp.repeat(x[-1:], P_pad - P, axis=0)])


@functools.partial(jax.jit, static_argnames=("model", "mesh", "steps", "shared", "options", "treedef"))
def _sweep_run(leaves, q0, qdot0, t0, dt, *, model, mesh, steps, shared, options, treedef):
    opts = dict(options)
    spec = PartitionSpec(_AXIS)

    def one(leaves, q, v):
        L = model(jax.tree_util.tree_unflatten(treedef, leaves))
        tr = simulate(L, q, v, dt=dt, steps=steps, t0=t0, check=False, **opts)
        return tr.q, tr.qdot, tr.multipliers

    def local(leaves, q, v):
        return jax.vmap(one, in_axes=(0, None if shared else 0, None if shared else 0))(leaves, q, v)

    q_spec = PartitionSpec() if shared else spec
    f = jax.shard_map(
        local, mesh=mesh, in_specs=([spec] * len(leaves), q_spec, q_spec), out_specs=spec, check_vma=False
    )
    return f(leaves, q0, qdot0)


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
      dt, steps, t0: as in ``jl.simulate``. simulate_options: ``method``, ``constraints``, ``forces``,
        ``save_every``, ... passed on to ``jl.simulate`` (they must be hashable).
      devices: the devices to shard over; default ``jax.devices()``, i.e. every local device on one host.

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
    if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    if not is_tracer(dt):
        dt_val = np.asarray(dt)
        if dt_val.shape != () or not np.isfinite(dt_val) or not dt_val > 0:
            raise ValueError(f"dt must be a positive, finite scalar, got {dt!r}")
    # inside the sharded call the inputs are tracers, where simulate's value checks cannot run anyway
    simulate_options.pop("check", None)
    P = _leading(params)
    q0, qdot0 = jnp.asarray(q0), jnp.asarray(qdot0)
    dtype = jnp.result_type(q0, qdot0)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    q0, qdot0 = q0.astype(dtype), qdot0.astype(dtype)
    if q0.shape != qdot0.shape:
        raise ValueError(f"q0 and qdot0 must have the same shape, got {q0.shape} and {qdot0.shape}")
    if q0.ndim == 1:
        shared = True
    elif q0.ndim == 2 and q0.shape[0] == P:
        shared = False
    else:
        raise ValueError(f"q0 and qdot0 must have shape (n,) or (P, n) with P = {P}, got {q0.shape}")
    if not is_tracer(q0, qdot0) and not (np.all(np.isfinite(q0)) and np.all(np.isfinite(qdot0))):
        raise ValueError("q0 and qdot0 must be finite")

    devices = jax.devices() if devices is None else list(devices)
    mesh = Mesh(np.asarray(devices), (_AXIS,))
    P_pad = -(-P // len(devices)) * len(devices)
    leaves, treedef = jax.tree_util.tree_flatten(params)
    leaves = [_pad(jnp.asarray(x), P_pad) for x in leaves]
    if not shared:
        q0, qdot0 = _pad(q0, P_pad), _pad(qdot0, P_pad)
    if not is_tracer(leaves, q0, qdot0):
        # Place the inputs before the call: with several processes this builds the global arrays from the
        # (identical) host values, and on one host it avoids a resharding copy.
        split = NamedSharding(mesh, PartitionSpec(_AXIS))
        leaves = [jax.device_put(x, split) for x in leaves]
        if not shared:
            q0, qdot0 = jax.device_put(q0, split), jax.device_put(qdot0, split)
    options = tuple(sorted(simulate_options.items()))
    qs, vs, lam = _sweep_run(
        leaves,
        q0,
        qdot0,
        jnp.asarray(t0, dtype),
        jnp.asarray(dt, dtype),
        model=model,
        mesh=mesh,
        steps=int(steps),
        shared=shared,
        options=options,
        treedef=treedef,
    )
    save_every = int(simulate_options.get("save_every", 1))
    ts = jnp.asarray(t0, dtype) + jnp.asarray(dt, dtype) * jnp.arange(steps // save_every + 1, dtype=dtype) * save_every
    if P_pad != P:
        qs, vs = qs[:P], vs[:P]
        lam = None if lam is None else lam[:P]
    return Trajectory(ts, qs, vs, lam)
