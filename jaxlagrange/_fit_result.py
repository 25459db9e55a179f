"""What ``jl.fit`` returns (``FitResult``), its warning category, and the uncertainty it derives on request:
correlations, Student-t intervals and delta-method standard errors of functions of the parameters.

Notation: ``θ`` the ``k`` parameter entries in the flattened order of ``jax.flatten_util.ravel_pytree(params)``,
``Σ`` their Gauss–Newton covariance ``σ² [(JᵀJ)⁻¹]_θθ``, ``ν = N − rank J`` the residual degrees of freedom.
"""

from __future__ import annotations

import os
import sys
import warnings
from typing import Any, NamedTuple

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from ._stats import student_t_quantile
from ._trajectory import Trajectory

_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__)) + os.sep


class IdentifiabilityWarning(UserWarning):
    """The data do not determine some parameters, or some combination of them, at the fitted point: structurally
    (the residuals do not depend on that direction at all) or practically (a relative standard error above 1, or a
    singular value of the Jacobian at the noise level). Filter it with
    ``warnings.simplefilter("ignore", jl.IdentifiabilityWarning)``."""


def warn_caller(message: str, category: type[Warning] = UserWarning) -> None:
    """``warnings.warn`` attributed to the first frame outside the package (the user's call of ``jl.fit``), however
    deep inside the package the warning is raised: the ``stacklevel`` is counted, not assumed."""
    frame, level = sys._getframe(1), 2
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(_PACKAGE_DIR):
        frame, level = frame.f_back, level + 1
    warnings.warn(message, category, stacklevel=level)


class Convergence(NamedTuple):
    """How a fit stopped, and the convergence criterion at the returned parameters (the same for every optimizer).

    At the returned point ``x`` (parameters and free window states) with residuals ``r`` and Jacobian ``J``, the
    Gauss–Newton step ``δ = −(JᵀJ)⁺ Jᵀr`` is the distance to the minimum of the local quadratic model. Its length
    in the metric of the covariance, ``offset = ‖J δ‖ / σ̂`` with ``σ̂² = (‖r‖² − ‖Jδ‖²)/ν``, is the relative
    gradient norm ``‖Jᵀr‖_(JᵀJ)⁻¹ / σ̂`` (Bates and Watts' relative offset, times ``√k``): no parameter is more
    than ``offset`` standard errors away from the optimum. ``step = maxᵢ |δᵢ| / (|xᵢ| + 1)`` is the relative size
    of that step. The fit has converged when ``offset ≤ gtol`` or ``step ≤ xtol``, and the solver did not stop
    because the fit diverged.

    offset, step: the criterion's values at the returned point. gtol, xtol: its tolerances.
    reason: why the iteration stopped: ``"converged"``, ``"steps exhausted"``, ``"stopped by the callback"``,
      ``"stalled: ..."`` (no step lowers the loss) or ``"diverged: ..."`` (non-finite or exploding parameters; the
      best iterate before it is returned).
    defect, ctol: multiple shooting with continuity only: the largest relative continuity defect at the returned
      point, ``max |e_j − s_{j+1}| / (|s_{j+1}| + 1)`` (window ``j``'s end against window ``j + 1``'s start), and
      its tolerance; the fit has converged only when ``defect ≤ ctol`` too, and the offset is then that of the
      constrained step (which closes the defects). ``0`` and ``inf`` without continuity.
    """

    offset: float
    step: float
    gtol: float
    xtol: float
    reason: str
    defect: float = 0.0
    ctol: float = float("inf")

    @property
    def met(self) -> bool:
        return bool(
            not self.reason.startswith("diverged")
            and (self.offset <= self.gtol or self.step <= self.xtol)
            and self.defect <= self.ctol
        )


