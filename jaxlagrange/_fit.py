"""``jl.fit``: parameters of a Lagrangian model from measured trajectories, by multiple shooting and autodiff.

The stages, each in its own function or module: the observations and the window plan (``_shooting``), the
parametrization (log space for positive leaves), the residual function (``_shooting.shooting``), the solver
(``_fit_solve``: a Levenberg–Marquardt that exploits the block structure of multiple shooting, the optax loops,
optimistix instances), and the uncertainty at the returned point (``_identify``), whatever optimizer got there.

The loss is a sum of squares of residuals ``r`` (weighted misfits), so by default it is minimized by
Levenberg–Marquardt on ``r``, with Jacobians by forward-mode autodiff through the integrator. The same Jacobian at
the fit gives the convergence criterion, the Gauss–Newton covariance ``σ² (JᵀJ)⁻¹`` of the parameters, and which
of them, or which combinations, the data do not determine.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx

from . import _continuity as cont
from . import _fit_solve as solve
from ._checks import check_dt, check_steps
from ._compile_cache import cached
from ._fit_result import Convergence, FitResult, warn_caller
from ._identify import flat_names
from ._identify import uncertainty as _uncertainty
from ._pytree import is_tracer
from ._shooting import control_knots, free_states, grid_indices, observations, shooting, window_plan, window_states
from ._shooting import weights as _weights
from ._system import System

# Levenberg–Marquardt is the default up to this many parameter entries (the window states do not count: they
# are eliminated window by window); its dense k × k solve per step is what grows with k
_LM_DEFAULT_MAX_PARAMS = 500
_LEAST_SQUARES = ("levenberg_marquardt", "gauss_newton")
_OPTAX = ("lbfgs", "adam")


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


def optimizer_name(optimizer, k_params: int) -> str:
    """The name of the optimizer ``fit`` runs: ``None`` is ``"levenberg_marquardt"`` up to ``_LM_DEFAULT_MAX_PARAMS``
    parameter entries, else ``"lbfgs"``."""
    if optimizer is None:
        return "levenberg_marquardt" if k_params <= _LM_DEFAULT_MAX_PARAMS else "lbfgs"
    if isinstance(optimizer, str):
        if optimizer not in _LEAST_SQUARES and optimizer not in _OPTAX:
            raise ValueError(
                f"optimizer must be None, one of {sorted([*_LEAST_SQUARES, *_OPTAX])}, an optax transformation or "
                f"an optimistix Gauss–Newton solver, got {optimizer!r}"
            )
        return optimizer
    return type(optimizer).__name__


class Parametrization(NamedTuple):
    """The parameters as the solvers see them: ``x (k,)``, the flattened entries, with ``log`` marking those fitted
    as ``θ = exp(x)`` (``positive``). ``params(x)`` rebuilds the pytree."""

    x0: jax.Array
    log: np.ndarray
    unravel: Callable

    def params(self, x):
        return self.unravel(jnp.where(self.log, jnp.exp(x), x))

    def values(self, x) -> np.ndarray:
        """The parameter entries themselves (NumPy, on the host)."""
        x = np.asarray(x)
        return np.where(self.log, np.exp(np.where(self.log, x, 0.0)), x)


def parametrization(params0, positive, dtype) -> Parametrization:
    """Flatten ``params0`` (cast to ``dtype``) and mark the leaves fitted in log space (``positive``: a bool or a
    pytree prefix of bools); those must start positive."""
    for path, x in jax.tree_util.tree_flatten_with_path(params0)[0]:
        kind = np.asarray(x).dtype.kind if not isinstance(x, jax.Array) else np.dtype(x.dtype).kind
        if kind not in "biuf" or isinstance(x, bool):
            raise ValueError(
                f"params0{jax.tree_util.keystr(path)} must be real numbers (floats) to be fitted, got {x!r}"
            )
    params0 = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), params0)
    if not jax.tree_util.tree_leaves(params0):
        raise ValueError("params0 has no array leaves to fit")
    if isinstance(positive, bool):
        pos = jax.tree_util.tree_map(lambda _: positive, params0)
    else:
        try:
            pos = jax.tree_util.tree_map(
                lambda m, sub: jax.tree_util.tree_map(lambda _: bool(m), sub), positive, params0
            )
        except (ValueError, TypeError) as e:
            raise ValueError(
                "positive must be a bool or a pytree of bools with the structure of params0 (or a prefix of it)"
            ) from e
    for (path, x), m in zip(jax.tree_util.tree_flatten_with_path(params0)[0], jax.tree_util.tree_leaves(pos)):
        if m and not np.all(np.asarray(x) > 0):
            raise ValueError(f"positive: params0{jax.tree_util.keystr(path)} must be > 0 to be fitted in log space")
    p0, unravel = jax.flatten_util.ravel_pytree(params0)
    marks = jax.tree_util.tree_map(lambda m, x: jnp.full(x.shape, m), pos, params0)
    log = np.asarray(jax.flatten_util.ravel_pytree(marks)[0], bool)
    return Parametrization(jnp.where(log, jnp.log(jnp.where(log, p0, 1.0)), p0), log, unravel)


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


def _tolerances(given) -> solve.Tolerances:
    given = {} if given is None else given
    if not isinstance(given, dict) or set(given) - set(solve.Tolerances._fields):
        raise ValueError(f"tolerances must be a dict with keys among {solve.Tolerances._fields}, got {given!r}")
    tol = solve.Tolerances(**given)
    if not (tol.gtol >= 0 and tol.xtol >= 0 and tol.explode > 1 and tol.ctol >= 0):
        raise ValueError(f"tolerances: gtol, xtol and ctol must be >= 0 and explode > 1, got {tol}")
    return tol


def _check_options(steps, dt, window, log_every):
    steps = check_steps(steps)
    if is_tracer(dt):
        raise ValueError("fit: dt must be a concrete number (the observation grid is built from it on the host)")
    check_dt(dt)
    if window is not None and (not isinstance(window, (int, np.integer)) or isinstance(window, bool) or window < 1):
        raise ValueError(
            f"window must be a positive integer (observation intervals per window) or None, got {window!r}"
        )
    every = log_every if log_every is not None else max(1, steps // 10)
    if not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"log_every must be a positive integer, got {log_every!r}")
    return steps, float(np.asarray(dt)), int(every)


def fit(
    model: Callable[[Any], Callable],
    params0,
    observed,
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
    tolerances: dict | None = None,
    controls=None,
    continuity: bool | None = None,
    **simulate_options,
) -> FitResult:
    """Fit ``params`` so that ``model(params)`` reproduces the measured trajectories: by default the
    maximum-likelihood estimate of the whole-trajectory output-error problem, by multiple shooting with
    continuity (Bock's method).

    The estimator: the observations ``(t_i, q_i, q̇_i)`` are the simulated motion plus independent Gaussian noise,
    and the estimate minimizes the weighted squared misfit of the whole trajectory simulated from its first state,

        ``loss = (1/N) Σ_{traj, i} [ Σ_a w_q,a (q_a(t_i) − q_a,i)² + w_q̇,a (q̇_a(t_i) − q̇_a,i)² ]``,

    that is ``loss = Σ r² / N_obs`` for the residual vector ``r = √w (simulated − observed)``: with the weights
    ``(1/σ_q², 1/σ_q̇²)`` this is the maximum-likelihood estimate, the one single shooting (``window=None``) and
    SciPy's ``least_squares`` on the same residuals find. The observations are cut into windows of ``window``
    intervals, each simulated with ``jl.simulate(model(params), q_sj, q̇_sj, t0=t_sj, dt=dt, ...)`` from its own
    state; with ``continuity`` (the default) those states are unknowns tied by the conditions "end of window
    ``j`` = start of window ``j + 1``", enforced by a constrained Gauss–Newton step (``_continuity``) and met at
    convergence (``FitResult.continuity_defect``). The minimum is then the single-shooting one, and so are the
    covariance and standard errors; the windows only keep each simulation short while the iterates are far
    off, which is what makes chaotic or unstable systems and poor starts tractable. With ``continuity=False``
    the windows are free (each window its own experiment, its state fitted to its own data): a different and
    weaker estimator, with much wider intervals, for records with gaps or separate experiments.

    Levenberg–Marquardt (the default) iterates on ``r`` with Jacobians by forward-mode autodiff through the
    integrator, eliminating the window states onto the parameters (condensing under the continuity conditions,
    or a Schur complement for free windows): the cost grows linearly with the number of windows. Measured on a
    chirp-driven cart-pole from positions only (``benchmarks/bench_fit_cartpole.py``) it reaches the truth in
    about 10 steps, where L-BFGS after 200 is still several standard errors off. With an optax optimizer
    (``"lbfgs"``, ``"adam"``) the loop runs ``steps`` updates on free windows; ``progress``/``callback`` split
    it into calls of ``log_every`` steps.

    Compiled programs are kept across calls (``_compile_cache``), keyed on the traced program: its operations,
    shapes, dtypes and static values, the pytree structures, and the values of the constants the model
    captures. A second fit of the same model structure to new data of the same shapes, even through a fresh
    ``lambda p: jl.System(...)`` or from another ``params0``, compiles nothing.

    Every fit ends with the same check at the returned point, whatever the optimizer (``FitResult.convergence``):
    ``converged`` is True when the Gauss–Newton step from there is at most ``gtol`` standard errors long, else
    False with a ``UserWarning`` giving the criterion's values. A fit whose parameters explode, or whose loss turns
    non-finite, stops, keeps its best iterate and says why. Then the Gauss–Newton uncertainty (see ``FitResult``):
    the covariance ``σ² (JᵀJ)⁻¹``, standard errors, Student-t intervals (``interval``), delta-method standard
    errors of any function of the parameters (``stderr_of``), and which parameters or combinations the data do
    not determine, structurally or practically (``identifiability``; a ``jl.IdentifiabilityWarning`` names them).

    Args:
      model: ``model(params) -> Lagrangian or jl.System`` (a System's forces and constraints are used).
      params0: initial parameters, any pytree of floats.
      observed: ``jl.Trajectory`` with ``t (S,)``, ``q (..., S, n)`` and ``qdot (..., S, n)`` or ``None``. Leading
        axes are several trajectories of the same system (the same ``t``).
      dt: the integration step; every observation time must be ``t[0] + k·dt`` for an integer ``k``.
      optimizer: ``None`` (default): ``"levenberg_marquardt"`` up to 500 parameter entries (however many window
        states), else ``"lbfgs"``. ``"levenberg_marquardt"``, ``"gauss_newton"`` (undamped full steps: for a
        good starting point), or an optimistix Gauss–Newton-type solver instance (dense: no block structure).
        ``"lbfgs"`` for ``default_optimizer()``; ``"adam"`` for ``adam_optimizer(steps, learning_rate)``; or any
        optax transformation (it may use the extra ``value``, ``grad`` and ``value_fn`` arguments).
      steps: the most optimizer steps (Levenberg–Marquardt typically converges in 5–20 on these problems).
      method: integrator, as in ``jl.simulate``.
      window: observation intervals per shooting window; ``None`` for a single window (single shooting). With
        continuity the estimate does not depend on it; shorter windows are more robust for chaotic or unstable
        motion and far starts, at ``2n`` more unknowns per window.
      weights: ``(w_q, w_qdot)``, scalars or ``(n,)``; default ``(1, 1)``, or ``(1, 0)`` without ``observed.qdot``.
        With noise ``σ_q``, ``σ_q̇`` the maximum-likelihood choice is ``(1/σ_q², 1/σ_q̇²)``.
      free_initial: which window initial states are fitted too: ``"qdot"`` (velocities, started from finite
        differences of the observed positions), ``"state"`` (positions and velocities), ``None`` (all taken from
        the observations). ``"auto"`` is ``"state"`` when ``observed.qdot`` is ``None``, else ``None``. With
        continuity it applies to each trajectory's first state only (the later windows' states are fixed by the
        conditions).
      positive: ``True``, or a pytree of bools like ``params0`` (a prefix is enough): those leaves are fitted as
        ``exp(u)``, so they stay positive and move by relative steps. Their initial values must be positive.
      learning_rate: peak step size of ``"adam"`` (in units of the parameters, or of their log).
      progress: print the loss every ``log_every`` steps (default ``steps // 10``).
      callback: ``callback(step, loss, params)`` every ``log_every`` steps; returning ``True`` stops the fit (for
        Levenberg–Marquardt, ``params`` arrive as NumPy arrays, from inside the compiled loop).
      uncertainty: compute the covariance and identifiability at the fit (default True).
      rcond: relative singular-value threshold for a structurally undetermined direction; default ``√ε`` of the
        data's dtype (1.5e-8 in float64, 3.5e-4 in float32).
      tolerances: a dict overriding ``gtol=1e-2``, ``xtol=1e-10`` (the convergence criterion, see
        ``FitResult.convergence``) and ``explode=1e8`` (the factor by which a parameter may move from its start
        before the fit stops as diverged).
      controls: the logged input, ``(R, k)`` or ``(..., R, k)`` with the batch axes of ``observed.q``, held
        (zero-order hold) over whole integration steps. ``R = S − 1``: row ``i`` is held from ``t_i`` to
        ``t_{i+1}`` (one row per observation interval). Otherwise ``R`` must divide the number of integration
        steps ``(t[-1] − t[0])/dt``: row ``i`` is held over ``h = steps/R`` steps from ``t[0] + i·h·dt`` (an
        input logged faster than the observations, up to one row per step of ``dt``); any other ``R`` is a
        ``ValueError``. The model's forces then take it, ``Q(q, qdot, t, u)``, as in
        ``jl.simulate(..., controls=U)``.
      continuity: ``None`` (default): ``True`` with the least-squares optimizers, ``False`` with the others.
        ``True``: every window's full state is an unknown, tied to the end of the window before by the
        continuity conditions (the maximum-likelihood estimate of the whole trajectory, see above; within each
        trajectory of a batch, never across them). ``False``: free windows, each its own experiment.
      simulate_options: passed to ``jl.simulate`` (``constraints``, ``forces``, ``checkpoint``, ``solver``, ...).

    Returns:
      a ``FitResult``.

    Warns (``UserWarning``) if the loss does not depend on some parameter leaves or the fit did not converge; an
    ``IdentifiabilityWarning`` names undetermined or weak parameters and combinations. The warnings point at the
    caller's line. Raises ``ValueError`` for observation times off the grid, shapes that do not match, a bad option.
    """
    start = time.perf_counter()
    steps, dt, every = _check_options(steps, dt, window, log_every)
    tol = _tolerances(tolerances)
    # observations → window plan → parameters → residual function
    obs = observations(observed)
    grid = grid_indices(obs.t, dt)
    plan = window_plan(grid, window)
    n = obs.q.shape[-1]
    w_q, w_v = _weights(weights, n, obs.has_qdot, obs.dtype)
    free = free_states(free_initial, obs.has_qdot)
    par = parametrization(params0, positive, obs.dtype)
    _check_model(model, par.params(par.x0), n, obs.dtype)
    knots = control_knots(controls, obs, plan, grid)
    name = optimizer_name(optimizer, int(par.x0.size))
    tied = _continuity_option(continuity, name, plan)
    sh = shooting(
        model, obs, plan, w_q, w_v, free, dt=dt, method=method, controls=knots, simulate_options=simulate_options,
        continuity=tied,
    )  # fmt: skip

    def R(x, s, data):
        return sh.residuals(par.params(x), s, data)

    hook = _reporter(par, steps, progress, callback)
    unc = uncertainty is None or uncertainty
    if tied:
        return _fit_tied(par, sh, obs, plan, free, tol, name, steps, every, hook, unc, rcond, start)
    # → solver
    x, s, losses, done, code, culprit, lin = _solve(
        optimizer, name, R, par, sh, tol, steps=steps, every=every, learning_rate=learning_rate, report=hook
    )
    # → convergence and uncertainty at the returned point
    if lin is None:
        lin = cached(lambda x, s, data: solve.linearize(R, x, s, data))(x, s, sh.data)
    dof = sh.n_resid - int(x.size) - (0 if s is None else int(s.size))
    crit = solve.criterion_jit(lin, x, s, dof)
    return _finish(
        par, sh, lin, x, s, window_states(obs, plan, free, s), crit, losses, done, code, culprit, name, tol,
        uncertainty=unc, rcond=rcond, start=start,
    )  # fmt: skip


def _continuity_option(continuity, name: str, plan) -> bool:
    """Whether the windows are tied: ``continuity`` (``None``: with the least-squares solvers, which are the ones
    that enforce it), and only with more than one window."""
    if continuity is not None and not isinstance(continuity, (bool, np.bool_)):
        raise ValueError(f"continuity must be True, False or None, got {continuity!r}")
    if continuity and name not in _LEAST_SQUARES:
        raise ValueError(
            f"continuity=True needs optimizer='levenberg_marquardt' or 'gauss_newton' (got {name!r}): pass "
            "continuity=False (free windows) or window=None (single shooting)"
        )
    on = name in _LEAST_SQUARES if continuity is None else bool(continuity)
    return on and plan.starts.size > 1


def _reporter(par, steps, progress, callback):
    """``report(i, loss, x) -> stop`` for progress and the callback, or ``None`` without either."""
    if not (progress or callback is not None):
        return None

    def report(i, loss, x):
        if progress:
            print(f"fit: step {int(i)}/{steps}  loss {float(loss):.6g}", flush=True)
        return np.bool_(callback is not None and bool(callback(int(i), float(loss), par.unravel(par.values(x)))))

    return report


def _fit_tied(par, sh, obs, plan, free, tol, name, steps, every, report, unc, rcond, start):
    """Multiple shooting with continuity (``_continuity``): a first pass with the windows free (every window state
    fitted, a robust start for the states), then the constrained Levenberg–Marquardt from there, both on one
    compiled Jacobian (and no other program of the model: trials are linearized, not evaluated first, since a
    second compile of a robot's residuals costs more than the tangents of its rejected trials). Returns the
    ``FitResult`` of the constrained problem."""
    B, W, n = obs.q.shape[0], plan.starts.size, obs.q.shape[-1]

    def F(x, s, data):
        return sh.outputs(par.params(x), s, data)

    lin_chain = cached(lambda x, s, data: cont.linearize_chain(F, x, s, data))
    bounds = solve.Bounds(par.x0, jnp.asarray(par.log), tol.explode)
    opts = solve.LevenbergMarquardt(gauss_newton=name == "gauss_newton")
    common = {"steps": steps, "n_obs": sh.n_obs, "bounds": bounds, "every": every}
    # free windows first, to a loose tolerance (one standard error of that estimator): short simulations from
    # states fitted to their own window stay near the data however far params0 is
    loose = tol._replace(gtol=max(tol.gtol, 1.0))
    dof_free = sh.n_resid - int(par.x0.size) - int(sh.s0.size)
    x, s, losses0, done0, code0, culprit, _ = solve.levenberg_marquardt(
        opts, loose, None, par.x0, sh.s0, sh.data, dof=dof_free, report=report,
        lin_fn=lambda x, s, data: lin_chain(x, s, data).lin, **common,
    )  # fmt: skip
    if code0 in (solve.DIVERGED, solve.NONFINITE):
        x, s = par.x0, sh.s0
    # one step count and one cap for both passes, as the callback and progress see them
    later = None if report is None else (lambda i, loss, x: report(done0 + i, loss, x))
    common["steps"] = 0 if code0 == solve.CALLBACK else steps - done0
    E = cont.first_state_selection(free, n)
    fixed = jnp.asarray(E.sum(1) == 0)  # components of each trajectory's first state taken from the data
    first = jnp.arange(B * W) % W == 0
    s = jnp.where(first[:, None] & fixed[None, :], sh.s0, s)
    dof = sh.n_resid - int(par.x0.size) - B * E.shape[1]
    x, s, losses, done, code, culprit, cd, crit = cont.constrained_levenberg_marquardt(
        opts, tol, lin_chain, x, s, sh.data, E, B, W, dof=dof, report=later, **common
    )
    if code0 == solve.CALLBACK and code == solve.EXHAUSTED:
        code = solve.CALLBACK
    z = None if E.shape[1] == 0 else s.reshape(B, W, -1)[:, 0] @ jnp.asarray(E, s.dtype)
    return _finish(
        par, sh, cd.lin, x, z, window_states(obs, plan, "state", s), crit, np.concatenate([losses0, losses]),
        done0 + done, code, culprit, name, tol, uncertainty=unc, rcond=rcond, start=start,
    )  # fmt: skip


def _solve(optimizer, name, R, par, sh, tol, *, steps, every, learning_rate, report):
    """Run the chosen solver from ``(par.x0, sh.s0)``; returns ``(x, s, losses, done, code, culprit, lin)`` (``lin``
    the Jacobian at the returned point when the solver has it, else ``None``)."""
    bounds = solve.Bounds(par.x0, jnp.asarray(par.log), tol.explode)
    common = {"steps": steps, "n_obs": sh.n_obs}
    if isinstance(optimizer, optx.AbstractGaussNewton):
        out = solve.optimistix_loop(optimizer, R, par.x0, sh.s0, sh.data, report=report, every=every, **common)
        return (*out, None)
    if name in _LEAST_SQUARES:
        opts = solve.LevenbergMarquardt(gauss_newton=name == "gauss_newton")
        dof = sh.n_resid - int(par.x0.size) - (0 if sh.s0 is None else int(sh.s0.size))
        return solve.levenberg_marquardt(
            opts, tol, R, par.x0, sh.s0, sh.data, dof=dof, bounds=bounds, report=report, every=every, **common,
        )  # fmt: skip
    transform = {"lbfgs": default_optimizer, "adam": lambda: adam_optimizer(steps, learning_rate)}.get(name)
    transform = optimizer if transform is None else transform()
    out = solve.optax_loop(transform, R, par.x0, sh.s0, sh.data, bounds=bounds, every=every, report=report, **common)
    return (*out, None)


_ADVICE = {
    "steps exhausted": "Give more steps (or use the default optimizer, Levenberg–Marquardt)",
    "stopped by the callback": "The callback stopped it",
    "stalled": "Check the model and params0; a parameter the data do not determine can stall it",
    "diverged": "Start closer, fix the parameters the data do not determine, or add data that excites them",
}


def _advice(reason: str, name: str) -> str:
    if reason == "steps exhausted" and name in _LEAST_SQUARES:
        return "Give more steps or a better params0"
    return _ADVICE.get(reason.split(":")[0], "Give more steps or a better params0")


_REASONS = {
    solve.CONVERGED: "converged",
    solve.EXHAUSTED: "steps exhausted",
    solve.CALLBACK: "stopped by the callback",
    solve.STALLED: "stalled: no step lowers the loss (the damping reached its limit)",
    solve.NONFINITE: "diverged: the loss became non-finite",
}


def _reason(code: int, culprit: int, par: Parametrization, x, names, explode: float) -> str:
    if code == solve.RUNNING:  # an optimistix solver's own termination test
        return "stopped by the solver's own tolerance"
    if code != solve.DIVERGED:
        return _REASONS[code]
    p0, p = par.values(par.x0)[culprit], par.values(x)[culprit]
    return (
        f"diverged: {names[culprit]} ran away from {p0:.3g} (beyond a factor {explode:.0e} of its "
        f"start); the last iterate before it is returned, at {p:.3g}"
    )


def _finish(par, sh, lin, x, s, states, crit, losses, done, code, culprit, name, tol, *, uncertainty, rcond, start):
    """Convergence, warnings and uncertainty at the returned ``(x, s)``, from its residuals and Jacobian ``lin``
    alone (with continuity: the condensed ones, ``s`` the free part of each trajectory's first state) and the
    criterion's values ``crit`` (``(offset, step)``, or ``(offset, step, defect)`` with continuity)."""
    loss = float(jnp.sum(lin.r**2)) / sh.n_obs
    if not np.isfinite(loss):
        raise ValueError(f"the loss at params0 is not finite ({loss}): check params0, dt and the model")
    params = par.params(x)
    names = flat_names(params)
    why = _reason(code, culprit, par, x, names, tol.explode)
    tied = len(crit) == 3
    extra = (float(crit[2]), tol.ctol) if tied else ()
    conv = Convergence(float(crit[0]), float(crit[1]), tol.gtol, tol.xtol, why, *extra)
    X = np.asarray(lin.X)
    _warn_unused(params, np.linalg.norm(X.reshape(-1, X.shape[-1]), axis=0))
    if not conv.met:
        gap = f", and the largest continuity defect is {conv.defect:.3g} relative (ctol {conv.ctol:g})" if tied else ""
        warn_caller(
            f"jl.fit did not converge ({conv.reason}, after {done} {name} steps): the Gauss–Newton step from the "
            f"returned point is {conv.offset:.3g} standard errors long (gtol {conv.gtol:g}) and changes an unknown "
            f"by {conv.step:.3g} relative (xtol {conv.xtol:g}){gap}. Its standard errors are computed away from an "
            f"optimum. {_advice(conv.reason, name)}."
        )
    unc = {}
    if uncertainty:
        p = par.values(x)
        Xp = X / np.where(par.log, p, 1.0)  # ∂r/∂θ = (∂r/∂x) / θ where θ = exp(x)
        unc = _uncertainty(Xp, lin.Z, lin.r, params, sh.n_resid, rcond, conv.met)
    g = par.unravel(jnp.asarray(2.0 * np.einsum("wmk,wm->k", X, np.asarray(lin.r)) / sh.n_obs))
    return FitResult(
        params=params,
        losses=jax.device_put(np.asarray(losses)),  # no program per length (jnp.asarray compiles one)
        loss=loss,
        steps=done,
        wall_time=time.perf_counter() - start,
        grad_norm=jax.tree_util.tree_map(lambda v: float(jnp.linalg.norm(jnp.ravel(v))), g),
        initial_states=states,
        optimizer=name,
        jacobian="fwd",
        converged=conv.met,
        convergence=conv,
        continuity=tied,
        continuity_defect=conv.defect if tied else None,
        **unc,
    )


def _warn_unused(params, column_norms) -> None:
    """Warn about parameter leaves the residuals do not depend on at all (identically zero Jacobian columns at the
    returned point): almost surely a model that does not read them."""
    leaves = jax.tree_util.tree_flatten_with_path(params)[0]
    sizes = np.cumsum([0] + [int(np.size(x)) for _, x in leaves])
    spans = zip(leaves, sizes[:-1], sizes[1:])
    zero = [jax.tree_util.keystr(path) for (path, _), a, b in spans if not np.any(column_norms[a:b])]
    if not zero:
        return
    if len(zero) == len(leaves):
        msg = (
            "the loss does not depend on the parameters: its gradient is identically zero. "
            "Does model(params) use params?"
        )
    else:
        msg = f"the loss does not depend on params{', params'.join(zero)}: gradient identically zero"
    warn_caller(msg)
