"""Uncertainty and identifiability of a fit, from the residuals and the Jacobian at the returned point alone, so
that the answer does not depend on which optimizer got there.

Notation: the window residuals ``r_j`` with Jacobian blocks ``X_j = ∂r_j/∂θ`` (the parameters themselves) and
``Z_j = ∂r_j/∂s_j`` (the window's free state). The states are nuisance parameters, profiled out window by window:
``X̃_j = (I − U_j U_jᵀ) X_j`` with ``U_j`` the range of ``Z_j``, so that ``(X̃ᵀX̃)⁻¹`` is the parameter block of
``(JᵀJ)⁻¹``. The columns are scaled by ``|θᵢ|`` (1 where ``θᵢ = 0``): singular values ``s`` of ``X̃ diag|θ|`` are
relative sensitivities, in units of the weighted residuals. A direction ``v`` is

- *undetermined* (structurally) when ``s ≤ rcond · s_max``: the residuals do not depend on it;
- *weak* (practically) when ``s ≤ σ̂``, in absolute terms: a relative change of 100 % along ``v`` moves the
  residuals by less than one noise standard deviation, i.e. its relative standard error ``σ̂/s`` is above 1.

A parameter is weak when its own relative standard error is above 1. When the fit did not converge, the point is
not an optimum and a parameter that passes both tests is only *provisional*, not determined.
"""

from __future__ import annotations

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from ._fit_result import IdentifiabilityWarning, warn_caller

# a parameter takes part in a null direction when its weight there exceeds this (unit vector, scaled coordinates)
_NULL_WEIGHT = 1e-3
# the warning names at most this many parameters per direction, and lists at most this many directions
_NAMES_SHOWN = 4


def flat_names(params) -> list[str]:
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


def _profile(X: np.ndarray, Z: np.ndarray | None, rcond: float):
    """``(X̃ (N, k), rank of Z)``: each window's parameter columns projected off its state columns."""
    if Z is None:
        return X.reshape(-1, X.shape[-1]), 0
    U, s, _ = np.linalg.svd(Z, full_matrices=False)  # per window: (W, m, d), (W, d)
    keep = s > rcond * s.max() if s.size and s.max() > 0 else np.zeros(s.shape, bool)
    U = U * keep[:, None, :]
    Xt = X - U @ (np.swapaxes(U, 1, 2) @ X)
    return Xt.reshape(-1, X.shape[-1]), int(keep.sum())


def _combination(v, names, label: str, sv: float, what: str) -> tuple[str, np.ndarray]:
    """The message for one direction ``v`` (scaled coordinates) and the mask of the parameters taking part."""
    v = v / v[np.argmax(np.abs(v))]  # the largest weight is +1
    part = np.abs(v) > _NULL_WEIGHT
    idx = np.flatnonzero(part)[np.argsort(-np.round(np.abs(v[part]), 3), kind="stable")]
    if idx.size == 1:
        why = ": the residuals do not depend on it" if what.startswith("is not") else ""
        return f"{names[idx[0]]} {what} ({label} {sv:.1e}){why}", part
    shown = idx[:_NAMES_SHOWN]
    combo = "".join(f"{' − ' if v[i] < 0 else ' + '}{abs(v[i]):.3g}·δ{names[i]}/{names[i]}" for i in shown)
    more = f" + ({idx.size - shown.size} more)" if idx.size > shown.size else ""
    return (
        f"the data {'do not determine' if what.startswith('is not') else 'barely determine'} a combination of "
        f"{', '.join(names[i] for i in shown)}{f' and {idx.size - shown.size} more' if more else ''} ({label} "
        f"{sv:.1e}): along the relative direction {combo.removeprefix(' + ')}{more}",
        part,
    )


