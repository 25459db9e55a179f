"""The solvers of ``jl.fit``: a structured Levenberg–Marquardt, the optax loops, and optimistix solver instances;
and the convergence criterion they all share.

Unknowns: ``x (k,)``, the parameter entries (the log of those fitted in log space), and ``s (W, d)``, the free
state of each shooting window (``d = 2n``, ``n`` or none). Window ``j``'s residuals ``r_j (m,)`` depend on ``x``
and ``s_j`` only, so with ``J_j = [X_j | Z_j] = [∂r_j/∂x | ∂r_j/∂s_j]`` the normal matrix is block-arrowhead:

    JᵀJ = [[Σ_j X_jᵀX_j, X_1ᵀZ_1, …], [Z_1ᵀX_1, Z_1ᵀZ_1, 0, …], …]

and a damped step ``(JᵀJ + λD) δ = −Jᵀr`` is solved by eliminating each window's state (its ``d × d`` block
``A_j = Z_jᵀZ_j + λD_j``) onto the parameters, the Schur complement ``S = Σ_j X_jᵀX_j + λD_x − Σ_j B_jᵀ A_j⁻¹
B_j`` with ``B_j = Z_jᵀX_j``: ``S δx = −g_x + Σ_j B_jᵀ A_j⁻¹ g_j``, then ``δs_j = −A_j⁻¹ (g_j + B_j δx)``. That
costs ``O(W d³ + k³)`` instead of ``O((k + W d)³)``, and the Jacobian needs only ``k + d`` forward-mode tangents
(a unit tangent of ``s`` set in every window at once), not ``k + W d``.

Why an own loop and not ``optimistix.LevenbergMarquardt``: optimistix linearizes the residuals with respect to
the whole ``(x, s)`` and hands lineax an operator without this block structure, so each step would need the
``k + W d`` tangents and a dense solve of that size (at 1000 windows of the cart-pole, 4004 unknowns). The
solves here are plain ``jnp`` (``_linalg.spd_solve``): a LAPACK call inside ``vmap`` deadlocks XLA:CPU on small
machines (``_linalg``'s docstring).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx
from jax.experimental import io_callback

from ._compile_cache import cached
from ._linalg import spd_solve
from ._pytree import combine, partition


class Tolerances(NamedTuple):
    """The convergence criterion (``jl.FitResult.convergence``): converged when the Gauss–Newton step from the
    returned point is at most ``gtol`` standard errors long (``‖Jδ‖/σ̂ ≤ gtol``) or changes no unknown by more
    than ``xtol`` relative (``|δᵢ| ≤ xtol (|xᵢ| + 1)``). A parameter that grows or shrinks by more than the factor
    ``explode`` from its start stops the fit as diverged. With continuity, the largest relative continuity defect
    must also be at most ``ctol`` (``_continuity.relative_defect``)."""

    gtol: float = 1e-2
    xtol: float = 1e-10
    explode: float = 1e8
    ctol: float = 1e-6


class LevenbergMarquardt(NamedTuple):
    """Levenberg–Marquardt with Marquardt's scaling ``D = diag(JᵀJ)`` (the running maximum, as in Moré 1978) and
    Nielsen's update of the damping ``λ`` from the gain ratio ``ρ`` (actual over predicted decrease): ``λ ← λ
    max(1/3, 1 − (2ρ − 1)³)`` on an accepted step, ``λ ← νλ, ν ← 2ν`` on a rejected one. ``gauss_newton=True``
    takes full undamped steps (``λ`` stays at ``1e-12``: only a safeguard for the solve) and accepts every finite
    step that lowers the loss."""

    damping: float = 1e-3
    gauss_newton: bool = False
    max_damping: float = 1e16


class Linear(NamedTuple):
    """Residuals ``r (W, m)`` and the Jacobian blocks ``X (W, m, k)``, ``Z (W, m, d)`` (``None`` without free
    states) at one point."""

    r: jax.Array
    X: jax.Array
    Z: jax.Array | None


def linearize(R, x, s, data) -> Linear:
    """``R(x, s, data) -> (W, m)`` and its block Jacobian by ``k + d`` forward-mode tangents (``jax.jvp`` under
    ``vmap``, as ``jax.jacfwd`` does): ``e_i`` in ``x``, then ``e_i`` in every window's state at once."""
    k = x.size
    if s is None:
        r, jt = jax.vmap(lambda tx: jax.jvp(lambda x: R(x, None, data), (x,), (tx,)), out_axes=(None, 0))(
            jnp.eye(k, dtype=x.dtype)
        )
        return Linear(r, jnp.moveaxis(jt, 0, -1), None)
    W, d = s.shape
    tx = jnp.concatenate([jnp.eye(k, dtype=x.dtype), jnp.zeros((d, k), x.dtype)])
    unit = jnp.broadcast_to(jnp.eye(d, dtype=s.dtype)[:, None], (d, W, d))  # e_i in every window's state
    ts = jnp.concatenate([jnp.zeros((k, W, d), s.dtype), unit])
    r, jt = jax.vmap(lambda tx, ts: jax.jvp(lambda x, s: R(x, s, data), (x, s), (tx, ts)), out_axes=(None, 0))(tx, ts)
    return Linear(r, jnp.moveaxis(jt[:k], 0, -1), jnp.moveaxis(jt[k:], 0, -1))


