"""Inertial parameters from measured joint torques: the classical identification of robotics, as a function.

The rigid-body torques are linear in the standard inertial parameters ``θ`` (``regressor``): ``τ = Y(q, q̇, q̈) θ``,
plus ``diag(q̇) d`` with viscous joint damping ``d``. Stacking ``N`` samples gives the linear least-squares problem

    ``min_θ Σ_i ‖W^{1/2} (Y(q_i, q̇_i, q̈_i) θ − τ_i)‖²``,

whose Jacobian is the stacked regressor itself. It never determines every entry of ``θ``: the identifiability
analysis of ``jl.fit`` (``_identify``, the singular value decomposition of the stacked, column-scaled regressor)
finds the null space, and the rank is the number of base parameters (the combinations the torques determine; 36
for a six-joint arm such as the UR5). The estimate is the least-squares solution of least
norm in the scaled coordinates (each column scaled to unit norm); its covariance ``σ̂² (YᵀWY)⁺`` with
``σ̂² = RSS/(N n − rank)``, standard errors (inf for an undetermined parameter, with a
``jl.IdentifiabilityWarning``) and ``stderr_of`` for any combination, as in ``jl.fit``'s ``FitResult``.
"""

from __future__ import annotations

import time

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from .._compile_cache import cached
from .._fit_result import Convergence, FitResult
from .._identify import uncertainty
from .._trajectory import Trajectory
from ._inertial import inertial_vector, regressor
from ._model import Robot


def _samples(name, x, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 2 or a.shape[1] != n:
        raise ValueError(f"identify_from_torques: {name} must have shape (N, {n}) (N samples of the {n} joints), "
                         f"got {a.shape}")  # fmt: skip
    if not np.all(np.isfinite(a)):
        raise ValueError(f"identify_from_torques: {name} must be finite")
    return a


def identify_from_torques(
    robot: Robot, q, qdot, qddot, tau, *, damping: bool = False, weights=None, rcond: float | None = None
) -> FitResult:
    """The least-squares inertial parameters of ``robot`` from measured joint torques (module docstring).

    Args:
      robot: a ``jl.multibody.Robot`` without a free joint (its inertials give the parameter structure).
      q, qdot, qddot, tau: ``(N, n)`` samples of the joint positions, velocities, accelerations and torques.
      damping: also fit a viscous damping per joint (``τ = Y θ + diag(q̇) d``).
      weights: ``None`` (unit), a scalar or ``(n,)``: the weight of each joint's torque residual; with torque
        noise ``σ_τ`` the maximum-likelihood choice is ``1/σ_τ²``.
      rcond: relative singular-value threshold of an undetermined direction, as in ``jl.fit`` (default ``√ε``).

    Returns:
      FitResult: ``params`` like ``robot.inertials`` (a dict of ``(10,)`` per moving link), or
        ``{"inertials": ..., "damping": (n,)}`` with ``damping=True``; covariance, standard errors and
        identifiability at the solution; ``loss`` the weighted mean squared torque residual.
        ``robot.with_inertials`` takes ``params`` (or ``params["inertials"]``). ``len(null_space.T)``
        undetermined directions leave ``k − that`` base parameters.
    """
    start = time.perf_counter()
    if not isinstance(robot, Robot):
        raise ValueError(f"identify_from_torques: robot must be a jl.multibody.Robot, got {type(robot).__name__}")
    n = len(robot.coords)
    q, qdot, qddot, tau = (_samples(k, x, n) for k, x in zip(("q", "qdot", "qddot", "tau"), (q, qdot, qddot, tau)))
    if not (q.shape[0] == qdot.shape[0] == qddot.shape[0] == tau.shape[0]):
        raise ValueError("identify_from_torques: q, qdot, qddot and tau must have the same number of samples N")
    w = np.broadcast_to(np.asarray(1.0 if weights is None else weights, float), (n,))
    if not (np.all(np.isfinite(w)) and np.all(w > 0)):
        raise ValueError(f"identify_from_torques: weights must be positive and finite, a scalar or ({n},)")
    dtype = jnp.asarray(inertial_vector(robot)).dtype
    # one block per moving link (not merged): the blocks follow the links of robot.inertials
    Y = np.asarray(cached(jax.vmap(regressor(robot, merge=False)))(q, qdot, qddot), np.float64)  # (N, n, 10·links)
    links = [robot.tree.links[i] for i in robot.tree.bodies]  # the regressor's column order
    blocks = {name: Y[..., 10 * i : 10 * (i + 1)] for i, name in enumerate(links)}
    inertials = {name: jnp.zeros(10, dtype) for name in links}
    if damping:
        template = {"inertials": inertials, "damping": jnp.zeros(n, dtype)}
        blocks = {"inertials": blocks, "damping": qdot[:, :, None] * np.eye(n)[None]}
    else:
        template = inertials
    # the columns in the flattened order of the params pytree (its dict keys sorted), as FitResult expects
    A = np.concatenate(jax.tree_util.tree_leaves(blocks), axis=-1).reshape(-1, sum(
        int(np.size(x)) for x in jax.tree_util.tree_leaves(template)))  # fmt: skip
    sw = np.sqrt(np.tile(w, q.shape[0]))
    A, b = A * sw[:, None], tau.reshape(-1) * sw
    # least norm in the column-scaled coordinates, the ones the identifiability analysis uses
    scale = np.linalg.norm(A, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    cut = float(np.sqrt(np.finfo(np.dtype(dtype)).eps)) if rcond is None else rcond
    sol, *_ = np.linalg.lstsq(A / scale, b, rcond=cut)
    theta = sol / scale
    _, unravel = jax.flatten_util.ravel_pytree(template)
    params = unravel(jnp.asarray(theta, dtype))
    r = A @ theta - b
    # scaled by the column norms, not |θ|: entries of the least-norm solution are near zero by chance
    unc = uncertainty(A[None], None, r[None], params, int(b.size), rcond, True, scale=1.0 / scale)
    loss = float(r @ r) / b.size
    return FitResult(
        params=params,
        losses=jnp.asarray([loss]),
        loss=loss,
        steps=1,
        wall_time=time.perf_counter() - start,
        grad_norm=jax.tree_util.tree_map(lambda _: 0.0, params),
        initial_states=Trajectory(jnp.zeros(0, dtype), jnp.zeros((0, n), dtype), jnp.zeros((0, n), dtype)),
        optimizer="lstsq",
        jacobian="regressor",
        converged=True,
        convergence=Convergence(0.0, 0.0, 0.0, 0.0, "converged"),
        **unc,
    )