def uncertainty(X, Z, r, params, n_resid: int, rcond: float | None, converged: bool, scale=None) -> dict:
    """The ``FitResult`` fields of the uncertainty at the returned point, and the ``IdentifiabilityWarning``.

    ``X (W, m, k)``, ``Z (W, m, d)`` or ``None``, ``r (W, m)``: the residuals and Jacobian blocks with respect to
    the parameters themselves and the free states. ``scale (k,)``: the column scaling of the singular value
    decomposition in place of ``|θ|`` (for a linear problem whose solution has entries near zero by chance)."""
    dtype = jax.tree_util.tree_leaves(params)[0].dtype
    p, unravel = jax.flatten_util.ravel_pytree(params)
    k = p.size
    if rcond is None:
        rcond = float(np.sqrt(np.finfo(dtype).eps))
    X, r = np.asarray(X, np.float64), np.asarray(r, np.float64)
    Z = None if Z is None else np.asarray(Z, np.float64)
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(r)) and (Z is None or np.all(np.isfinite(Z)))):
        nan = np.full((k, k), np.nan)
        return _fields(params, nan, nan, np.full(k, np.nan), np.nan, 0, np.zeros((k, 0)), ["?"] * k, (), dtype)
    Xt, rank_s = _profile(X, Z, rcond)
    p = np.asarray(p, np.float64)
    d = np.where(p != 0, np.abs(p), 1.0) if scale is None else np.asarray(scale, np.float64)
    magnitude = np.where(p != 0, np.abs(p), 1.0)  # of the relative standard errors
    if Xt.shape[0] < k:  # fewer residuals than parameters: zero rows complete the basis of directions
        Xt = np.concatenate([Xt, np.zeros((k - Xt.shape[0], k))])
    _, s, Vt = np.linalg.svd(Xt * d, full_matrices=False)
    good = s > rcond * s[0] if s[0] > 0 else np.zeros(k, bool)
    dof = n_resid - rank_s - int(good.sum())
    sigma2 = float(r.ravel() @ r.ravel()) / dof if dof > 0 else np.inf
    V = Vt[good].T / s[good]
    pseudo = sigma2 * (d[:, None] * (V @ V.T) * d[None, :]) if np.isfinite(sigma2) else np.full((k, k), np.inf)
    names = flat_names(params)
    messages, undetermined = [], np.zeros(k, bool)
    for v, sv in zip(Vt[~good], s[~good]):
        rel = sv / s[0] if s[0] > 0 else 0.0
        msg, part = _combination(v, names, "relative singular value", rel, "is not determined by the data")
        messages.append(msg)
        undetermined |= part
    sigma = np.sqrt(sigma2)
    for v, sv in zip(Vt[good], s[good]):
        if sv <= sigma:
            msg, _ = _combination(v, names, "singular value", sv, "is barely determined by the data")
            messages.append(f"{msg} (singular value ≤ σ̂ = {sigma:.2g}: relative standard error ≥ 1)")
    se = np.sqrt(np.maximum(np.diag(pseudo), 0.0))
    weak = ~undetermined & (se > magnitude)
    if weak.any():
        messages.append(
            "weakly determined (relative standard error above 1): "
            + ", ".join(f"{names[i]} = {p[i]:.3g} ± {se[i]:.2g}" for i in np.flatnonzero(weak)[:_NAMES_SHOWN])
            + (f" and {int(weak.sum()) - _NAMES_SHOWN} more" if weak.sum() > _NAMES_SHOWN else "")
        )
    cov = pseudo.copy()
    cov[undetermined, :] = np.inf
    cov[:, undetermined] = np.inf
    # away from an optimum the standard errors are provisional, and so is a verdict of "determined"
    status = np.where(
        undetermined, "undetermined", np.where(weak, "weak", "determined" if converged else "provisional")
    )
    null = (d[:, None] * Vt[~good].T) if (~good).any() else np.zeros((k, 0))
    null = null / np.maximum(np.linalg.norm(null, axis=0), np.finfo(float).tiny)
    _warn(messages, undetermined, names, k, rcond, converged)
    return _fields(params, cov, pseudo, s, sigma2, dof, null, status, tuple(messages), dtype)


def _warn(messages, undetermined, names, k: int, rcond: float, converged: bool) -> None:
    if not messages:
        return
    if len(messages) > _NAMES_SHOWN:  # typical of neural networks: say how many, not each
        listed = [names[i] for i in np.flatnonzero(undetermined)]
        text = (
            f"{len(messages)} of {k} parameter directions are not determined by the data or barely (relative "
            f"singular values ≤ {rcond:.1e}, or singular values at the noise level), involving {len(listed)} "
            f"parameters ({', '.join(listed[:_NAMES_SHOWN])}, ...)"
        )
    else:
        text = "; ".join(messages)
    where = "" if converged else " (at a point that is not an optimum: the fit did not converge)"
    warn_caller(
        f"{text}{where}. Undetermined parameters have stderr inf. Fix them (leave them out of params) or add data "
        "that separates them.",
        IdentifiabilityWarning,
    )


def _fields(params, cov, pseudo, s, sigma2, dof, null, status, messages, dtype) -> dict:
    _, unravel = jax.flatten_util.ravel_pytree(params)
    leaves, treedef = jax.tree_util.tree_flatten(params)
    sizes = np.cumsum([0] + [int(np.size(x)) for x in leaves])
    status = np.asarray(status, dtype=object)
    labels = [status[a:b].astype(str).reshape(np.shape(x)) for a, b, x in zip(sizes[:-1], sizes[1:], leaves)]
    labels = [str(lab) if lab.ndim == 0 else lab for lab in labels]
    return {
        "covariance": jnp.asarray(cov, dtype),
        "stderr": unravel(jnp.asarray(np.sqrt(np.maximum(np.diag(cov), 0.0)), dtype)),
        "singular_values": jnp.asarray(s, dtype),
        "residual_variance": float(sigma2),
        "unidentified": messages,
        "identifiability": jax.tree_util.tree_unflatten(treedef, labels),
        "dof": int(dof),
        "null_space": jnp.asarray(null, dtype),
        "pseudo_covariance": jnp.asarray(pseudo, dtype),
    }
