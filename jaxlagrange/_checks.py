"""Value checks on concrete initial states, run once before integration (never on tracers)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ._constraints import constraint_terms, stacked_terms
from ._dynamics import mass_matrix
from ._pytree import combine, is_tracer


def constraint_tolerance(dtype) -> float:
    """How far off ``C = 0`` an initial state may be: ``10⁴ ε`` of the dtype (2e-12 in float64, 1e-3 in float32)."""
    return float(1e4 * jnp.finfo(dtype).eps)


@functools.partial(jax.jit, static_argnames=("static",))
def _initial_quantities(data, q, qdot, t, *, static):
    L, C, _, D = combine(data, static)
    M = jax.vmap(mass_matrix(L), in_axes=(0, 0, None))(q, qdot, t)
    eig = jnp.linalg.eigvalsh(0.5 * (M + jnp.swapaxes(M, -1, -2)))
    out = {"eig": eig, "finite_M": jnp.all(jnp.isfinite(M), axis=(-1, -2))}
    if C is not None:
        out["c"] = jax.vmap(lambda a, b: constraint_terms(C, a, b, t)[0])(q, qdot)
    if C is not None or D is not None:
        A, d, _ = jax.vmap(lambda a, b: stacked_terms(C, D, a, b, t))(q, qdot)
        out.update(cdot=d, sv=jnp.linalg.svd(A, compute_uv=False), Jscale=jnp.max(jnp.abs(A), axis=(-1, -2)))
    return out


def _where(bad) -> str:
    idx = np.flatnonzero(bad)
    return "" if bad.size == 1 else f" (batch element {idx[0]}, {idx.size} of {bad.size} affected)"


def check_initial_state(L, C, Q, D, q, qdot, t, *, data, static) -> None:
    """Raise ``ValueError`` naming the problem for a bad initial state ``q, qdot`` of shape ``(B, n)``."""
    n = q.shape[-1]
    out = jax.eval_shape(L, q[0], qdot[0], t)
    if not hasattr(out, "shape") or out.shape != ():
        raise ValueError(
            f"the Lagrangian must return a scalar, but L(q, qdot, t) returned shape {getattr(out, 'shape', type(out))}"
        )
    if Q is not None:
        fshape = jax.eval_shape(Q, q[0], qdot[0], t).shape
        if fshape != (n,):
            raise ValueError(f"forces Q(q, qdot, t) must return shape ({n},), got {fshape}")
    m = 0
    if C is not None:
        cshape = jax.eval_shape(C, q[0], t).shape
        if len(cshape) != 1 or cshape[0] < 1:
            raise ValueError(f"constraints C(q, t) must return shape (m,) with m >= 1, got {cshape}")
        m += cshape[0]
    if D is not None:
        dshape = jax.eval_shape(D, q[0], qdot[0], t).shape
        if len(dshape) != 1 or dshape[0] < 1:
            raise ValueError(f"velocity_constraints D(q, qdot, t) must return shape (k,) with k >= 1, got {dshape}")
        m += dshape[0]
    if m >= n:
        raise ValueError(f"{m} constraints on {n} coordinates leave no freedom: need m < n")
    if is_tracer(q, qdot, t, data):
        return
    qn, vn = np.asarray(q), np.asarray(qdot)
    for name, x in (("q0", qn), ("qdot0", vn)):
        bad = ~np.all(np.isfinite(x), axis=-1)
        if bad.any():
            raise ValueError(f"{name} contains non-finite values (NaN or inf){_where(bad)}")
    res = jax.tree_util.tree_map(np.asarray, _initial_quantities(data, q, qdot, t, static=static))
    if not res["finite_M"].all():
        raise ValueError(f"the mass matrix ∂²L/∂q̇² is not finite at the initial state{_where(~res['finite_M'])}")
    eig = res["eig"]
    scale = np.maximum(np.max(np.abs(eig), axis=-1), np.finfo(eig.dtype).tiny)
    tol = 100 * n * np.finfo(eig.dtype).eps
    neg = eig[..., 0] < -tol * scale
    if neg.any():
        raise ValueError(
            "the mass matrix ∂²L/∂q̇² is indefinite at the initial state (smallest eigenvalue "
            f"{eig[neg][0, 0]:.3g}){_where(neg)}: the kinetic term must be positive definite"
        )
    sing = eig[..., 0] <= tol * scale
    if sing.any():
        raise ValueError(
            "the mass matrix ∂²L/∂q̇² is singular at the initial state (smallest eigenvalue "
            f"{eig[sing][0, 0]:.3g}){_where(sing)}: some coordinate has no kinetic term, or coordinates are degenerate"
        )
    if C is None and D is None:
        return
    sv = res["sv"]
    rank_tol = max(sv.shape[-1], n) * np.finfo(sv.dtype).eps * 1e3
    deficient = sv[..., -1] <= rank_tol * np.maximum(sv[..., 0], np.finfo(sv.dtype).tiny)
    if deficient.any():
        raise ValueError(
            "the constraints are not independent at the initial state: the Jacobian ∂C/∂q has rank < "
            f"{sv.shape[-1]} (singular values {np.array2string(sv[deficient][0], precision=3)}){_where(deficient)}"
        )
    ctol = constraint_tolerance(q.dtype)
    off = np.max(np.abs(res["c"]), axis=-1) if C is not None else np.zeros(qn.shape[0])
    bad = off > ctol * np.maximum(1.0, np.max(np.abs(qn), axis=-1))
    if bad.any():
        raise ValueError(
            f"the initial state is off the constraint surface: max |C(q0, t0)| = {off.max():.3g} > tolerance "
            f"{ctol:.1g}{_where(bad)}. Use jl.project(L, C, q0, qdot0, t0) to move it onto C = 0."
        )
    offv = np.max(np.abs(res["cdot"]), axis=-1)
    vscale = np.maximum(1.0, res["Jscale"] * np.max(np.abs(vn), axis=-1))
    badv = offv > ctol * vscale
    if badv.any():
        raise ValueError(
            "the initial velocity violates the constraints: max |dC/dt| = |J qdot0 + ∂C/∂t| (or |D|) = "
            f"{offv.max():.3g} > tolerance{_where(badv)}. Use jl.project(L, C, q0, qdot0, t0) to fix it."
        )