class FitResult(NamedTuple):
    """What ``jl.fit`` returns.

    params: the fitted parameters, same pytree structure as ``params0``.
    losses: ``(steps,)``, the loss before each optimizer step (for Levenberg–Marquardt and Gauss–Newton: at the last
      accepted iterate; step 0 evaluates ``params0``).
    loss: the loss at the returned ``params`` (a float).
    steps: the number of optimizer steps taken.
    wall_time: seconds, compilation included.
    grad_norm: pytree like ``params``: the norm of ``∂loss/∂leaf`` at the returned parameters (with respect to the
      log of the leaves fitted in log space).
    initial_states: ``Trajectory(t (W,), q (..., W, n), qdot (..., W, n))``, the initial states of the ``W``
      shooting windows (fitted where they were free parameters).
    covariance: ``(k, k)``, the Gauss–Newton covariance ``Σ = σ² [(JᵀJ)⁻¹]_θθ`` of the ``k`` parameter entries in
      the flattened order (the leaves in ``jax.tree_util.tree_leaves(params)`` order, each raveled in C order).
      ``J`` is the Jacobian of the residuals with respect to the parameters themselves (not their logs) and the
      free window states, which are profiled out. Rows and columns of structurally undetermined parameters are
      inf. Computed at the returned point: when ``converged`` is False it is *not* at an optimum, and says so in
      the warning. ``None`` when not computed (``uncertainty=False``).
    stderr: pytree like ``params``, ``√diag(Σ)``; inf for a structurally undetermined parameter. It assumes
      independent residuals (fit the window states, ``free_initial="state"``, when they matter).
    singular_values: ``(k,)``, descending, of the profiled parameter Jacobian with each column scaled by
      ``|θᵢ|``: relative sensitivities ``∂r/∂ln θ``, in units of the weighted residuals.
    residual_variance: ``σ̂² = RSS/ν``; near 1 with the maximum-likelihood weights ``(1/σ_q², 1/σ_q̇²)``.
    unidentified: one message per undetermined or weak direction; the ``IdentifiabilityWarning`` joins them.
    optimizer: ``"levenberg_marquardt"``, ``"gauss_newton"``, ``"lbfgs"``, ``"adam"``, or a class name.
    jacobian: ``"fwd"`` (Jacobians by forward mode through the integrator) or ``None`` (not computed).
    converged: True or False, never None: ``convergence.met`` (see ``Convergence``), for every optimizer.
    convergence: the ``Convergence`` record: the criterion's values, tolerances, and why the iteration stopped.
    identifiability: pytree like ``params`` of ``"determined"``, ``"weak"`` (relative stderr above 1, or part of
      a direction whose singular value is at the noise level ``σ̂``) or ``"undetermined"`` (structurally: singular
      value ``≤ rcond · s_max``), one per entry (an array of strings for an array leaf); ``"provisional"`` in
      place of ``"determined"`` when the fit did not converge (the standard errors are not at an optimum).
    dof: ``ν``, the residual degrees of freedom (for the Student-t quantiles of ``interval``).
    null_space: ``(k, r)``: the structurally undetermined directions, in the flattened order, in absolute units
      (unit columns). ``stderr_of`` treats a function as determined when its gradient is orthogonal to them.
    pseudo_covariance: ``(k, k)``, ``Σ`` restricted to the determined directions (finite): ``σ² (J̃ᵀJ̃)⁺``.
    continuity: whether the windows were tied by continuity conditions (the maximum-likelihood estimate of the
      whole trajectory), or free (``continuity=False``: each window its own experiment).
    continuity_defect: the largest relative continuity defect at the returned point (``Convergence.defect``);
      ``None`` without continuity.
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
    converged: bool = False
    convergence: Convergence | None = None
    identifiability: Any = None
    dof: int = 0
    null_space: Any = None
    pseudo_covariance: Any = None
    continuity: bool = False
    continuity_defect: float | None = None

    @property
    def correlation(self) -> jax.Array:
        """``(k, k)``: ``Σᵢⱼ / √(Σᵢᵢ Σⱼⱼ)`` from ``pseudo_covariance``; NaN in the rows and columns of structurally
        undetermined parameters (their covariance is inf)."""
        self._need_uncertainty("correlation")
        P = np.asarray(self.pseudo_covariance, np.float64)
        s = np.sqrt(np.diag(P))
        with np.errstate(divide="ignore", invalid="ignore"):
            C = P / np.outer(s, s)
        bad = ~np.isfinite(np.diag(np.asarray(self.covariance, np.float64))) | (s == 0)
        C[bad, :] = np.nan
        C[:, bad] = np.nan
        return jnp.asarray(C, jnp.asarray(self.pseudo_covariance).dtype)

    def interval(self, level: float = 0.95):
        """A pytree like ``params`` of ``(low, high)`` pairs: ``θᵢ ∓ t_{(1+level)/2, ν} · stderrᵢ``, the Wald
        interval with the Student-t quantile of ``ν = dof`` degrees of freedom (σ² is estimated from the
        residuals). Infinite for an undetermined parameter."""
        self._need_uncertainty("interval")
        if not (isinstance(level, (float, int)) and 0 < level < 1):
            raise ValueError(f"interval: level must be a number in (0, 1), got {level!r}")
        q = student_t_quantile(0.5 * (1 + float(level)), self.dof) if self.dof > 0 else np.inf

        def pair(p, s):
            p, s = jnp.asarray(p), jnp.asarray(s)
            return (p - q * s, p + q * s)

        return jax.tree_util.tree_map(pair, self.params, self.stderr)

    def stderr_of(self, fn) -> float:
        """The standard error of ``fn(params)``, a scalar function of the parameter pytree, by the delta method:
        ``√(g Σ gᵀ)`` with ``g = ∂fn/∂θ`` (by ``jax.jacfwd``) at the fitted parameters. A function of
        undetermined parameters can still be determined (a ratio of masses that share an undetermined scale):
        ``g`` is then orthogonal to ``null_space``, and the finite ``pseudo_covariance`` gives the answer.
        Otherwise it is inf."""
        self._need_uncertainty("stderr_of")
        x, unravel = jax.flatten_util.ravel_pytree(self.params)
        g = jax.jacfwd(lambda x: jnp.asarray(fn(unravel(x))))(x)
        if jnp.shape(g) != jnp.shape(x):
            raise ValueError(f"stderr_of: fn(params) must be a scalar, got shape {jnp.shape(g)[:-1]}")
        g = np.asarray(g, np.float64)
        if not np.all(np.isfinite(g)):
            return float("nan")
        N = np.asarray(self.null_space, np.float64)
        if N.size and np.max(np.abs(g @ N)) > 1e-6 * max(np.linalg.norm(g), np.finfo(float).tiny):
            return float("inf")
        return float(np.sqrt(max(g @ np.asarray(self.pseudo_covariance, np.float64) @ g, 0.0)))

    def _need_uncertainty(self, what: str) -> None:
        if self.pseudo_covariance is None:
            raise ValueError(f"FitResult.{what} needs the uncertainty: fit with uncertainty=True")
