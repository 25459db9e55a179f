"""Multiple shooting for ``jl.fit``: the observations, the window plan, and the residual function.

The observations ``(t_i, q_i, q̇_i)``, ``i = 0..S−1``, of ``B`` trajectories are cut into ``W`` windows of ``w``
intervals. Window ``j`` starts at observation ``s_j`` from its own state ``(q_sj, q̇_sj)`` (observed, or a free
state fitted with the parameters) and is integrated by ``jl.simulate`` to the observation times it covers. Its
residuals ``r_j = √w (simulated − observed)`` depend on the parameters and on that window's own state only: the
Jacobian of all residuals is block-arrowhead (one small block per window for its state, plus the parameter
columns), which the solver exploits (``_fit_solve``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._simulate import simulate
from ._trajectory import Trajectory


class Observations(NamedTuple):
    """The measurements as ``jl.fit`` uses them: ``t (S,)`` (NumPy), ``q``, ``v`` ``(B, S, n)`` (``v`` from second
    order finite differences of ``q`` when velocities were not measured: a starting guess only), ``batch`` the
    leading axes of ``observed.q``."""

    t: np.ndarray
    q: jax.Array
    v: jax.Array
    has_qdot: bool
    batch: tuple
    dtype: object


def observations(observed: Trajectory) -> Observations:
    """Check ``observed`` and bring it to ``(B, S, n)``; ``ValueError`` naming what is wrong."""
    if not isinstance(observed, Trajectory):
        raise ValueError(  # noqa: TRY004 (bad input is a ValueError throughout the library)
            f"observed must be a jl.Trajectory(t, q, qdot), got {type(observed).__name__}"
        )
    if observed.ok is not None and not np.all(np.asarray(observed.ok)):
        bad = np.argwhere(~np.asarray(observed.ok, bool))
        where = f" (batch index {tuple(int(i) for i in bad[0])})" if bad.size else ""
        raise ValueError(
            f"observed: the trajectory is flagged ok=False{where}: its states after the failure are not a motion "
            "of the system; fit the valid part (observed.failed_at says where it failed) or other data"
        )
    t = np.asarray(observed.t, dtype=float)
    q = jnp.asarray(observed.q)
    dtype = q.dtype if jnp.issubdtype(q.dtype, jnp.floating) else jnp.result_type(float)
    q = q.astype(dtype)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"observed.t must have shape (S,) with S >= 2, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("observed.t must be finite")
    S = t.size
    if q.ndim < 2 or q.shape[-2] != S:
        raise ValueError(
            f"observed.q must have shape (..., S, n) with S = {S} (the length of observed.t), got {q.shape}"
        )
    has_qdot = observed.qdot is not None
    if has_qdot:
        v = jnp.asarray(observed.qdot, dtype)
        if v.shape != q.shape:
            raise ValueError(f"observed.qdot must have the shape of observed.q {q.shape}, got {v.shape}")
    if not np.all(np.isfinite(q)) or (has_qdot and not np.all(np.isfinite(v))):
        raise ValueError("observed.q and observed.qdot must be finite")
    batch, n = q.shape[:-2], q.shape[-1]
    q = q.reshape(math.prod(batch), S, n)
    if has_qdot:
        v = v.reshape(q.shape)
    else:
        v = jnp.asarray(np.gradient(np.asarray(q), t, axis=1), dtype)
    return Observations(t, q, v, has_qdot, batch, dtype)


def grid_indices(t: np.ndarray, dt: float) -> np.ndarray:
    """Integer ``k_i`` with ``t_i = t_0 + k_i dt``; ``ValueError`` naming the first time off the grid."""
    k = (t - t[0]) / dt
    kr = np.rint(k)
    off = np.abs(k - kr) > 1e-6 * np.maximum(1.0, np.abs(k))
    if off.any():
        i = int(np.flatnonzero(off)[0])
        raise ValueError(
            f"observation times must lie on the integration grid t[0] + k·dt (dt = {dt:g}): observed.t[{i}] = "
            f"{t[i]!r} is {k[i]:.6g} steps after observed.t[0]; choose dt so that every interval between "
            "observations is a whole number of steps"
        )
    k = kr.astype(np.int64)
    if np.any(np.diff(k) <= 0):
        raise ValueError("observed.t must be strictly increasing (at least one step of dt apart)")
    return k


class WindowPlan(NamedTuple):
    """Shooting windows over the observation indices ``0..S−1``: window ``j`` starts at observation ``starts[j]``
    and covers observations ``idx[j]`` (``(W, w+1)``); ``offsets`` are their positions in saves of ``stride``
    steps from the window start (``mask`` marks the real ones; the last window may be shorter), and ``n_saves`` is
    the longest window in saves."""

    starts: np.ndarray
    idx: np.ndarray
    offsets: np.ndarray
    mask: np.ndarray
    stride: int
    n_saves: int


def window_plan(k: np.ndarray, window: int | None) -> WindowPlan:
    """The windows of ``window`` observation intervals (``None``: one window) on the grid indices ``k``."""
    S = k.size
    w = S - 1 if window is None else min(int(window), S - 1)
    stride = int(np.gcd.reduce(np.diff(k)))
    j = (k - k[0]) // stride
    starts = np.arange(0, S - 1, w)
    idx = starts[:, None] + np.arange(w + 1)[None, :]
    mask = idx <= S - 1
    idx = np.minimum(idx, S - 1)
    offsets = np.where(mask, j[idx] - j[starts][:, None], 0)
    return WindowPlan(starts, idx, offsets, mask, stride, int(offsets.max()))


def free_states(free_initial, has_qdot: bool) -> str | None:
    """The free window states option: ``"state"`` (``q`` and ``q̇`` fitted), ``"qdot"`` or ``None``; ``"auto"`` is
    ``"state"`` without measured velocities (fitting the positions too removes the bias of noisy starts), else
    ``None``."""
    if free_initial == "auto":
        free_initial = None if has_qdot else "state"
    if free_initial not in (None, "qdot", "state"):
        raise ValueError(f"free_initial must be 'auto', 'qdot', 'state' or None, got {free_initial!r}")
    if not has_qdot and free_initial is None:
        raise ValueError(
            "observed.qdot is None, so the window initial velocities must be fitted: use free_initial='qdot'"
        )
    return free_initial


def weights(weights, n: int, has_qdot: bool, dtype):
    """``(w_q, w_q̇)`` as ``(n,)`` arrays: default ``(1, 1)``, or ``(1, 0)`` without measured velocities."""
    if weights is None:
        weights = (1.0, 1.0 if has_qdot else 0.0)
    if not (isinstance(weights, (tuple, list)) and len(weights) == 2):
        raise ValueError(f"weights must be a pair (w_q, w_qdot) of scalars or (n,) arrays, got {weights!r}")
    out = []
    for name, w in zip(("w_q", "w_qdot"), weights):
        w = np.asarray(w, dtype=dtype)
        if w.shape not in ((), (n,)):
            raise ValueError(f"weights: {name} must be a scalar or shape ({n},), got shape {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError(f"weights: {name} must be finite and non-negative")
        out.append(np.broadcast_to(w, (n,)))
    if not (out[0].any() or out[1].any()):
        raise ValueError("weights are all zero: the loss would not depend on the data; give w_q or w_qdot > 0")
    if out[1].any() and not has_qdot:
        raise ValueError("weights: w_qdot > 0 needs observed velocities, but observed.qdot is None")
    return out


def control_knots(controls, obs: Observations, plan: WindowPlan, k: np.ndarray):
    """The logged input as knots of the windows' simulations, ``(B·W, K, k)`` held over ``sim_steps / K`` steps
    each, or ``None`` without controls. ``controls (..., R, k)``:

    - ``R = S − 1``: one row per observation interval, held from ``t_i`` to ``t_{i+1}``; window ``j``'s save
      interval ``a`` (``stride`` steps) lies in observation interval ``i`` when ``offsets[j, i] ≤ a <
      offsets[j, i + 1]``;
    - else ``R`` must divide the ``k[-1] − k[0]`` integration steps of the record: row ``i`` is held over the
      steps ``i·h … (i + 1)·h − 1`` from ``t_0``, ``h`` steps of ``dt`` each (an input logged faster than the
      observations, down to every step); the windows' knots are then ``gcd(h, stride)`` steps long.

    ``ValueError`` for any other ``R`` or batch axes that do not match the observations."""
    if controls is None:
        return None
    U = np.asarray(controls, dtype=float)
    B, S, _ = obs.q.shape
    total = int(k[-1] - k[0])
    rows = U.shape[-2] if U.ndim >= 2 else 0
    if U.ndim < 2 or not (rows == S - 1 or (rows > 0 and total % rows == 0)):
        raise ValueError(
            f"controls must have shape (..., S − 1, k) = (..., {S - 1}, k), one row per observation interval held "
            f"until the next observation, or (..., R, k) with R dividing the {total} integration steps of dt "
            f"(one row every {total}/R steps), got {U.shape}"
        )
    try:
        U = np.broadcast_to(U, (*obs.batch, *U.shape[-2:])).reshape(B, rows, U.shape[-1])
    except ValueError:
        raise ValueError(f"the batch axes of controls {U.shape[:-2]} do not match observed.q's {obs.batch}") from None
    if not np.all(np.isfinite(U)):
        raise ValueError("controls contains non-finite values (NaN or inf)")
    W = plan.starts.size
    if rows == S - 1:
        saves = np.arange(plan.n_saves)
        inside = np.where(plan.mask, plan.offsets, np.iinfo(np.int64).max)  # masked entries never start an interval
        interval = np.stack([np.searchsorted(o, saves, side="right") - 1 for o in inside])  # (W, n_saves)
        idx = np.minimum(plan.starts[:, None] + np.clip(interval, 0, None), S - 2)
        K = plan.n_saves
    else:
        h = total // rows
        g = math.gcd(h, plan.stride)
        K = plan.n_saves * plan.stride // g
        step = (k[plan.starts] - k[0])[:, None] + g * np.arange(K)[None, :]
        idx = np.minimum(step // h, rows - 1)  # past the record's end (a short last window): the last row
    return jnp.asarray(U[:, idx].reshape(B * W, K, -1), obs.dtype)


class Shooting(NamedTuple):
    """The residual function and what it needs. ``residuals(params, s, data) -> (B·W, m)``: one row of weighted
    misfits per window (zero where masked), for the free window states ``s (B·W, d)`` (``[q0, q̇0]``, ``q̇0`` or
    ``None``). ``s0`` the starting states; ``n_obs`` the loss normalization (``loss = Σ r² / n_obs``); ``n_resid``
    the number of residuals that carry data. ``outputs(params, s, data) -> (r, e)`` adds each window's state at
    its last observation, ``e (B·W, 2n)`` (``[q, q̇]``), for the continuity conditions."""

    residuals: object
    data: dict
    s0: jax.Array | None
    n_obs: float
    n_resid: int
    outputs: object = None


def shooting(
    model,
    obs: Observations,
    plan: WindowPlan,
    w_q,
    w_v,
    free,
    *,
    dt,
    method,
    controls=None,
    simulate_options,
    continuity: bool = False,
) -> Shooting:
    """Build the multiple-shooting residuals ``r_j = √w (simulated − observed)`` of every window ``j``; ``controls``
    are the windows' knots (``control_knots``) or ``None``.

    ``continuity=True``: every window's state is the full ``[q, q̇]`` (``s (B·W, 2n)``), to be tied to the end of
    the window before by the continuity conditions (``_continuity``); ``free`` then says only which components of
    each trajectory's first state are unknowns. A window boundary's observation is then counted once, as the end
    of the window before, so that the loss is the single-shooting one."""
    B, _, n = obs.q.shape
    W = plan.starts.size
    has_v = obs.has_qdot
    q_start, v_start = obs.q[:, plan.starts].reshape(B * W, n), obs.v[:, plan.starts].reshape(B * W, n)
    mask = np.asarray(plan.mask, float)
    mask[:, 0] = 0.0 if free is None else 1.0  # an observed start fits itself exactly
    if continuity:
        mask[1:, 0] = 0.0  # the end of the window before observes it
        free_s = "state"
    else:
        free_s = free
    data = {
        "q": obs.q[:, plan.idx].reshape(B * W, -1, n),  # (B·W, w+1, n)
        "v": obs.v[:, plan.idx].reshape(B * W, -1, n) if has_v else None,
        "q_start": q_start,
        "v_start": v_start,
        "t_start": jnp.tile(jnp.asarray(obs.t[plan.starts], obs.dtype), B),
        "offsets": jnp.tile(jnp.asarray(plan.offsets), (B, 1)),
        "mask": jnp.tile(jnp.asarray(mask, obs.dtype), (B, 1)),
        "w_q": jnp.asarray(w_q),
        "w_v": jnp.asarray(w_v),
        "u": controls,
        "end": jnp.tile(jnp.asarray(plan.offsets[:, -1]), B),
    }
    s0 = {"state": jnp.concatenate([q_start, v_start], -1), "qdot": v_start, None: None}[free_s]
    n_obs = B * float(mask.sum())
    n_resid = int(n_obs) * (int(np.count_nonzero(w_q)) + (int(np.count_nonzero(w_v)) if has_v else 0))
    sim_steps = plan.n_saves * plan.stride

    def outputs(params, s, data):
        L = model(params)
        q0 = s[:, :n] if free_s == "state" else data["q_start"]
        v0 = {"state": lambda: s[:, n:], "qdot": lambda: s, None: lambda: data["v_start"]}[free_s]()

        def one(q0, v0, t0, u):
            tr = simulate(
                L, q0, v0, dt=dt, steps=sim_steps, t0=t0, method=method, save_every=plan.stride, check=False,
                controls=u, **simulate_options,
            )  # fmt: skip
            return tr.q, tr.qdot

        qs, vs = jax.vmap(one)(q0, v0, data["t_start"], data["u"])  # (B·W, n_saves + 1, n)
        m = data["mask"][:, :, None]
        take = jax.vmap(lambda x, i: x[i])
        r = [(jnp.sqrt(data["w_q"]) * (take(qs, data["offsets"]) - data["q"]) * m).reshape(B * W, -1)]
        if data["v"] is not None:
            r.append((jnp.sqrt(data["w_v"]) * (take(vs, data["offsets"]) - data["v"]) * m).reshape(B * W, -1))
        ends = jnp.concatenate([take(qs, data["end"]), take(vs, data["end"])], -1)
        return jnp.concatenate(r, axis=1), ends

    def residuals(params, s, data):
        return outputs(params, s, data)[0]

    return Shooting(residuals, data, s0, n_obs, n_resid, outputs)


def window_states(obs: Observations, plan: WindowPlan, free, s) -> Trajectory:
    """The ``W`` windows' initial states, ``Trajectory(t (W,), q (..., W, n), qdot (..., W, n))``."""
    B, _, n = obs.q.shape
    W = plan.starts.size
    q = obs.q[:, plan.starts].reshape(B * W, n) if free != "state" else s[:, :n]
    v = {"state": lambda: s[:, n:], "qdot": lambda: s, None: lambda: obs.v[:, plan.starts].reshape(B * W, n)}[free]()
    shape = (*obs.batch, W, n)
    return Trajectory(jnp.asarray(obs.t[plan.starts], obs.dtype), q.reshape(shape), v.reshape(shape))