def _scaled(A):
    """Jacobi scaling ``c = 1/√diag(A)`` (a zero diagonal entry, an unknown nothing depends on, gets a tiny one)."""
    dg = jnp.diagonal(A)
    return 1.0 / jnp.sqrt(jnp.maximum(dg, jnp.finfo(A.dtype).tiny ** 0.5 + 1e-30 * jnp.max(dg)))


def _spd(A, b, jitter):
    """``(A + jitter·diag(A))⁻¹ b`` after Jacobi scaling, so that the unpivoted elimination of ``spd_solve``
    sees a unit diagonal: for the small per-window blocks, under ``vmap``."""
    c = _scaled(A)
    cb = c[:, None] if b.ndim == 2 else c
    y = spd_solve(A * c[:, None] * c[None, :] + jitter * jnp.eye(A.shape[0], dtype=A.dtype), b * cb)
    return y * cb


def _pinv(S, b):
    """``S⁺ b`` for the ``k × k`` parameter block, by a symmetric eigendecomposition with eigenvalues below
    ``1e-14`` of the largest dropped (singular values of the profiled Jacobian below ``1e-7`` of the largest): the
    step never moves along a direction the residuals do not depend on (a structurally undetermined combination),
    where a solve would send the parameters away on rounding errors. Not Jacobi-scaled, which would blow a column
    of rounding errors up to unit size; the unknowns are already relative where it matters (log space). One LAPACK
    call outside any ``vmap`` or loop, which the XLA:CPU deadlock does not touch."""
    w, V = jnp.linalg.eigh(S)
    keep = w > 1e-14 * jnp.max(w)
    return V @ jnp.where(keep, (V.T @ b) / jnp.where(keep, w, 1.0), 0.0)


def normal_step(lin: Linear, lam, Dx, Ds, jitter=1e-12):
    """The step ``δ = −(JᵀJ + λD)⁻¹ Jᵀr`` by the Schur complement onto the parameters; returns ``(δx, δs, Jδ)``."""
    X, Z, r = lin.X, lin.Z, lin.r
    C = jnp.einsum("wmk,wml->kl", X, X) + lam * jnp.diag(Dx)
    gx = jnp.einsum("wmk,wm->k", X, r)
    if Z is None:
        dx = _pinv(C, -gx)
        return dx, None, jnp.einsum("wmk,k->wm", X, dx)
    k = gx.size
    A = jnp.einsum("wmd,wme->wde", Z, Z) + lam * jax.vmap(jnp.diag)(Ds)
    Bm = jnp.einsum("wmd,wmk->wdk", Z, X)
    gs = jnp.einsum("wmd,wm->wd", Z, r)
    Y = jax.vmap(lambda A, b: _spd(A, b, jitter))(A, jnp.concatenate([Bm, gs[..., None]], -1))  # A⁻¹[B | g]
    S = C - jnp.einsum("wdk,wdl->kl", Bm, Y[..., :k])
    dx = _pinv(0.5 * (S + S.T), -gx + jnp.einsum("wdk,wd->k", Bm, Y[..., k]))
    ds = -Y[..., k] - jnp.einsum("wdk,k->wd", Y[..., :k], dx)
    return dx, ds, jnp.einsum("wmk,k->wm", X, dx) + jnp.einsum("wmd,wd->wm", Z, ds)


