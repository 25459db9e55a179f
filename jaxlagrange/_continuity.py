"""Multiple shooting with continuity (Bock's method) for ``jl.fit``: the maximum-likelihood estimate of the
whole trajectory, reached through windows.

Each trajectory ``b`` is cut into ``W`` windows; window ``j`` starts from its own full state ``s_j = [q, q̇]`` and
ends, at its last observation, in ``e_j(s_j, x)``. The estimate minimizes ``Σ_j ‖r_j(s_j, x)‖²`` subject to the
continuity conditions ``c_j = e_j(s_j, x) − s_{j+1} = 0`` (no condition across trajectories). Under them every
``s_j`` is a function of the first state and the parameters, so the minimum is the single-shooting one, and so is
the Gauss–Newton covariance below; the windows only keep each simulation short while the iterates are far off,
which is where single shooting of a chaotic or unstable system has its many local minima.

A step linearizes each window (``G_j = ∂e_j/∂s_j``, ``P_j = ∂e_j/∂x``, ``Z_j = ∂r_j/∂s_j``, ``X_j = ∂r_j/∂x``)
and eliminates the states under the linearized conditions by the forward recursion (condensing)

    ``δs_0 = E δz``,  ``δs_{j+1} = c_j + G_j δs_j + P_j δx``,  so  ``δs_j = a_j + M_j δz + N_j δx``,

which costs ``O(W)`` (the block-banded system of the conditions, eliminated in order). The condensed residuals
``r̂_j = r_j + Z_j a_j`` with Jacobians ``X̂_j = X_j + Z_j N_j`` (parameters) and ``Ẑ_j = Z_j M_j`` (the free part
``δz`` of the first state, selected by ``E``) form a least-squares problem in ``(δz, δx)`` only, block-arrowhead
over the trajectories, solved by the same Schur complement as free windows (``_fit_solve.normal_step``). The
Levenberg–Marquardt damping acts on every state change: rows ``√λ D_j^{1/2} δs_j``, affine in ``(δz, δx)``, are
appended to each trajectory's block. A trial is accepted on the merit ``Φ = ‖r‖² + μ Σ_j ‖D_{j+1}^{1/2} c_j‖²``
(``D_j = diag Z_jᵀZ_j``: a defect in units of the residuals it moves), with ``μ`` raised when needed so that the
step predicts a decrease of ``Φ`` (the usual penalty update of SQP).

At a point that satisfies the conditions, ``X̂`` and ``Ẑ`` are the single-shooting Jacobians by the chain rule:
the covariance of ``_identify.uncertainty`` from them is that of the parameters with the window states
eliminated under the constraints.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._fit_solve import CALLBACK, CONVERGED, DIVERGED, EXHAUSTED, NONFINITE, RUNNING, STALLED, Linear, normal_step


class Chain(NamedTuple):
    """One linearization of the windows: ``lin`` (``r (B·W, m)``, ``X``, ``Z (B·W, m, D)``), the end states
    ``e (B·W, D)`` and their Jacobians ``Ex (B·W, D, k)``, ``Es (B·W, D, D)``."""

    lin: Linear
    e: jax.Array
    Ex: jax.Array
    Es: jax.Array


def linearize_chain(F, x, s, data) -> Chain:
    """``F(x, s, data) -> (r, e)`` and its block Jacobians by ``k + D`` forward-mode tangents: a unit tangent of
    the state set in every window at once (window ``j``'s outputs depend on ``s_j`` only)."""
    k = x.size
    nw, d = s.shape
    tx = jnp.concatenate([jnp.eye(k, dtype=x.dtype), jnp.zeros((d, k), x.dtype)])
    unit = jnp.broadcast_to(jnp.eye(d, dtype=s.dtype)[:, None], (d, nw, d))
    ts = jnp.concatenate([jnp.zeros((k, nw, d), s.dtype), unit])
    (r, e), (jr, je) = jax.vmap(
        lambda tx, ts: jax.jvp(lambda x, s: F(x, s, data), (x, s), (tx, ts)), out_axes=((None, None), 0)
    )(tx, ts)
    mv = lambda a: jnp.moveaxis(a, 0, -1)  # noqa: E731
    return Chain(Linear(r, mv(jr[:k]), mv(jr[k:])), e, mv(je[:k]), mv(je[k:]))


class Condensed(NamedTuple):
    """The condensed problem: ``lin`` per trajectory (``r̂ (B, W·m)``, ``X̂ (B, W·m, k)``, ``Ẑ (B, W·m, d0)`` or
    ``None``), the actual residuals ``r (B, W·m)``, the recursion ``a (B, W, D)``, ``M (B, W, D, d0)``, ``N (B, W,
    D, k)``, and the defects ``c (B, W − 1, D)``."""

    lin: Linear
    r: jax.Array
    a: jax.Array
    M: jax.Array
    N: jax.Array
    c: jax.Array


def condense(ch: Chain, s, E, B: int, W: int) -> Condensed:
    """The forward recursion of the module docstring (a ``lax.scan`` over the windows, all trajectories at once)."""
    D, k, d0 = s.shape[-1], ch.lin.X.shape[-1], E.shape[1]
    m = ch.lin.r.shape[-1]
    c = ch.e.reshape(B, W, D)[:, :-1] - s.reshape(B, W, D)[:, 1:]
    G = jnp.moveaxis(ch.Es.reshape(B, W, D, D)[:, :-1], 1, 0)
    P = jnp.moveaxis(ch.Ex.reshape(B, W, D, k)[:, :-1], 1, 0)

    def step(carry, inp):
        a, M, N = carry
        G, P, c = inp
        nxt = (
            c + jnp.einsum("bde,be->bd", G, a),
            jnp.einsum("bde,bef->bdf", G, M),
            jnp.einsum("bde,bek->bdk", G, N) + P,
        )
        return nxt, nxt

    dtype = s.dtype
    init = (jnp.zeros((B, D), dtype), jnp.broadcast_to(E.astype(dtype), (B, D, d0)), jnp.zeros((B, D, k), dtype))
    _, rest = jax.lax.scan(step, init, (G, P, jnp.moveaxis(c, 1, 0)))
    a, M, N = (jnp.concatenate([i[:, None], jnp.moveaxis(o, 0, 1)], 1) for i, o in zip(init, rest))
    r = ch.lin.r.reshape(B, W, m)
    X = ch.lin.X.reshape(B, W, m, k)
    Z = ch.lin.Z.reshape(B, W, m, D)
    rh = r + jnp.einsum("bwmd,bwd->bwm", Z, a)
    Xh = X + jnp.einsum("bwmd,bwdk->bwmk", Z, N)
    Zh = None if d0 == 0 else jnp.einsum("bwmd,bwde->bwme", Z, M).reshape(B, W * m, d0)
    return Condensed(Linear(rh.reshape(B, W * m), Xh.reshape(B, W * m, k), Zh), r.reshape(B, W * m), a, M, N, c)


def _state_change(cd: Condensed, dx, dz):
    """``δs_j = a_j + M_j δz + N_j δx`` for every window, ``(B·W, D)``."""
    ds = cd.a + jnp.einsum("bwdk,k->bwd", cd.N, dx)
    if dz is not None:
        ds = ds + jnp.einsum("bwde,be->bwd", cd.M, dz)
    return ds.reshape(-1, ds.shape[-1])


def _predicted(cd: Condensed, dx, dz):
    """The condensed residuals after the step, ``r̂ + X̂ δx + Ẑ δz``."""
    rp = cd.lin.r + jnp.einsum("bnk,k->bn", cd.lin.X, dx)
    if dz is not None:
        rp = rp + jnp.einsum("bnd,bd->bn", cd.lin.Z, dz)
    return rp


@jax.jit
def constrained_step(cd: Condensed, x, s, lam, Dx, Ds, bounds):
    """The damped condensed step from ``(x, s)``: ``(x1, s1, ‖r̂ + Ĵδ‖², culprit, exploded)``."""
    B, W, D = cd.a.shape
    k = x.size
    rt = jnp.sqrt(lam * Ds).reshape(B, W, D)
    lin = cd.lin
    aug = Linear(
        jnp.concatenate([lin.r, (rt * cd.a).reshape(B, W * D)], 1),
        jnp.concatenate([lin.X, (rt[..., None] * cd.N).reshape(B, W * D, k)], 1),
        None if lin.Z is None else jnp.concatenate([lin.Z, (rt[..., None] * cd.M).reshape(B, W * D, -1)], 1),
    )
    # the first state's damping is in the appended rows already (M_0 = E)
    Dz = None if lin.Z is None else jnp.zeros((B, lin.Z.shape[-1]), x.dtype)
    dx, dz, _ = normal_step(aug, lam, Dx, Dz)
    x1, s1 = x + dx, s + _state_change(cd, dx, dz)
    where, exploded = bounds.exceeded(x1)
    return x1, s1, jnp.sum(_predicted(cd, dx, dz) ** 2), where, exploded


def penalty(c, Ds, B: int, W: int):
    """``Σ_j ‖D_{j+1}^{1/2} c_j‖²``: each defect in units of the residuals of the window it starts."""
    Dc = Ds.reshape(B, W, -1)[:, 1:]
    return jnp.sum(Dc * c**2)


penalty_jit = jax.jit(penalty, static_argnums=(2, 3))


def relative_defect(c, s, B: int, W: int):
    """The largest continuity defect, relative: ``max |c_j| / (|s_{j+1}| + 1)`` (0 for one window)."""
    if W < 2:
        return jnp.zeros((), s.dtype)
    return jnp.max(jnp.abs(c) / (jnp.abs(s.reshape(B, W, -1)[:, 1:]) + 1))


@jax.jit
def chain_criterion(cd: Condensed, x, s, dof):
    """``(offset, step, defect)`` of ``Tolerances`` for the constrained problem: the undamped condensed
    Gauss–Newton step, ``offset = ‖(r̂ + Ĵδ) − r‖/σ̂`` (the change of the residuals it predicts, the closing of
    the defects included, in noise standard deviations, with ``σ̂² = ‖r̂ + Ĵδ‖²/ν``), ``step`` the largest
    relative change of a parameter or window state, and ``defect`` the largest relative continuity defect."""
    B, W, _ = cd.a.shape
    Dz = None if cd.lin.Z is None else jnp.ones((B, cd.lin.Z.shape[-1]), x.dtype)
    dx, dz, _ = normal_step(cd.lin, 0.0, jnp.ones(x.shape, x.dtype), Dz, jitter=1e-10)
    rp = _predicted(cd, dx, dz)
    sigma = jnp.sqrt(jnp.sum(rp**2) / jnp.maximum(dof, 1))
    change = jnp.sqrt(jnp.sum((rp - cd.r) ** 2))
    offset = jnp.where(change > 0, change / jnp.maximum(sigma, jnp.finfo(x.dtype).tiny), 0.0)
    ds = _state_change(cd, dx, dz)
    step = jnp.maximum(jnp.max(jnp.abs(dx) / (jnp.abs(x) + 1)), jnp.max(jnp.abs(ds) / (jnp.abs(s) + 1)))
    return offset, step, relative_defect(cd.c, s, B, W)


def met(crit, tol) -> bool:
    offset, step, defect = (float(v) for v in crit)
    return (offset <= tol.gtol or step <= tol.xtol) and defect <= tol.ctol


condense_jit = jax.jit(condense, static_argnums=(3, 4))


@jax.jit
def _scaling(Z, D):
    Ds = jnp.einsum("wmd,wmd->wd", Z, Z)
    return Ds if D is None else jnp.maximum(D, Ds)


@jax.jit
def _x_scaling(X, D):
    Dx = jnp.einsum("bnk,bnk->k", X, X)
    return Dx if D is None else jnp.maximum(D, Dx)


def constrained_levenberg_marquardt(
    opts, tol, lin_fn, x0, s0, data, E, B, W, *, steps, n_obs, dof, bounds, report, every
):
    """Up to ``steps`` trials of the constrained Levenberg–Marquardt of the module docstring, from ``(x0, s0)``
    (``s0 (B·W, D)``: every window's full state). ``lin_fn(x, s, data) -> Chain`` (compiled by the caller).

    Returns ``(x, s, losses, done, code, culprit, cd, crit)``: as ``_fit_solve.levenberg_marquardt``, with the
    ``Condensed`` problem at the returned point and its ``(offset, step, defect)``."""
    x, s = x0, s0
    E = jnp.asarray(E, x0.dtype)
    ch = lin_fn(x, s, data)
    cd = condense_jit(ch, s, E, B, W)
    Ds = _scaling(ch.lin.Z, None)
    Dx = _x_scaling(cd.lin.X, None)
    crit = chain_criterion(cd, x, s, dof)
    lam, nu, mu = (1e-12 if opts.gauss_newton else opts.damping), 2.0, 1.0
    rss = float(jnp.sum(ch.lin.r**2))
    code = NONFINITE if not np.isfinite(rss) else (CONVERGED if met(crit, tol) else RUNNING)
    losses, culprit, i = [], 0, 0
    while code == RUNNING and i < steps:
        losses.append(rss / n_obs)
        Dxf = jnp.maximum(Dx, 1e-12 * jnp.max(Dx))
        Dsf = jnp.maximum(Ds, 1e-12 * jnp.max(Ds))
        x1, s1, rss_pred, where, exploded = constrained_step(cd, x, s, lam, Dxf, Dsf, bounds)
        pen = float(penalty_jit(cd.c, Dsf, B, W))
        rss_pred = float(rss_pred)
        if pen > 0:  # the penalty weight at which the step predicts a decrease of the merit (at least half its own)
            mu = max(mu, 2.0 * (rss_pred - rss) / pen)
        ch1 = lin_fn(x1, s1, data)
        cd1 = condense_jit(ch1, s1, E, B, W)
        rss1 = float(jnp.sum(ch1.lin.r**2))
        phi, phi1 = rss + mu * pen, rss1 + mu * float(penalty_jit(cd1.c, Dsf, B, W))
        pred = phi - rss_pred
        rho = (phi - phi1) / pred if pred > 0 else -np.inf
        accept = np.isfinite(phi1) and phi1 < phi and (opts.gauss_newton or rho > 1e-4)
        if accept and bool(exploded):
            code, culprit = DIVERGED, int(where)
        elif accept:
            x, s, rss, ch, cd = x1, s1, rss1, ch1, cd1
            Ds, Dx = _scaling(ch.lin.Z, Ds), _x_scaling(cd.lin.X, Dx)
            if not opts.gauss_newton:
                lam *= max(1 / 3, 1 - (2 * rho - 1) ** 3)
            nu = 2.0
            crit = chain_criterion(cd, x, s, dof)
            code = CONVERGED if met(crit, tol) else RUNNING
        else:
            lam, nu = lam * nu, nu * 2
            code = STALLED if lam > opts.max_damping else RUNNING
        i += 1
        if report is not None and (i % every == 0 or code != RUNNING or i == steps) and report(i, rss / n_obs, x):
            code = CALLBACK if code == RUNNING else code
    return x, s, np.asarray(losses), i, EXHAUSTED if code == RUNNING else code, culprit, cd, crit


def first_state_selection(free, n: int) -> np.ndarray:
    """``E (2n, d0)``: the free components of a trajectory's first state ``[q, q̇]`` (``free_initial``)."""
    eye = np.eye(2 * n)
    return {"state": eye, "qdot": eye[:, n:], None: eye[:, :0]}[free]
