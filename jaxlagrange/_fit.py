"""``jl.fit``: parameters of a Lagrangian model from measured trajectories, by multiple shooting and autodiff.

The observations are cut into short windows. Each window is simulated from its own initial state (the observed one,
or a fitted one) with ``jl.simulate``, and the loss compares the simulated and observed states at the observation
times inside the windows. Short windows keep the loss smooth even for chaotic motion, where one long rollout gives
a loss landscape full of local minima.

The loss is a sum of squares of residuals ``r`` (weighted misfits), so it is minimized either by Levenberg–Marquardt
or Gauss–Newton on ``r`` (optimistix; Jacobians by forward-mode autodiff through the integrator) or by an optax
optimizer on ``Σ r²`` (gradients by reverse mode). The same Jacobian at the fit gives the Gauss–Newton covariance
``σ² (JᵀJ)⁻¹`` of the parameters and tells which of them, or which combinations, the data do not determine.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx
from jax.experimental import io_callback

from ._checks import check_dt, check_steps
from ._pytree import combine, is_tracer, partition
from ._simulate import simulate
from ._system import System
from ._trajectory import Trajectory


class FitResult(NamedTuple):
    """What ``jl.fit`` returns.

    params: the fitted parameters, same pytree structure as ``params0``.
    losses: ``(steps,)``, the loss before each optimizer step (for Levenberg–Marquardt and Gauss–Newton: at the last
      accepted iterate; step 0 evaluates ``params0``).
    loss: the loss at the returned ``params`` (a float).
    steps: the number of optimizer steps taken (fewer than asked when a callback stopped the fit, or when
      Levenberg–Marquardt / Gauss–Newton converged).
    wall_time: seconds, compilation included.
    grad_norm: pytree like ``params``: the norm of ``∂loss/∂leaf`` at the returned parameters (with respect to the
      log of the leaves fitted in log space), a convergence diagnostic.
    initial_states: ``Trajectory(t (W,), q (..., W, n), qdot (..., W, n))``, the initial states of the ``W``
      shooting windows (fitted where they were free parameters).
    covariance: ``(k, k)``, the Gauss–Newton covariance ``σ² [(JᵀJ)⁻¹]_pp`` of the ``k`` parameter entries, in the
      flattened order: the leaves in ``jax.tree_util.tree_leaves(params)`` order, each raveled (C order), as
      ``jax.flatten_util.ravel_pytree(params)``. ``J`` is the Jacobian of the residual vector with respect to the
      parameters themselves (not their logs) and the free window states, which are profiled out (nuisance
      parameters: this is the parameter block of the full inverse). Rows and columns of undetermined parameters
      are inf. ``None`` when not computed (``uncertainty=False``, or more than 1000 fitted numbers).
    stderr: pytree like ``params``, ``√diag(covariance)``; inf for a parameter the data do not determine. Like any
      Gauss–Newton estimate it assumes independent residuals. With ``free_initial=None`` every window starts from
      a noisy observed state, which correlates the residuals of a window and biases the fit (on the double
      pendulum of tests/test_fit.py, m₂ lands 4 stderr off), so fit the states (``free_initial="state"``) where
      the standard errors matter.
    singular_values: ``(k,)``, descending: of the parameter Jacobian after profiling out the window states, each
      column scaled by ``|p_i|`` (relative sensitivities ``∂r/∂ln p``, unit-free). A value ``≤ rcond · max`` is a
      direction the data do not determine.
    residual_variance: ``σ² = RSS / (N − rank J)``, over the ``N`` residuals that carry data. With the
      maximum-likelihood weights ``(1/σ_q², 1/σ_q̇²)`` it should be near 1 (a goodness-of-fit check).
    unidentified: one message per undetermined direction (empty when all are determined); the warning joins them.
    optimizer: the optimizer used: ``"levenberg_marquardt"``, ``"gauss_newton"``, ``"lbfgs"``, ``"adam"``, or the
      class name of an optimizer passed in.
    jacobian: ``"fwd"`` or ``"bwd"``, the autodiff mode of the least-squares Jacobians; ``None`` for optax.
    converged: for the least-squares optimizers, whether optimistix's Cauchy criterion stopped the iteration
      (``None`` for optax).
    """

    params: Any
    losses: Any
    loss: float
    steps: int
    wall_time: float
    grad_norm: Any
    initial_states: Trajectory
    covariance: Any = None
    stderr: Any = None
    singular_values: Any = None
    residual_variance: float | None = None
    unidentified: tuple = ()
    optimizer: str = ""
    jacobian: str | None = None
    converged: bool | None = None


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
    optimizer: optax.GradientTransformation | optx.AbstractGaussNewton | str | None = None,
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
    uncertainty: bool | None = None,
    rcond: float | None = None,
    **simulate_options,
) -> FitResult:
    """Fit ``params`` so that ``model(params)`` reproduces the measured trajectories, by multiple shooting.

    The observations ``(t_i, q_i, q̇_i)`` are cut into windows of ``window`` intervals. Window ``j`` is simulated
    with ``jl.simulate(model(params), q_sj, q̇_sj, t0=t_sj, dt=dt, ...)`` from its first observation ``s_j``, and
    the loss is the weighted mean squared misfit at the observation times of all windows and trajectories,

        ``loss = (1/N) Σ_{traj, j, i ∈ window j} [ Σ_a w_q,a (q_a(t_i) − q_a,i)² + w_q̇,a (q̇_a(t_i) − q̇_a,i)² ]``.

    that is ``loss = Σ r² / N_obs`` for the residual vector ``r = √w (simulated − observed)``. It is minimized by at
    most ``steps`` optimizer steps, all inside one compiled loop, which is traced and compiled once per call.

    With Levenberg–Marquardt (the default for few parameters) or Gauss–Newton, optimistix iterates on ``r`` with
    Jacobians ``∂r/∂θ`` by forward-mode autodiff through the integrator (reverse mode when there are more fitted
    numbers than residuals; ``FitResult.jacobian`` says which) and stops when converged. Measured on the double
    pendulum's ``m₂, l₂`` from noisy data (tests/test_fit.py), it reaches the noise floor in about 10 steps, several
    times faster than L-BFGS. With an optax optimizer the loop is a ``lax.fori_loop`` of exactly ``steps`` updates;
    ``progress``/``callback`` split it into calls of ``log_every`` steps (the least-squares loop calls them from
    inside, by ``io_callback``).

    Every fit ends with the Gauss–Newton uncertainty (see ``FitResult``): the covariance ``σ² (JᵀJ)⁻¹`` with
    ``σ² = RSS/(N − k)``, the standard errors, and the singular values of ``J``. Parameters, or combinations of
    them, that the data do not determine (a plane pendulum's mass, which cancels from the equations of motion; a
    scale common to all of ``L``) give a ``UserWarning`` that names them, and their ``stderr`` is inf.

    Args:
      model: ``model(params) -> Lagrangian or jl.System`` (a System's forces and constraints are used).
      params0: initial parameters, any pytree of floats.
      observed: ``jl.Trajectory`` with ``t (S,)``, ``q (..., S, n)`` and ``qdot (..., S, n)`` or ``None``. Leading
        axes are several trajectories of the same system (the same ``t``).
      dt: the integration step; every observation time must be ``t[0] + k·dt`` for an integer ``k``.
      optimizer: ``None`` (default): ``"levenberg_marquardt"`` when at most 64 numbers are fitted (parameters and
        free window states together), else ``"lbfgs"``. ``"levenberg_marquardt"``, ``"gauss_newton"``
        (undamped, full steps: for a good starting point), or an optimistix Gauss–Newton-type solver instance
        (``optx.LevenbergMarquardt(rtol, atol)``, ``optx.Dogleg(...)``, ...): least squares on ``r``.
        ``"lbfgs"`` for ``default_optimizer()``, L-BFGS with a backtracking line search; ``"adam"`` for
        ``adam_optimizer(steps, learning_rate)``, Adam with clipping and a cosine schedule; or any optax
        transformation (it may use the extra ``value``, ``grad`` and ``value_fn`` arguments).
      steps: the most optimizer steps (Levenberg–Marquardt typically converges in 5–20 on these problems, L-BFGS
        in 10–50; Adam needs hundreds).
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
      callback: ``callback(step, loss, params)`` every ``log_every`` steps; returning ``True`` stops the fit (for
        the least-squares optimizers, ``params`` arrive as NumPy arrays, from inside the compiled loop).
      uncertainty: compute the covariance and identifiability at the fit (one forward-mode Jacobian, ``(N, K)``
        for ``K`` fitted numbers); ``None`` (default) does so when ``K ≤ 1000``.
      rcond: relative singular-value threshold below which a direction counts as undetermined; default
        ``√ε`` of the data's dtype (1.5e-8 in float64, 3.5e-4 in float32).
      simulate_options: passed to ``jl.simulate`` (``constraints``, ``forces``, ``checkpoint``, ``solver``, ...).

    Returns:
      ``FitResult(params, losses, loss, steps, wall_time, grad_norm, initial_states, covariance, stderr,
      singular_values, residual_variance, unidentified, optimizer, jacobian, converged)``.

    Warns if the loss does not depend on some parameter leaves (gradient identically zero at ``params0``), and
    names the parameters or combinations the data do not determine at the fit.
    Raises ``ValueError`` for observation times off the grid, shapes that do not match, or a bad option.
    """
    start = time.perf_counter()
    steps = check_steps(steps)
    if is_tracer(dt):
        raise ValueError("fit: dt must be a concrete number (the observation grid is built from it on the host)")
    check_dt(dt)
    dt = float(np.asarray(dt))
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
    # the loss normalization and the number N of residuals that carry data (weight > 0, inside a window)
    n_obs = B * float(np.sum(np.asarray(data["mask"])))
    n_resid = int(n_obs) * (int(np.count_nonzero(w_q)) + (int(np.count_nonzero(w_v)) if has_qdot else 0))

    def residuals(phys, data):
        """The weighted residuals ``r = √w (simulated − observed)`` at every observation time of every window (zero
        where masked), flattened: ``loss = Σ r² / (B Σ mask)``. ``phys`` holds the parameters themselves."""
        L = model(phys["params"])
        q0 = phys.get("q0", data["q_start"]).reshape(B * n_win, n)
        v0 = phys.get("qdot0", data["v_start"]).reshape(B * n_win, n)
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

        m = data["mask"][None, :, :, None]
        r = [(jnp.sqrt(data["w_q"]) * (take(qs) - data["q"]) * m).ravel()]
        if data["v"] is not None:
            r.append((jnp.sqrt(data["w_v"]) * (take(vs) - data["v"]) * m).ravel())
        return jnp.concatenate(r)

    def physical(theta):
        return {**theta, "params": to_params(theta["params"])}

    def physical_mask(theta):  # True at the entries of theta fitted in log space
        mask = {key: jnp.zeros(x.shape, bool) for key, x in theta.items() if key != "params"}
        return {**mask, "params": jax.tree_util.tree_map(lambda m, x: jnp.full(x.shape, m), pos, theta["params"])}

    def objective(theta, data):
        return jnp.sum(residuals(physical(theta), data) ** 2) / n_obs

    # Jacobians of the residuals with respect to the parameters themselves (not their logs) and the free initial
    # states, flattened in ravel_pytree order: params first (tree_leaves order, each leaf raveled), then q0, qdot0.
    x0, unravel = jax.flatten_util.ravel_pytree(physical(theta0))
    k_total = int(x0.size)
    k_params = int(jax.flatten_util.ravel_pytree(params0)[0].size)
    # forward mode costs k_total tangents through the integrator, reverse mode one cotangent per residual
    jac_mode = "fwd" if k_total <= n_resid else "bwd"

    def value_and_jacobian(x, data):
        def f(x):
            r = residuals(unravel(x), data)
            return r, r

        J, r = (jax.jacfwd if jac_mode == "fwd" else jax.jacrev)(f, has_aux=True)(x)
        return r, J

    @jax.custom_jvp
    def residuals_flat(x, data):
        return residuals(unravel(x), data)

    @residuals_flat.defjvp
    def _(primals, tangents):
        # The Jacobian materialized by one vectorized forward pass (jacfwd), so that optimistix's linearization is a
        # product with J: this compiles about twice as fast as linearize-then-vmap through the integrator.
        x, data = primals
        r, J = value_and_jacobian(x, data)
        return r, J @ tangents[0]

    name = _optimizer_name(optimizer, k_total)
    every = log_every if log_every is not None else max(1, steps // 10)
    if not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"log_every must be a positive integer, got {log_every!r}")
    converged = None
    J = None
    least_squares = name in _LEAST_SQUARES or isinstance(optimizer, optx.AbstractGaussNewton)
    if least_squares:
        solver = optimizer if isinstance(optimizer, optx.AbstractGaussNewton) else _LEAST_SQUARES[name]()
        resid = residuals_flat if jac_mode == "fwd" else lambda x, data: residuals(unravel(x), data)

        def host(i, loss, params):
            if progress:
                print(f"fit: step {int(i)}/{steps}  loss {float(loss):.6g}", flush=True)
            return np.bool_(callback is not None and bool(callback(int(i), float(loss), params)))

        theta, after, done, converged, r, J_u = _least_squares(
            solver,
            lambda theta, data: (resid(jax.flatten_util.ravel_pytree(physical(theta))[0], data), None),
            theta0,
            data,
            {"jac": jac_mode},
            steps,
            n_obs,
            every,
            host if (progress or callback is not None) else None,
            lambda theta: to_params(theta["params"]),
        )
        if not np.isfinite(after[0]):
            raise ValueError(f"the loss at params0 is not finite ({after[0]}): check params0, dt and the model")
        # step 0 only evaluates params0, so the loss before step i is the loss after step i − 1
        history = [after[:1], after[: done - 1]]
        loss = after[done - 1]
        params = to_params(theta["params"])
        # ∂r/∂p = ∂r/∂u / p for the leaves fitted as p = exp(u)
        x_fit = np.asarray(jax.flatten_util.ravel_pytree(physical(theta))[0])
        logs = np.asarray(jax.flatten_util.ravel_pytree(physical_mask(theta))[0], bool)
        J = np.where(logs, J_u / np.where(logs, x_fit, 1.0), J_u)
        g = jax.tree_util.tree_map(
            lambda m, gi, p: gi * p if m else gi, pos, unravel(jnp.asarray(2.0 * (J.T @ r) / n_obs))["params"], params
        )
        _warn_unused(unravel(jnp.linalg.norm(jnp.asarray(J), axis=0))["params"])
    else:
        theta, history, loss, done, g = _optax_loop(
            optimizer, name, objective, theta0, data, steps, learning_rate, every, progress, callback, to_params
        )
        params = to_params(theta["params"])
    unc = {}
    if uncertainty if uncertainty is not None else k_total <= _UNCERTAINTY_MAX_PARAMS:
        if J is None:
            r, J = jax.jit(value_and_jacobian)(jax.flatten_util.ravel_pytree(physical(theta))[0], data)
        unc = _uncertainty(np.asarray(J), np.asarray(r), params, k_params, n_resid, rcond)
    grad_norm = jax.tree_util.tree_map(lambda x: float(jnp.linalg.norm(jnp.ravel(x))), g)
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
        optimizer=name,
        jacobian=jac_mode if least_squares else None,
        converged=converged,
        **unc,
    )


# LM is the default below this many fitted numbers (parameters plus free window states); see ``fit``.
_LM_DEFAULT_MAX_PARAMS = 64
# the covariance needs a dense (N, k) Jacobian: by default only for this many fitted numbers
_UNCERTAINTY_MAX_PARAMS = 1000
# a parameter takes part in a null direction when its weight there exceeds this (unit vector, scaled coordinates)
_NULL_WEIGHT = 1e-3
# the warning names at most this many parameters per direction, and lists at most this many directions
_NAMES_SHOWN = 4

_LEAST_SQUARES = {
    # Cauchy termination: the step and the change of the residuals both below atol + rtol·size
    "levenberg_marquardt": lambda: optx.LevenbergMarquardt(rtol=1e-8, atol=1e-10),
    "gauss_newton": lambda: optx.GaussNewton(rtol=1e-8, atol=1e-10),
}
_OPTAX = ("lbfgs", "adam")


def _optimizer_name(optimizer, k_total: int) -> str:
    if optimizer is None:
        return "levenberg_marquardt" if k_total <= _LM_DEFAULT_MAX_PARAMS else "lbfgs"
    if isinstance(optimizer, str):
        if optimizer not in _LEAST_SQUARES and optimizer not in _OPTAX:
            raise ValueError(
                f"optimizer must be None, one of {sorted([*_LEAST_SQUARES, *_OPTAX])}, an optax transformation or "
                f"an optimistix Gauss–Newton solver, got {optimizer!r}"
            )
        return optimizer
    return type(optimizer).__name__


def _least_squares(solver, fn, y0, args, options, steps: int, n_obs: float, every: int, hook, to_params):
    """Up to ``steps`` iterations of an optimistix Gauss–Newton-type solver (Levenberg–Marquardt, Gauss–Newton), by
    its ``init``/``step``/``terminate`` interface: the loop that ``optx.least_squares`` runs, written out so that the
    loss of every accepted iterate is recorded and the progress hook runs between steps.

    ``fn(y, args) -> (residuals, None)``. Returns ``(y, losses_after (done,), done, converged, r, J)`` with NumPy
    ``losses_after[i]``, the loss after step ``i`` (step 0 only evaluates ``y0``: it is the loss at ``y0``), and the
    residuals ``r (N,)`` and Jacobian ``J (N, K)`` (columns in ``ravel_pytree(y)`` order) at the returned ``y``.
    """

    @jax.jit
    def run(y0, args):
        f_struct, aux_struct = jax.eval_shape(fn, y0, args)
        state = solver.init(fn, y0, args, options, f_struct, aux_struct, frozenset())
        dynamic, static = partition(state)

        def cond(carry):
            i, _, _, _, stop = carry
            return (i < steps) & ~stop

        def body(carry):
            i, y, dynamic, losses, _ = carry
            y, state, _ = solver.step(fn, y, args, options, combine(dynamic, static), frozenset())
            terminate, result = solver.terminate(fn, y, args, options, state, frozenset())
            loss = jnp.sum(state.f_info.residual**2) / n_obs  # at the accepted y
            losses = losses.at[i].set(loss)
            stop = terminate | (result != optx.RESULTS.successful)
            if hook is not None:
                stop = stop | jax.lax.cond(
                    ((i + 1) % every == 0) | stop | (i + 1 == steps),
                    lambda: io_callback(
                        hook, jax.ShapeDtypeStruct((), jnp.bool_), i + 1, loss, to_params(y), ordered=True
                    ),
                    lambda: jnp.array(False),
                )
            return i + 1, y, partition(state)[0], losses, stop

        losses = jnp.full((steps,), jnp.nan, f_struct.dtype)
        i, y, dynamic, losses, _ = jax.lax.while_loop(cond, body, (jnp.array(0), y0, dynamic, losses, False))
        state = combine(dynamic, static)
        terminate, result = solver.terminate(fn, y, args, options, state, frozenset())
        converged = terminate & (result == optx.RESULTS.successful)
        return y, losses, i, converged, state.f_info.residual, state.f_info.jac.as_matrix()

    y, losses, done, converged, r, J = run(y0, args)
    done = int(done)
    return y, np.asarray(losses[:done]), done, bool(converged), np.asarray(r), np.asarray(J)


def _optax_loop(optimizer, name, objective, theta, data, steps, learning_rate, every, progress, callback, to_params):
    """``steps`` optax updates in one compiled ``lax.fori_loop``, split into calls of ``every`` steps only for
    ``progress``/``callback``. Returns ``(theta, [losses], loss, steps taken, ∂loss/∂theta["params"])``."""
    if name == "lbfgs":
        optimizer = default_optimizer()
    elif name == "adam":
        optimizer = adam_optimizer(steps, learning_rate)
    opt = optax.with_extra_args_support(optimizer)
    value_and_grad = jax.value_and_grad(objective)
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
        dtype = jax.tree_util.tree_leaves(theta)[0].dtype
        init = (theta, opt_state, jnp.full((chunk,), jnp.nan, dtype), jnp.zeros((), dtype), zero_g)
        theta, opt_state, losses, loss, g = jax.lax.fori_loop(0, count + 1, body, init)
        return theta, opt_state, losses, loss, g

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
    return theta, history, float(loss), done, g["params"]


def _flat_names(params) -> list[str]:
    """``params['m']``, ``params['W'][1, 2]``, ...: one name per entry, in the flattened order (tree_leaves order,
    each leaf raveled in C order)."""
    names = []
    for path, x in jax.tree_util.tree_flatten_with_path(params)[0]:
        base = "params" + jax.tree_util.keystr(path)
        shape = np.shape(x)
        if shape == ():
            names.append(base)
        else:
            names.extend(f"{base}[{', '.join(map(str, i))}]" for i in np.ndindex(shape))
    return names


def _uncertainty(J: np.ndarray, r: np.ndarray, params, k: int, n_resid: int, rcond: float | None) -> dict:
    """Gauss–Newton covariance of the fitted parameters and their identifiability, from the Jacobian ``J (N, K)``
    of the residuals ``r`` with respect to ``(params, free initial states)`` at the fit; the first ``k`` columns are
    the parameters.

    The free initial states are nuisance parameters. They are profiled out: the parameter columns are projected on
    the complement of the states' columns, ``J̃_p = (I − U_s U_sᵀ) J_p``, whose ``(J̃_pᵀ J̃_p)⁻¹`` is exactly the
    parameter block of ``(JᵀJ)⁻¹``. Each column is then scaled by ``|p_i|`` (1 where ``p_i = 0``), so that the rank
    decision is on relative sensitivities ``∂r/∂ln p`` and does not depend on units. Directions with singular value
    ``s ≤ rcond · s_max`` are not determined by the data; ``rcond`` defaults to ``√ε`` of the data's dtype.
    """
    dtype = jax.tree_util.tree_leaves(params)[0].dtype
    _, unravel = jax.flatten_util.ravel_pytree(params)
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(r))):  # a diverged fit: nothing to say
        return {
            "covariance": jnp.full((k, k), jnp.nan, dtype),
            "stderr": unravel(jnp.full((k,), jnp.nan, dtype)),
            "singular_values": jnp.full((min(k, J.shape[0]),), jnp.nan, dtype),
            "residual_variance": float("nan"),
        }
    if rcond is None:
        rcond = float(np.sqrt(np.finfo(dtype).eps))
    J = J.astype(np.float64)
    r = r.astype(np.float64)
    Jp, Js = J[:, :k], J[:, k:]
    rank_s = 0
    if Js.shape[1]:
        U, s, _ = np.linalg.svd(Js, full_matrices=False)
        U = U[:, s > rcond * s[0]] if s[0] > 0 else U[:, :0]
        rank_s = U.shape[1]
        Jp = Jp - U @ (U.T @ Jp)
    p = np.asarray(jax.flatten_util.ravel_pytree(params)[0], np.float64)
    d = np.where(p != 0, np.abs(p), 1.0)
    _, s, Vt = np.linalg.svd(Jp * d, full_matrices=False)
    good = s > rcond * s[0] if s[0] > 0 else np.zeros(s.shape, bool)
    dof = n_resid - rank_s - int(good.sum())
    sigma2 = float(r @ r) / dof if dof > 0 else np.inf
    V = Vt[good].T / s[good]
    cov = sigma2 * (d[:, None] * (V @ V.T) * d[None, :])
    flagged = np.zeros(k, bool)
    names = _flat_names(params)
    messages = []
    for v, sv in zip(Vt[~good], s[~good]):
        v = v / v[np.argmax(np.abs(v))]  # the largest weight is +1
        part = np.abs(v) > _NULL_WEIGHT
        flagged |= part
        rel = sv / s[0] if s[0] > 0 else 0.0
        # largest weights first (ties, to 3 digits, in the flattened order)
        idx = np.flatnonzero(part)[np.argsort(-np.round(np.abs(v[part]), 3), kind="stable")]
        if idx.size == 1:
            messages.append(
                f"{names[idx[0]]} is not determined by the data (relative singular value {rel:.1e}): the residuals "
                "do not depend on it"
            )
        else:
            shown = idx[:_NAMES_SHOWN]
            combo = "".join(f"{' − ' if v[i] < 0 else ' + '}{abs(v[i]):.3g}·δ{names[i]}/{names[i]}" for i in shown)
            more = f" + ({idx.size - shown.size} more)" if idx.size > shown.size else ""
            messages.append(
                f"the data do not determine a combination of {', '.join(names[i] for i in shown)}"
                f"{f' and {idx.size - shown.size} more' if more else ''} (relative singular value {rel:.1e}): the "
                f"residuals do not change along the relative direction {combo.removeprefix(' + ')}{more}"
            )
    if len(messages) > _NAMES_SHOWN:  # typical of neural networks: say how many, not each
        listed = [names[i] for i in np.flatnonzero(flagged)]
        text = (
            f"{len(messages)} of {k} parameter directions are not determined by the data (relative singular values "
            f"≤ {rcond:.1e}), involving {len(listed)} parameters ({', '.join(listed[:_NAMES_SHOWN])}, ...)"
        )
    else:
        text = "; ".join(messages)
    if messages:
        warnings.warn(
            f"{text}. Their stderr is inf. Fix them (leave them out of params) or add data that separates them.",
            UserWarning,
            stacklevel=3,
        )
    cov[flagged, :] = np.inf
    cov[:, flagged] = np.inf
    return {
        "covariance": jnp.asarray(cov, dtype),
        "stderr": unravel(jnp.asarray(np.sqrt(np.diag(cov)), dtype)),
        "singular_values": jnp.asarray(s, dtype),
        "residual_variance": sigma2,
        "unidentified": tuple(messages),
    }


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