def criterion(lin: Linear, x, s, dof: int):
    """``(offset, step)`` of ``Tolerances`` at the point of ``lin``: the Gauss–Newton step ``δ`` (of least norm in
    the parameters, so finite along undetermined directions), ``offset = ‖Jδ‖/σ̂`` with
    ``σ̂² = (‖r‖² − ‖Jδ‖²)/ν``, and ``step = maxᵢ |δᵢ|/(|xᵢ| + 1)``."""
    Dx = jnp.ones(x.shape, x.dtype)
    dx, ds, Jd = normal_step(lin, 0.0, Dx, None if s is None else jnp.ones_like(s), jitter=1e-10)
    pred = jnp.sum(Jd**2)
    rss = jnp.sum(lin.r**2)
    sigma = jnp.sqrt(jnp.maximum(rss - pred, 0.0) / max(dof, 1))
    offset = jnp.where(pred > 0, jnp.sqrt(pred) / jnp.maximum(sigma, jnp.finfo(x.dtype).tiny), 0.0)
    step = jnp.max(jnp.abs(dx) / (jnp.abs(x) + 1))
    if s is not None:
        step = jnp.maximum(step, jnp.max(jnp.abs(ds) / (jnp.abs(s) + 1)))
    return offset, step


class Bounds(NamedTuple):
    """The divergence guard: ``x`` entries fitted in log space (``log``) may move by ``log(explode)`` from
    ``x0``; the others by a factor ``explode`` of ``max(|x0|, 1)``."""

    x0: jax.Array
    log: jax.Array
    explode: float

    def exceeded(self, x):
        """``(index of the first entry out of bounds, whether any is)``."""
        lim = jnp.where(self.log, jnp.log(self.explode), self.explode * jnp.maximum(jnp.abs(self.x0), 1.0))
        out = jnp.where(self.log, jnp.abs(x - self.x0), jnp.abs(x)) > lim
        return jnp.argmax(out), jnp.any(out)


# reason codes of the loops, decoded by ``reason``
RUNNING, CONVERGED, EXHAUSTED, CALLBACK, STALLED, DIVERGED, NONFINITE = range(7)


def levenberg_marquardt(opts, tol, R, x0, s0, data, *, steps, n_obs, dof, bounds, report, every, lin_fn=None):
    """Up to ``steps`` Levenberg–Marquardt trials on the structured residuals.

    The loop runs on the host around the compiled residuals with their Jacobian (``linearize``) and the model-free
    linear algebra, compiled once per shape for every fit (``damped_step``, ``criterion_jit``). With up to 16
    tangents (``k + d``) each trial point is linearized at once: a rejected trial wastes those tangents, but a
    second compiled function of the model, the residuals alone, costs more compile time than a fit's iterations
    cost to run (measured on the cart-pole: 7 s to compile the Jacobian, 0.03 s to run it). With more tangents the
    trial evaluates the residuals first. ``report(i, loss, x) -> stop`` runs every ``every`` trials.

    Returns ``(x, s, losses (done,), done, code, culprit, lin)``: ``losses[i]`` is the loss before trial ``i`` (at
    the last accepted iterate), ``code`` why it stopped (``CONVERGED`` … ``NONFINITE``), ``culprit`` the entry of
    ``x`` that exploded when ``code == DIVERGED``, and ``lin`` the ``Linear`` at the returned point. ``lin_fn``
    replaces the compiled ``linearize(R, ...)`` (to share one compiled program with the continuity stage); with
    ``R=None`` too, every trial is linearized (no second program of the model to compile)."""
    if lin_fn is None:
        lin_fn = cached(lambda x, s, data: linearize(R, x, s, data))
    # many tangents: a rejected trial would waste them, so trials evaluate the residuals alone first
    rss_fn = (
        cached(lambda x, s, data: jnp.sum(R(x, s, data) ** 2))
        if R is not None and x0.size + (0 if s0 is None else s0.shape[1]) > 16
        else None
    )
    x, s = x0, s0
    lin = lin_fn(x, s, data)
    D = _scaling(lin, None)
    lam, nu = (1e-12 if opts.gauss_newton else opts.damping), 2.0
    rss = float(jnp.sum(lin.r**2))
    code = NONFINITE if not np.isfinite(rss) else (CONVERGED if _met(lin, x, s, dof, tol) else RUNNING)
    losses, culprit, i = [], 0, 0
    while code == RUNNING and i < steps:
        losses.append(rss / n_obs)
        x1, s1, pred, where, exploded = damped_step(lin, x, s, lam, D, bounds)
        lin1 = lin_fn(x1, s1, data) if rss_fn is None else None
        rss1 = float(jnp.sum(lin1.r**2)) if rss_fn is None else float(rss_fn(x1, s1, data))
        pred = float(pred)
        rho = (rss - rss1) / pred if pred > 0 else -np.inf
        accept = np.isfinite(rss1) and rss1 < rss and (opts.gauss_newton or rho > 1e-4)
        if accept and bool(exploded):
            code, culprit = DIVERGED, int(where)
        elif accept:
            x, s, rss, lin = x1, s1, rss1, lin_fn(x1, s1, data) if lin1 is None else lin1
            D = _scaling(lin, D)
            if not opts.gauss_newton:
                lam *= max(1 / 3, 1 - (2 * rho - 1) ** 3)
            nu = 2.0
            code = CONVERGED if _met(lin, x, s, dof, tol) else RUNNING
        else:
            lam, nu = lam * nu, nu * 2
            code = STALLED if lam > opts.max_damping else RUNNING
        i += 1
        if report is not None and (i % every == 0 or code != RUNNING or i == steps) and report(i, rss / n_obs, x):
            code = CALLBACK if code == RUNNING else code
    return x, s, np.asarray(losses), i, EXHAUSTED if code == RUNNING else code, culprit, lin


