"""``jl.fit``: parameters of a Lagrangian model from measured trajectories, by multiple shooting and autodiff.

The observations are cut into short windows. Each window is simulated from its own initial state (the observed one,
or a fitted one) with ``jl.simulate``, and the loss compares the simulated and observed states at the observation
times inside the windows. Short windows keep the loss smooth even for chaotic motion, where one long rollout gives
a loss landscape full of local minima. Gradients come from reverse mode through the integrator.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ._simulate import Trajectory, simulate
from ._system import System


class FitResult(NamedTuple):
    """What ``jl.fit`` returns.

    params: the fitted parameters, same pytree structure as ``params0``.
    losses: ``(steps,)``, the loss before each optimizer step.
    loss: the loss at the returned ``params`` (a float).
    steps: the number of optimizer steps taken (fewer than asked when a callback stopped the fit).
    wall_time: seconds, compilation included.
    grad_norm: pytree like ``params``: the norm of ``∂loss/∂leaf`` at the returned parameters (with respect to the
      log of the leaves fitted in log space), a convergence diagnostic.
    initial_states: ``Trajectory(t (W,), q (..., W, n), qdot (..., W, n))``, the initial states of the ``W``
      shooting windows (fitted where they were free parameters).
    """

    params: Any
    losses: Any
    loss: float
    steps: int
    wall_time: float
    grad_norm: Any
    initial_states: Trajectory


def default_optimizer() -> optax.GradientTransformationExtraArgs:
    """L-BFGS with a backtracking (Armijo) line search: the loss is a deterministic sum of squares, smooth in the
    parameters, where a quasi-Newton method converges in tens of steps where first-order methods need thousands.
    The line search evaluates only the loss, so it adds forward simulations and no extra reverse pass."""
    return optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(max_backtracking_steps=20))


def adam_optimizer(steps: int, learning_rate: float = 0.05) -> optax.GradientTransformation:
    """Adam after global-norm clipping, with a warm-up and a cosine decay of the step size from ``learning_rate``
    to ``learning_rate · 10⁻³`` over ``steps``: large steps while far from the optimum, fine ones at the end. Robust
    for many parameters (a neural-network term), but needs many steps to reach the precision the data allows."""
    schedule = optax.warmup_cosine_decay_schedule(
        init_value=0.1 * learning_rate,
        peak_value=learning_rate,
        warmup_steps=max(1, steps // 50),
        decay_steps=max(2, steps),
        end_value=1e-3 * learning_rate,
    )
    return optax.chain(optax.clip_by_global_norm(10.0), optax.adam(schedule))


def _grid_indices(t: np.ndarray, dt: float) -> np.ndarray:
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


def _windows(k: np.ndarray, window: int | None):
    """Shooting windows over the observation indices ``0..S-1``.

    Returns ``(starts (W,), idx (W, w+1), offsets (W, w+1), mask (W, w+1), stride, n_saves)``: window ``j`` starts
    at observation ``starts[j]`` and covers observations ``idx[j]``; ``offsets`` are their positions in saves of
    ``stride`` steps from the window start (``mask`` marks the real ones; the last window may be shorter), and
    ``n_saves`` is the longest window in saves.
    """
    S = k.size
    w = S - 1 if window is None else min(int(window), S - 1)
    stride = int(np.gcd.reduce(np.diff(k)))
    j = (k - k[0]) // stride
    starts = np.arange(0, S - 1, w)
    idx = starts[:, None] + np.arange(w + 1)[None, :]
    mask = idx <= S - 1
    idx = np.minimum(idx, S - 1)
    offsets = np.where(mask, j[idx] - j[starts][:, None], 0)
    return starts, idx, offsets, mask, stride, int(offsets.max())


def _positive_mask(positive, params0):
    if isinstance(positive, bool):
        return jax.tree_util.tree_map(lambda _: positive, params0)
    try:
        return jax.tree_util.tree_map(lambda m, sub: jax.tree_util.tree_map(lambda _: bool(m), sub), positive, params0)
    except (ValueError, TypeError) as e:
        raise ValueError(
            "positive must be a bool or a pytree of bools with the structure of params0 (or a prefix of it)"
        ) from e


def _weights(weights, n: int, has_qdot: bool, dtype):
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
    if out[1].any() and not has_qdot:
        raise ValueError("weights: w_qdot > 0 needs observed velocities, but observed.qdot is None")
    return out


def _check_model(model, params0, n: int, dtype):
    """Trace ``model(params0)(q, q̇, t)`` once, abstractly, for shape errors that would otherwise surface deep inside
    the fit (or, for an out-of-range index, not at all)."""

    def probe(p):
        L = model(p)
        if not callable(L):
            raise ValueError(  # noqa: TRY004 (bad input is a ValueError throughout the library)
                f"model(params) must return a Lagrangian L(q, qdot, t) or a jl.System, got {type(L)}"
            )
        if isinstance(L, System) and L.q0 is not None and jnp.shape(L.q0)[-1:] != (n,):
            raise ValueError(
                f"model(params) is a System with {jnp.shape(L.q0)[-1]} coordinates, but observed.q has n = {n}"
            )
        q = jnp.zeros((n,), dtype)
        return L(q, q, jnp.zeros((), dtype))

    try:
        out = jax.eval_shape(probe, params0)
    except (IndexError, TypeError) as e:
        raise ValueError(f"model(params)(q, qdot, t) failed for q of shape ({n},), as observed: {e}") from e
    if getattr(out, "shape", None) != ():
        raise ValueError(f"the model's Lagrangian must return a scalar, got shape {getattr(out, 'shape', out)}")


def fit(
    model: Callable[[Any], Callable],
    params0,
    observed: Trajectory,
    *,
    dt,
    optimizer: optax.GradientTransformation | str | None = None,
    steps: int = 200,
    method="rk4",
    window: int | None = 10,
    weights=None,
    free_initial: str | None = "auto",
    positive=False,
    learning_rate: float = 0.05,
    progress: bool = False,
    log_every: int | None = None,
    callback: Callable | None = None,
    **simulate_options,
) -> FitResult:
    """Fit ``params`` so that ``model(params)`` reproduces the measured trajectories, by multiple shooting.

    The observations ``(t_i, q_i, q̇_i)`` are cut into windows of ``window`` intervals. Window ``j`` is simulated
    with ``jl.simulate(model(params), q_sj, q̇_sj, t0=t_sj, dt=dt, ...)`` from its first observation ``s_j``, and
    the loss is the weighted mean squared misfit at the observation times of all windows and trajectories,

        ``loss = (1/N) Σ_{traj, j, i ∈ window j} [ Σ_a w_q,a (q_a(t_i) − q_a,i)² + w_q̇,a (q̇_a(t_i) − q̇_a,i)² ]``.

    It is minimized by ``steps`` optimizer steps, all inside one compiled function (``lax.fori_loop``), which is
    traced and compiled once per call; ``progress``/``callback`` only split it into calls of ``log_every`` steps.

    Args:
      model: ``model(params) -> Lagrangian or jl.System`` (a System's forces and constraints are used).
      params0: initial parameters, any pytree of floats.
      observed: ``jl.Trajectory`` with ``t (S,)``, ``q (..., S, n)`` and ``qdot (..., S, n)`` or ``None``. Leading
        axes are several trajectories of the same system (the same ``t``).
      dt: the integration step; every observation time must be ``t[0] + k·dt`` for an integer ``k``.
      optimizer: ``None`` (default) for ``default_optimizer()``, L-BFGS with a backtracking line search;
        ``"adam"`` for ``adam_optimizer(steps, learning_rate)``, Adam with clipping and a cosine schedule; or any
        optax transformation (it may use the extra ``value``, ``grad`` and ``value_fn`` arguments).
      steps: optimizer steps (L-BFGS typically converges in 10–50 on these problems; Adam needs hundreds).
      method: integrator, as in ``jl.simulate``.
      window: observation intervals per shooting window; ``None`` for a single window (single shooting).
      weights: ``(w_q, w_qdot)``, scalars or ``(n,)``; default ``(1, 1)``, or ``(1, 0)`` without ``observed.qdot``.
        With noise ``σ_q``, ``σ_q̇`` the maximum-likelihood choice is ``(1/σ_q², 1/σ_q̇²)``.
      free_initial: which window initial states are fitted too: ``"qdot"`` (velocities, started from finite
        differences of the observed positions), ``"state"`` (positions and velocities, started from the
        observations), ``None`` (all taken from the observations). ``"auto"`` is ``"state"`` when ``observed.qdot``
        is ``None`` (fitting the positions too removes the bias that noisy starting positions would cause), else
        ``None``.
      positive: ``True``, or a pytree of bools like ``params0`` (a prefix is enough): those leaves are fitted as
        ``exp(u)``, so they stay positive and move by relative steps. Their initial values must be positive.
      learning_rate: peak step size of ``"adam"`` (in units of the parameters, or of their log).
      progress: print the loss every ``log_every`` steps (default ``steps // 10``).
      callback: ``callback(step, loss, params)`` every ``log_every`` steps; returning ``True`` stops the fit.
      simulate_options: passed to ``jl.simulate`` (``constraints``, ``forces``, ``checkpoint``, ...).

    Returns:
      ``FitResult(params, losses, loss, steps, wall_time, grad_norm, initial_states)``.

    Warns if the loss does not depend on some parameter leaves (gradient identically zero at ``params0``).
    Raises ``ValueError`` for observation times off the grid, shapes that do not match, or a bad option.
    """
    start = time.perf_counter()
    if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    dt_val = np.asarray(dt)
    if dt_val.shape != () or not np.isfinite(dt_val) or not dt_val > 0:
        raise ValueError(f"dt must be a positive, finite scalar, got {dt!r}")
    dt = float(dt_val)
    if window is not None and (not isinstance(window, (int, np.integer)) or isinstance(window, bool) or window < 1):
        raise ValueError(
            f"window must be a positive integer (observation intervals per window) or None, got {window!r}"
        )
    if not isinstance(observed, Trajectory):
        raise ValueError(  # noqa: TRY004 (bad input is a ValueError throughout the library)
            f"observed must be a jl.Trajectory(t, q, qdot), got {type(observed).__name__}"
        )

    # --- observations
    t = np.asarray(observed.t, dtype=float)
    q_obs = jnp.asarray(observed.q)
    dtype = q_obs.dtype if jnp.issubdtype(q_obs.dtype, jnp.floating) else jnp.result_type(float)
    q_obs = q_obs.astype(dtype)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"observed.t must have shape (S,) with S >= 2, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("observed.t must be finite")
    S = t.size
    if q_obs.ndim < 2 or q_obs.shape[-2] != S:
        raise ValueError(
            f"observed.q must have shape (..., S, n) with S = {S} (the length of observed.t), got {q_obs.shape}"
        )
    has_qdot = observed.qdot is not None
    if has_qdot:
        v_obs = jnp.asarray(observed.qdot, dtype)
        if v_obs.shape != q_obs.shape:
            raise ValueError(f"observed.qdot must have the shape of observed.q {q_obs.shape}, got {v_obs.shape}")
    if not np.all(np.isfinite(q_obs)) or (has_qdot and not np.all(np.isfinite(v_obs))):
        raise ValueError("observed.q and observed.qdot must be finite")
    batch, n = q_obs.shape[:-2], q_obs.shape[-1]
    B = math.prod(batch)
    q_obs = q_obs.reshape(B, S, n)
    if has_qdot:
        v_obs = v_obs.reshape(B, S, n)
    else:
        # second-order finite differences of the positions: a starting guess for fitted initial velocities
        v_obs = jnp.asarray(np.gradient(np.asarray(q_obs), t, axis=1), dtype)

    k = _grid_indices(t, dt)
    starts, idx, offsets, mask, stride, n_saves = _windows(k, window)
    w_q, w_v = _weights(weights, n, has_qdot, dtype)
    if free_initial == "auto":
        free_initial = None if has_qdot else "state"
    if free_initial not in (None, "qdot", "state"):
        raise ValueError(f"free_initial must be 'auto', 'qdot', 'state' or None, got {free_initial!r}")
    if not has_qdot and free_initial is None:
        raise ValueError(
            "observed.qdot is None, so the window initial velocities must be fitted: use free_initial='qdot'"
        )

    # --- parameters
    params0 = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), params0)
    if not jax.tree_util.tree_leaves(params0):
        raise ValueError("params0 has no array leaves to fit")
    _check_model(model, params0, n, dtype)
    pos = _positive_mask(positive, params0)
    for (path, x), m in zip(jax.tree_util.tree_flatten_with_path(params0)[0], jax.tree_util.tree_leaves(pos)):
        if m and not np.all(np.asarray(x) > 0):
            raise ValueError(f"positive: params0{jax.tree_util.keystr(path)} must be > 0 to be fitted in log space")

    def to_params(u):
        return jax.tree_util.tree_map(lambda m, x: jnp.exp(x) if m else x, pos, u)

    u0 = jax.tree_util.tree_map(lambda m, x: jnp.log(x) if m else x, pos, params0)

    n_win = starts.size
    q_start = q_obs[:, starts]  # (B, W, n)
    v_start = v_obs[:, starts]
    theta0 = {"params": u0}
    if free_initial in ("qdot", "state"):
        theta0["qdot0"] = v_start
    if free_initial == "state":
        theta0["q0"] = q_start

    data = {
        "q": q_obs[:, idx],  # (B, W, w+1, n)
        "v": v_obs[:, idx] if has_qdot else None,
        "q_start": q_start,
        "v_start": v_start,
        "t_start": jnp.asarray(t[starts], dtype),
        "offsets": jnp.asarray(offsets),
        "mask": jnp.asarray(mask, dtype).at[:, 0].set(0.0 if free_initial is None else 1.0),
        "w_q": jnp.asarray(w_q),
        "w_v": jnp.asarray(w_v),
    }
    sim_steps = n_saves * stride

    def objective(theta, data):
        L = model(to_params(theta["params"]))
        q0 = theta.get("q0", data["q_start"]).reshape(B * n_win, n)
        v0 = theta.get("qdot0", data["v_start"]).reshape(B * n_win, n)
        t0 = jnp.tile(data["t_start"], B)

        def one(q0, v0, t0):
            tr = simulate(
                L,
                q0,
                v0,
                dt=dt,
                steps=sim_steps,
                t0=t0,
                method=method,
                save_every=stride,
                check=False,
                **simulate_options,
            )
            return tr.q, tr.qdot

        qs, vs = jax.vmap(one)(q0, v0, t0)  # (B·W, n_saves + 1, n)

        def take(x):  # the simulated states at the observation times of each window
            x = x.reshape(B, n_win, n_saves + 1, n)
            return jnp.take_along_axis(x, data["offsets"][None, :, :, None], axis=2)

        err = jnp.sum(data["w_q"] * (take(qs) - data["q"]) ** 2, axis=-1)
        if data["v"] is not None:
            err = err + jnp.sum(data["w_v"] * (take(vs) - data["v"]) ** 2, axis=-1)
        m = data["mask"][None]
        return jnp.sum(err * m) / (B * jnp.sum(m))

    if optimizer is None:
        optimizer = default_optimizer()
    elif optimizer == "adam":
        optimizer = adam_optimizer(steps, learning_rate)
    elif isinstance(optimizer, str):
        raise ValueError(f"optimizer must be None, 'adam' or an optax transformation, got {optimizer!r}")
    opt = optax.with_extra_args_support(optimizer)
    value_and_grad = jax.value_and_grad(objective)
    every = log_every if log_every is not None else max(1, steps // 10)
    if not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"log_every must be a positive integer, got {log_every!r}")
    chunk = int(min(steps, every)) if (progress or callback is not None) else int(steps)

    @jax.jit
    def run(theta, opt_state, data, count):
        # count + 1 evaluations and count updates: the last evaluation gives the loss and gradient at the final
        # parameters. One value_and_grad in the loop body, so the reverse pass is compiled once.
        def body(i, carry):
            theta, opt_state, losses, _, _ = carry
            loss, g = value_and_grad(theta, data)
            losses = losses.at[i].set(loss, mode="drop")

            def update(theta, opt_state):
                updates, opt_state = opt.update(
                    g, opt_state, theta, value=loss, grad=g, value_fn=lambda th: objective(th, data)
                )
                return optax.apply_updates(theta, updates), opt_state

            theta, opt_state = jax.lax.cond(i < count, update, lambda *a: a, theta, opt_state)
            return theta, opt_state, losses, loss, g

        zero_g = jax.tree_util.tree_map(jnp.zeros_like, theta)
        init = (theta, opt_state, jnp.full((chunk,), jnp.nan, dtype), jnp.zeros((), dtype), zero_g)
        theta, opt_state, losses, loss, g = jax.lax.fori_loop(0, count + 1, body, init)
        return theta, opt_state, losses, loss, g

    theta = theta0
    opt_state = opt.init(theta)
    # a zero-step call: the loss and gradient at params0, from the same compiled function
    theta, opt_state, _, loss, g = run(theta, opt_state, data, 0)
    if not np.isfinite(float(loss)):
        raise ValueError(f"the loss at params0 is not finite ({float(loss)}): check params0, dt and the model")
    _warn_unused(g["params"])

    history = []
    done = 0
    while done < steps:
        count = min(chunk, steps - done)
        theta, opt_state, losses, loss, g = run(theta, opt_state, data, count)
        history.append(np.asarray(losses[:count]))
        done += count
        if progress:
            print(f"fit: step {done}/{steps}  loss {float(loss):.6g}", flush=True)
        if callback is not None and callback(done, float(loss), to_params(theta["params"])):
            break

    params = to_params(theta["params"])
    grad_norm = jax.tree_util.tree_map(lambda x: float(jnp.linalg.norm(jnp.ravel(x))), g["params"])
    states = Trajectory(
        jnp.asarray(t[starts], dtype),
        theta.get("q0", q_start).reshape(*batch, n_win, n),
        theta.get("qdot0", v_start).reshape(*batch, n_win, n),
    )
    return FitResult(
        params=params,
        losses=jnp.asarray(np.concatenate(history)),
        loss=float(loss),
        steps=done,
        wall_time=time.perf_counter() - start,
        grad_norm=grad_norm,
        initial_states=states,
    )


def _warn_unused(grads) -> None:
    flat = jax.tree_util.tree_flatten_with_path(grads)[0]
    zero = [jax.tree_util.keystr(path) for path, g in flat if not np.any(np.asarray(g))]
    if not zero:
        return
    if len(zero) == len(flat):
        msg = (
            "the loss does not depend on the parameters: its gradient is identically zero at params0. "
            "Does model(params) use params?"
        )
    else:
        msg = f"the loss does not depend on params{', params'.join(zero)}: gradient identically zero at params0"
    warnings.warn(msg, UserWarning, stacklevel=3)