criterion_jit = jax.jit(criterion, static_argnums=3)


def _met(lin, x, s, dof, tol) -> bool:
    offset, step = criterion_jit(lin, x, s, dof)
    return bool((offset <= tol.gtol) | (step <= tol.xtol))


@jax.jit
def _scaling(lin: Linear, D):
    """Marquardt's scaling ``diag(JᵀJ)``, as the running maximum over the iterates (Moré)."""
    Dx = jnp.einsum("wmk,wmk->k", lin.X, lin.X)
    Ds = None if lin.Z is None else jnp.einsum("wmd,wmd->wd", lin.Z, lin.Z)
    if D is None:
        return Dx, Ds
    return jnp.maximum(D[0], Dx), None if Ds is None else jnp.maximum(D[1], Ds)


@jax.jit
def damped_step(lin: Linear, x, s, lam, D, bounds):
    """The damped step from ``(x, s)``: ``(x1, s1, predicted decrease of RSS, culprit, exploded)``. Scales below
    1e-12 of the largest are floored (an unknown nothing depends on moves by zero)."""
    Dx = jnp.maximum(D[0], 1e-12 * jnp.max(D[0]))
    Ds = None if D[1] is None else jnp.maximum(D[1], 1e-12 * jnp.max(D[1]))
    dx, ds, Jd = normal_step(lin, lam, Dx, Ds)
    x1, s1 = x + dx, None if s is None else s + ds
    pred = jnp.sum(lin.r**2) - jnp.sum((lin.r + Jd) ** 2)
    where, exploded = bounds.exceeded(x1)
    return x1, s1, pred, where, exploded


# the most optax steps per compiled call (the size of its loss history)
_CHUNK = 1024


def optax_loop(optimizer, R, x0, s0, data, *, steps, n_obs, bounds, every, report):
    """``steps`` optax updates of ``(x, s)`` on ``loss = Σ R² / n_obs`` in compiled ``while_loop`` chunks of at most
    ``_CHUNK`` steps, so that the loss history never preallocates the step cap (``report(done, loss, x) -> stop``
    after every ``every`` steps, for progress and callbacks). The best iterate
    seen is kept; a non-finite loss or exploding parameters stop the loop there.

    Returns ``(x, s, losses, done, code, culprit)`` as ``levenberg_marquardt`` (without ``lin``)."""
    opt = optax.with_extra_args_support(optimizer)
    chunk = min(steps, _CHUNK)

    def objective(y, data):
        return jnp.sum(R(y[0], y[1], data) ** 2) / n_obs

    value_and_grad = jax.value_and_grad(objective)

    @cached
    def run(y, opt_state, best, data, count, bounds):
        def cond(c):
            return (c[0] < count) & (c[5] == RUNNING)

        def body(c):
            i, y, opt_state, losses, best, code, culprit = c
            loss, g = value_and_grad(y, data)
            losses = losses.at[i].set(loss)
            where, exploded = bounds.exceeded(y[0])
            bad = ~jnp.isfinite(loss) | exploded
            better = ~bad & (loss < best[0])
            best = jax.tree_util.tree_map(lambda b, n: jnp.where(better, n, b), best, (loss, y))
            updates, opt_state = opt.update(g, opt_state, y, value=loss, grad=g, value_fn=lambda y: objective(y, data))
            y = optax.apply_updates(y, updates)
            code = jnp.where(bad, jnp.where(exploded, DIVERGED, NONFINITE), RUNNING)
            return i + 1, y, opt_state, losses, best, code, jnp.where(exploded, where, culprit)

        losses = jnp.full((chunk,), jnp.nan, y[0].dtype)
        return jax.lax.while_loop(cond, body, (0, y, opt_state, losses, best, RUNNING, 0))

    y = (x0, s0)
    opt_state = opt.init(y)
    best = (jnp.asarray(jnp.inf, x0.dtype), y)
    history, done, code, culprit, due = [], 0, RUNNING, 0, every
    while done < steps and code == RUNNING:
        count = min(chunk, steps - done, due - done if report is not None else steps)
        i, y, opt_state, losses, best, code, culprit = run(y, opt_state, best, data, count, bounds)
        i, code, culprit = int(i), int(code), int(culprit)
        history.append(np.asarray(losses[:i]))
        done += i
        if report is not None and (done >= due or done == steps or code != RUNNING):
            due += every
            if report(done, float(best[0]), best[1][0]):
                code = CALLBACK if code == RUNNING else code
    if not np.isfinite(float(best[0])):  # not one finite step (params0 itself was bad): return the start
        best = (best[0], (x0, s0))
    x, s = best[1]
    return x, s, np.concatenate(history), done, EXHAUSTED if code == RUNNING else code, culprit


def optimistix_loop(solver, R, x0, s0, data, *, steps, n_obs, report, every):
    """Up to ``steps`` iterations of an optimistix Gauss–Newton-type solver instance on the flattened residuals of
    ``(x, s)`` (dense: optimistix sees no block structure), by its ``init``/``step``/``terminate`` interface, so that
    the loss of every accepted iterate is recorded. Returns ``(x, s, losses, done, code, 0)``."""

    def fn(y, data):
        return R(y[0], y[1], data).ravel(), None

    @cached
    def run(y0, data):
        f_struct, aux_struct = jax.eval_shape(fn, y0, data)
        state = solver.init(fn, y0, data, {"jac": "fwd"}, f_struct, aux_struct, frozenset())
        dynamic, static = partition(state)

        def body(c):
            i, y, dynamic, losses, _ = c
            y, state, _ = solver.step(fn, y, data, {"jac": "fwd"}, combine(dynamic, static), frozenset())
            terminate, result = solver.terminate(fn, y, data, {"jac": "fwd"}, state, frozenset())
            loss = jnp.sum(state.f_info.residual**2) / n_obs
            stop = terminate | (result != optx.RESULTS.successful)
            if report is not None:
                stop = stop | jax.lax.cond(
                    ((i + 1) % every == 0) | stop | (i + 1 == steps),
                    lambda: io_callback(report, jax.ShapeDtypeStruct((), jnp.bool_), i + 1, loss, y[0], ordered=True),
                    lambda: jnp.array(False),
                )
            return i + 1, y, partition(state)[0], losses.at[i].set(loss), stop

        losses = jnp.full((steps,), jnp.nan, f_struct.dtype)
        carry = (0, y0, dynamic, losses, False)
        return jax.lax.while_loop(lambda c: (c[0] < steps) & ~c[4], body, carry)

    i, (x, s), _, after, stopped = run((x0, s0), data)
    done = int(i)
    after = np.asarray(after[:done])
    # the loss before step i is the loss after step i − 1 (step 0 evaluates the start)
    losses = np.concatenate([after[:1], after[: done - 1]])
    return x, s, losses, done, EXHAUSTED if not bool(stopped) or done == steps else RUNNING, 0
