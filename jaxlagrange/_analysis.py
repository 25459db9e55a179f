"""Small oscillations: linearization, normal modes and equilibria.

About a reference state ``(q₀, q̇₀)`` (an equilibrium, or a steady motion with constant ``q̇₀`` along cyclic
coordinates), the Euler–Lagrange residual ``r(q, q̇, q̈, t) = d/dt ∂L/∂q̇ − ∂L/∂q − Q`` linearizes to

    ``M δq̈ + C δq̇ + K δq = 0``,  ``M = ∂r/∂q̈``, ``C = ∂r/∂q̇``, ``K = ∂r/∂q``,

all three by forward-mode autodiff at ``(q₀, q̇₀, q̈₀)`` (``q̈₀`` the reference acceleration, zero at an
equilibrium). ``M`` is the mass matrix, ``C`` holds the gyroscopic (antisymmetric) and damping (symmetric) terms,
``K`` the stiffness (the Hessian of ``V`` at a static equilibrium).

With holonomic constraints ``C_α(q, t) = 0`` (seed's sign, ``M q̈ = f + Jᵀλ``, ``J = ∂C/∂q``), the motion stays on
the surface: ``δq = T δs`` with ``T`` an ``(n, n − m)`` basis of the null space of ``J``. Varying ``r = Jᵀλ`` gives
``r_q δq = λ^α ∂²C_α/∂q² δq + Jᵀ δλ``; ``Tᵀ Jᵀ = 0`` removes the unknown ``δλ``, so in the coordinates ``s``

    ``M_s = Tᵀ M T``,  ``C_s = Tᵀ C T``,  ``K_s = Tᵀ (K − λ^α ∂²C_α/∂q²) T``,

where the constraint curvature enters through the multipliers at equilibrium (the tension of a rod stiffens it).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import solve_triangular

from ._checks import check_newton_options, check_state
from ._dynamics import euler_lagrange_residual
from ._motion import accelerations, multipliers
from ._newton import default_tol, newton, polish
from ._problem import make_problem
from ._pytree import combine, is_tracer, partition
from ._system import System


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Linearization:
    """``M δs̈ + C δṡ + K δs = 0`` about a reference state, in coordinates ``δq = basis @ δs``.

    Unpacks (and indexes) as ``M, C, K = jl.linearize(...)``; ``basis`` is the identity ``(n, n)`` without
    constraints and an orthonormal ``(n, n − m)`` basis of the constraint surface's tangent space with them.
    ``M``, ``C``, ``K`` are ``(d, d)`` with ``d`` the number of degrees of freedom. A pytree (``jit``/``vmap``
    return it).
    """

    M: jax.Array
    C: jax.Array
    K: jax.Array
    basis: jax.Array

    # a 3-tuple to the contract's ``M, C, K = jl.linearize(...)`` (unpacking, indexing, len); basis by name
    def __iter__(self):
        return iter((self.M, self.C, self.K))

    def __getitem__(self, i):
        return (self.M, self.C, self.K)[i]

    def __len__(self) -> int:
        return 3


class Modes(NamedTuple):
    """``(frequencies, modes)`` of ``jl.normal_modes``."""

    frequencies: jax.Array
    modes: jax.Array


class Equilibria(NamedTuple):
    """The result of ``jl.equilibria``; every field has the batch shape ``...`` of the guesses.

    q: ``(..., n)`` the equilibria found (the last Newton iterate where not converged).
    converged: ``(...)`` bool, True where Newton's step fell below the tolerance, ``q`` is finite and the
      residual is one that the Jacobian explains (a zero step at a nonzero residual, where no root exists, is not
      convergence).
    residual: ``(...)`` the largest entry of ``|r(q, q̇₀, 0, t) − Jᵀλ|`` (a generalized force; ``r`` the
      Euler–Lagrange residual) and of ``|C(q, t)|`` with constraints, at ``q``.
    steps: ``(...)`` Newton steps taken.
    """

    q: jax.Array
    converged: jax.Array
    residual: jax.Array
    steps: jax.Array


def _own_constraints(name: str, L, constraints):
    """The holonomic constraints to use: the argument, else a System's own. Velocity constraints are refused:
    their multipliers would enter the linearization too, which is not written here."""
    if isinstance(L, System):
        if L.velocity_constraints is not None:
            raise ValueError(f"{name}: systems with velocity (nonholonomic) constraints are not supported")
        return L.constraints if constraints is None else constraints
    return constraints


def _real(name: str, arg: str, x):
    """``x`` as a real array; a string, a ragged list or a complex value is a one-line ``ValueError``."""
    try:
        x = jnp.asarray(x)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: {arg} must be an array of real numbers: {str(e).splitlines()[0]}") from None
    if not (jnp.issubdtype(x.dtype, jnp.floating) or jnp.issubdtype(x.dtype, jnp.integer)):
        raise ValueError(f"{name}: {arg} must be an array of real numbers, got dtype {x.dtype}")
    return x


def _state(name: str, q, qdot):
    q = _real(name, "q_eq", q)
    if not jnp.issubdtype(q.dtype, jnp.floating):
        q = q.astype(jnp.result_type(float))
    qdot = jnp.zeros_like(q) if qdot is None else _real(name, "qdot_eq", qdot).astype(q.dtype)
    if q.ndim != 1 or qdot.shape != q.shape:
        raise ValueError(f"{name}: q_eq and qdot_eq must both have shape (n,), got {q.shape} and {qdot.shape}")
    if not is_tracer(q, qdot) and not (np.all(np.isfinite(q)) and np.all(np.isfinite(qdot))):
        raise ValueError(f"{name}: q_eq and qdot_eq must be finite")
    return q, qdot


@functools.partial(jax.jit, static_argnames=("static",))
def _gradients(data, q, qdot, t, *, static):
    (L,) = combine(data, static)
    return jax.grad(L, argnums=(0, 1))(q, qdot, t)


def _check_coordinates(name: str, arg: str, L, q, qdot, t) -> None:
    """Refuse a state with a coordinate that ``L`` does not depend on at all (``∂L/∂q_k = ∂L/∂q̇_k = 0`` at a
    generic state near it): the sign of a state of the wrong length, e.g. 3 coordinates for the double pendulum.
    Its mass matrix and stiffness would have a zero row, and the modes would come back NaN."""
    if is_tracer(q, qdot, t):
        return
    n = q.shape[0]
    # a generic nearby state: irrational offsets that no coordinate's dependence is likely to vanish at
    shift = 0.1 * np.sqrt(2.0 + np.arange(n)) * (1 + np.arange(n) % 3)
    data, static = partition((L,))
    gq, gv = _gradients(data, q + shift, qdot + shift[::-1], jnp.asarray(t, q.dtype), static=static)
    if is_tracer(gq, gv):
        return
    gq, gv = np.asarray(gq), np.asarray(gv)
    if not (np.all(np.isfinite(gq)) and np.all(np.isfinite(gv))):
        return
    unused = np.flatnonzero((gq == 0) & (gv == 0))
    if unused.size:
        raise ValueError(
            f"{name}: L does not depend on coordinate {unused[0]} of {arg} (n = {n}): "
            f"does {arg} have the system's number of coordinates?"
        )


def _tangent_basis(J):
    """An ``(n, n − m)`` basis of the null space of ``J = ∂C/∂q``, differentiable in everything ``J`` depends on,
    and the singular values of ``J`` (for the rank check).

    The SVD's null-space basis is not unique (any rotation of it is one), and its derivative is undefined where
    singular values coincide, as the zero ones do. So the SVD basis ``T₀`` is taken as a constant and projected
    onto the null space of ``J``: ``T = (I − Jᵀ(JJᵀ)⁻¹J) T₀`` equals ``T₀`` in value and stays a basis of the null
    space to first order when ``J`` moves; every quantity the basis is used for is invariant under its choice.
    """
    m = J.shape[0]
    _, sv, Vt = jnp.linalg.svd(jax.lax.stop_gradient(J))
    T0 = Vt[m:].T
    return T0 - J.T @ jnp.linalg.solve(J @ J.T, J @ T0), sv


# One jitted computation per problem: run op by op, the Jacobians of the residual and the multipliers take
# seconds to dispatch. Parameters of a pytree L are data (``partition``), so new values do not recompile.
@functools.partial(jax.jit, static_argnames=("static",))
def _linearize(data, q, qdot, t, *, static):
    """``(Linearization, C(q, t), singular values of ∂C/∂q)``; the last two ``None`` without constraints."""
    L, C, Q = combine(data, static)
    qddot = accelerations(L, C, Q)(q, qdot, t)
    K, Cv, M = jax.jacfwd(euler_lagrange_residual(L, Q), argnums=(0, 1, 2))(q, qdot, qddot, t)
    if C is None:
        return Linearization(M, Cv, K, jnp.eye(q.shape[0], dtype=q.dtype)), None, None, qddot
    lam = multipliers(L, C, Q)(q, qdot, t)
    curvature = jax.hessian(lambda x: jnp.dot(lam, C(x, t)))(q)  # λ^α ∂²C_α/∂q²
    T, sv = _tangent_basis(jax.jacfwd(C, argnums=0)(q, t))
    return Linearization(T.T @ M @ T, T.T @ Cv @ T, T.T @ (K - curvature) @ T, T), C(q, t), sv, qddot


def linearize(
    L: Callable,
    q_eq,
    qdot_eq=None,
    t=0.0,
    *,
    constraints: Callable | None = None,
    forces: Callable | None = None,
) -> Linearization:
    """The linearized Euler–Lagrange equations ``M δq̈ + C δq̇ + K δq = 0`` about ``(q_eq, qdot_eq)`` at ``t``.

    ``q_eq``, ``qdot_eq`` (default zeros): ``(n,)``. Returns a ``Linearization`` that unpacks as ``(M, C, K)``,
    each ``(d, d)``, and carries ``basis`` ``(n, d)``. Without constraints ``d = n`` and ``basis`` is the identity;
    with holonomic constraints (a System's own by default) the equations are those of the coordinates ``δs`` of
    the tangent space, ``δq = basis @ δs``, ``d = n − m`` (see the module docstring for the multiplier term).
    A System's own forces are the default too; ``Q(q, q̇, t)`` enters ``K`` and ``C`` through its derivatives.

    The reference acceleration ``q̈₀ = jl.accelerations(...)(q_eq, qdot_eq, t)`` is used in the Jacobians, so the
    result is the variational equation along the motion through the reference state; it is the small-oscillation
    problem where that state is an equilibrium or a steady motion (``q̈₀ = 0``). With constraints the reference
    state must be at rest on the surface (``qdot_eq = 0``).
    """
    return _linearization("linearize", L, q_eq, qdot_eq, t, constraints, forces)


def _linearization(name: str, L, q_eq, qdot_eq, t, constraints, forces, *, drift: bool = False):
    """The ``Linearization`` (with ``drift``: and the reference acceleration ``q̈₀``), after the checks."""
    q, qdot = _state(name, q_eq, qdot_eq)
    _check_coordinates(name, "q_eq", L, q, qdot, t)
    try:
        # a singular M has no q̈ to linearize about: refused here, as jl.accelerations does, not returned as NaN
        plain = make_problem(L, solver="lu").replace(constraints=None, velocity_constraints=None)
        check_state(plain, q[None], qdot[None], jnp.asarray(t, q.dtype), surface=False)
    except ValueError as e:
        raise ValueError(f"{name}: " + str(e).replace("the initial state", "q_eq").split("; solver=")[0]) from None
    C = _own_constraints(name, L, constraints)
    if isinstance(L, System) and forces is None:
        forces = L.forces
    if C is not None and not is_tracer(qdot) and np.any(np.asarray(qdot) != 0):
        raise ValueError(f"{name}: with constraints, linearize about an equilibrium at rest (qdot_eq = 0)")
    data, static = partition((L, C, forces))
    lin, c, sv, qddot = _linearize(data, q, qdot, jnp.asarray(t, dtype=q.dtype), static=static)
    if C is not None and not is_tracer(c, sv):
        if not float(sv[-1]) > 1e3 * float(jnp.finfo(q.dtype).eps) * max(float(sv[0]), 1.0):
            raise ValueError(
                f"{name}: the constraints' Jacobian ∂C/∂q has rank < {c.shape[0]} at q_eq (dependent constraints)"
            )
        if float(jnp.max(jnp.abs(c))) > default_tol(q.dtype) * (1.0 + float(jnp.max(jnp.abs(q)))) ** 2:
            raise ValueError(
                f"{name}: q_eq is off the constraint surface (max |C| = {float(jnp.max(jnp.abs(c))):.3g}); "
                "use jl.project or jl.equilibria(..., constraints=C) to find a point on it"
            )
    return (lin, qddot) if drift else lin


def _fix_sign(V):
    """Each column scaled by a unit of its own phase so that its largest entry is real and positive: eigenvectors
    are defined up to that factor, and a fixed choice makes the modes reproducible (plots, tests)."""
    i = jnp.argmax(jnp.abs(V), axis=0)
    big = V[i, jnp.arange(V.shape[1])]
    return V * (jnp.abs(big) / big)


def _rounding(dtype, d: int) -> float:
    """The relative size below which an eigenvalue of a ``d``-dimensional problem is rounding: ``100 d eps``."""
    return 100 * d * float(jnp.finfo(dtype).eps)


@jax.jit
def _symmetric_modes(M, K, T):
    # K v = ω² M v with M = R Rᵀ becomes the symmetric problem (R⁻¹ K R⁻ᵀ) w = ω² w, v = R⁻ᵀ w (M-orthonormal)
    R = jnp.linalg.cholesky(0.5 * (M + M.T))
    A = solve_triangular(R, solve_triangular(R, 0.5 * (K + K.T), lower=True).T, lower=True)
    w2, W = jnp.linalg.eigh(0.5 * (A + A.T))
    # a neutral mode (ω² = 0 exactly, a free or cyclic direction) comes back at rounding, either sign; snapped to 0
    # so that the documented sign rule (negative: unstable) does not read rounding as instability
    w2 = jnp.where(jnp.abs(w2) <= _rounding(w2.dtype, w2.shape[0]) * jnp.max(jnp.abs(w2)), 0.0, w2)
    V = solve_triangular(R.T, W, lower=False)
    return Modes(jnp.sign(w2) * jnp.sqrt(jnp.abs(w2)), _fix_sign(T @ V))


@jax.jit
def _quadratic_modes(M, Cv, K, T):
    # (M s² + C s + K) v = 0 as the first-order system ẋ = A x on x = (δs, δṡ)
    d = M.shape[0]
    MinvK, MinvC = jnp.split(jnp.linalg.solve(M, jnp.concatenate([K, Cv], axis=1)), 2, axis=1)
    A = jnp.block([[jnp.zeros_like(M), jnp.eye(d, dtype=M.dtype)], [-MinvK, -MinvC]])
    s, V = jnp.linalg.eig(A)
    # real and imaginary parts at rounding (a neutral mode, an undamped or overdamped pair) snapped to exactly 0:
    # the sign of Im ω reads as decay or growth, and equal real parts must compare equal for the sort
    omega = -1j * s
    small = _rounding(A.dtype, 2 * d) * jnp.max(jnp.abs(s))
    omega = jax.lax.complex(*(jnp.where(jnp.abs(x) <= small, 0.0, x) for x in (omega.real, omega.imag)))
    # sorted by real part, ties by imaginary part; real parts within rounding of each other count as equal, so
    # the order does not depend on rounding (a stable sort on the quantized real part)
    key = jnp.round(omega.real / jnp.maximum(small, jnp.finfo(A.dtype).tiny))
    order = jnp.lexsort((omega.imag, key))
    modes = T.astype(V.dtype) @ V[:d, order]
    return Modes(omega[order], _fix_sign(modes / jnp.linalg.norm(modes, axis=0)))


def _check_mass(M, method: str) -> None:
    """The reduced mass matrix must be positive definite for ``"symmetric"`` (the Cholesky factor of
    ``K v = ω² M v``) and invertible for ``"quadratic"`` (``M⁻¹`` in the state matrix); NaN modes otherwise."""
    Mn = np.asarray(M)
    eig = np.linalg.eigvalsh(0.5 * (Mn + Mn.T))
    scale = max(float(np.max(np.abs(eig))), float(np.finfo(Mn.dtype).tiny))
    tol = _rounding(Mn.dtype, Mn.shape[0]) * scale
    if np.min(np.abs(eig)) <= tol:
        raise ValueError(
            f"normal_modes: the mass matrix ∂²L/∂q̇² is singular at q_eq (eigenvalues "
            f"{np.array2string(eig, precision=3)}): some coordinate has no kinetic term; there are no normal modes"
        )
    if method == "symmetric" and eig[0] < 0:
        kind = "negative definite" if eig[-1] < 0 else "indefinite"
        raise ValueError(
            f"normal_modes: the mass matrix ∂²L/∂q̇² is {kind} at q_eq (eigenvalues "
            f"{np.array2string(eig, precision=3)}): method='symmetric' needs it positive definite; "
            "method='quadratic' takes any invertible mass matrix"
        )


def normal_modes(
    L: Callable,
    q_eq,
    qdot_eq=None,
    t=0.0,
    *,
    constraints: Callable | None = None,
    forces: Callable | None = None,
    method: str = "symmetric",
) -> Modes:
    """Normal modes about an equilibrium: ``(frequencies, modes)``.

    ``method="symmetric"`` (default) solves ``K v = ω² M v`` for the ``linearize`` matrices (``C = 0``, ``K``
    symmetric: a conservative system without gyroscopic terms). ``frequencies`` is ``(d,)``, sorted by ``ω²``
    (one per degree of freedom, ``d = n − m`` with constraints), real: ``√ω²`` for a stable mode, and ``−√(−ω²)``
    for an unstable one (``ω² < 0``: the mode grows as ``e^{|ω| t}``), so a negative frequency flags instability.
    ``modes`` is ``(n, d)``, column ``k`` the mode of ``frequencies[k]`` in ``q``-space (mapped back through the
    tangent basis with constraints), normalized in the kinetic metric, ``modesᵀ M modes = I``, with its largest
    entry positive. On concrete inputs a nonzero ``C`` or an asymmetric ``K`` is refused with a ``ValueError``.

    ``method="quadratic"`` solves the quadratic eigenproblem ``(M s² + C s + K) v = 0`` by the eigenvalues of the
    state matrix ``[[0, I], [−M⁻¹K, −M⁻¹C]]``, for gyroscopic and damped systems (and steady motions, where
    ``K`` can be asymmetric). It returns all ``2d`` solutions as complex ``frequencies`` ``ω = −i s``
    (``δq ∝ Re(v e^{iωt})``), sorted by real part: a stable undamped system gives pairs ``±ω`` (the last ``d`` are
    the positive ones), ``Im ω > 0`` is a decaying mode and ``Im ω < 0`` a growing one. ``modes`` is
    ``(n, 2d)`` complex, unit columns with the largest entry real positive. This route uses
    ``jnp.linalg.eig``, which JAX runs on CPU and differentiates only for the eigenvalues.
    """
    if method not in ("symmetric", "quadratic"):
        raise ValueError(f"normal_modes: method must be 'symmetric' or 'quadratic', got {method!r}")
    lin = _linearization("normal_modes", L, q_eq, qdot_eq, t, constraints, forces)
    M, Cv, K, T = lin.M, lin.C, lin.K, lin.basis
    if not is_tracer(M):
        _check_mass(M, method)
    if method == "quadratic":
        return _quadratic_modes(M, Cv, K, T)
    if not is_tracer(M, Cv, K):
        scale = float(jnp.sqrt(jnp.max(jnp.abs(M)) * jnp.max(jnp.abs(K)))) or 1.0
        if float(jnp.max(jnp.abs(Cv))) > default_tol(M.dtype) * scale:
            raise ValueError(
                "normal_modes: the linearization has velocity terms C ≠ 0 (gyroscopic or damping forces); "
                "use method='quadratic' for the state-space eigenvalues"
            )
        if float(jnp.max(jnp.abs(K - K.T))) > default_tol(M.dtype) * float(jnp.max(jnp.abs(K)) or 1.0):
            raise ValueError(
                "normal_modes: the stiffness K is not symmetric (a steady motion, or position-dependent "
                "non-conservative forces); use method='quadratic'"
            )
    return _symmetric_modes(M, K, T)


def equilibria(
    L: Callable,
    q_guess,
    qdot_eq=None,
    t=0.0,
    *,
    constraints: Callable | None = None,
    forces: Callable | None = None,
    tol: float | None = None,
    max_steps: int = 50,
) -> Equilibria:
    """Equilibria (or steady motions at velocity ``qdot_eq``) near each guess, by Newton's method.

    Solves ``q̈(q, q̇₀, t) = 0`` (``q̇₀ = qdot_eq``, default zeros) as the Euler–Lagrange residual at ``q̈ = 0``,
    ``r(q, q̇₀, 0, t) = 0``: at rest this is ``∂V_eff/∂q = 0``, the generalized force at rest ``∂L/∂q + Q``
    vanishing (``V_eff = −L(q, 0, t)``; for a bead on a hoop rotating at ``ω``, ``V − ½ m R² ω² sin²θ``). With
    holonomic constraints (a System's own by default) the unknowns are ``(q, λ)`` and the equations
    ``r = Jᵀλ``, ``C(q, t) = 0``. Steps are least-squares Newton steps ``δx = −F_x⁺ F`` (pseudo-inverse: cyclic
    coordinates make ``F_x`` singular and stay where they are),
    halved until the residual decreases; converged when the step is below ``tol (1 + ‖q‖∞)`` (default ``√eps``),
    after which two more full steps bring ``q`` to rounding. ``jax.grad`` gives the implicit derivative ``∂q/∂θ``
    of the equilibrium with respect to parameters of ``L``.

    ``q_guess``: ``(..., n)``, leading axes a batch of guesses; ``qdot_eq``: ``(n,)`` or ``(..., n)``.
    Returns ``Equilibria(q, converged, residual, steps)`` with the batch shape; nothing is raised for guesses
    that do not converge: check ``converged``.
    """
    q_guess = jnp.asarray(q_guess)
    if not jnp.issubdtype(q_guess.dtype, jnp.floating):
        q_guess = q_guess.astype(jnp.result_type(float))
    if q_guess.ndim < 1:
        raise ValueError(f"equilibria: q_guess must have shape (..., n), got {q_guess.shape}")
    qdot = jnp.zeros_like(q_guess) if qdot_eq is None else jnp.asarray(qdot_eq, dtype=q_guess.dtype)
    try:
        qdot = jnp.broadcast_to(qdot, q_guess.shape)
    except ValueError:
        raise ValueError(
            f"equilibria: qdot_eq of shape {qdot.shape} does not fit q_guess of shape {q_guess.shape}"
        ) from None
    if not is_tracer(q_guess, qdot) and not (np.all(np.isfinite(q_guess)) and np.all(np.isfinite(qdot))):
        raise ValueError("equilibria: q_guess and qdot_eq must be finite")
    tol, max_steps = check_newton_options("equilibria", tol, max_steps)
    n = q_guess.shape[-1]
    _check_coordinates("equilibria", "q_guess", L, q_guess.reshape(-1, n)[0], qdot.reshape(-1, n)[0], t)
    C = _own_constraints("equilibria", L, constraints)
    if isinstance(L, System) and forces is None:
        forces = L.forces
    data, static = partition((L, C, forces))
    tol = default_tol(q_guess.dtype) if tol is None else tol
    out = _equilibria(
        data,
        q_guess.reshape(-1, n),
        qdot.reshape(-1, n),
        jnp.asarray(t, dtype=q_guess.dtype),
        static=static,
        tol=tol,
        max_steps=max_steps,
    )
    batch = q_guess.shape[:-1]
    return Equilibria(
        out.q.reshape(q_guess.shape),
        out.converged.reshape(batch),
        out.residual.reshape(batch),
        out.steps.reshape(batch),
    )


@functools.partial(jax.jit, static_argnames=("static", "tol", "max_steps"))
def _equilibria(data, q_guess, qdot, t, *, static, tol, max_steps):
    """``equilibria`` on a flat batch ``(B, n)``, one Newton solve per guess.

    The unknowns are ``q`` (and ``λ`` with constraints) and the equations the Euler–Lagrange residual at
    ``q̈ = 0``, ``r(q, q̇₀, 0, t) − Jᵀλ = 0`` (with ``C(q, t) = 0``): the same roots as ``q̈ = 0``, without the
    solves that ``jl.accelerations`` would put into every Newton step (and into its compile time).
    """
    L, C, Q = combine(data, static)
    r = euler_lagrange_residual(L, Q)
    n = q_guess.shape[-1]

    def one(q0, v0):
        zero = jnp.zeros_like(q0)

        def F(x):
            q = x[:n]
            if C is None:
                return r(q, v0, zero, t)
            lam = x[n:]
            return jnp.concatenate([r(q, v0, zero, t) - jax.jacfwd(C)(q, t).T @ lam, C(q, t)])

        def direction(x, res):
            return -jnp.linalg.pinv(jax.jacfwd(F)(x)) @ res

        x0 = q0 if C is None else jnp.concatenate([q0, jnp.zeros(jax.eval_shape(C, q0, t).shape, q0.dtype)])
        x, ok, steps = newton(F, direction, x0, tol=tol, max_steps=max_steps)
        x = jnp.where(ok, polish(F, direction, x), x)
        res = F(x)
        # A small step is not a root: where F is not in the range of its Jacobian (a zero Jacobian, or a minimum
        # of ‖F‖ that is no root: L = ½q̇² + q) the least-squares step is zero and the residual stays. Converged
        # needs the residual explained by the Jacobian (what is left of F after the step, F + J δ, at most half of
        # F), or the residual at the rounding of the Jacobian's terms.
        J = jax.lax.stop_gradient(jax.jacfwd(F)(x))
        rest = jnp.max(jnp.abs(res - J @ (jnp.linalg.pinv(J) @ res)))
        size = jnp.max(jnp.abs(res))
        explained = (rest <= 0.5 * size) | (size <= tol * jnp.max(jnp.abs(J)) * (1.0 + jnp.max(jnp.abs(x))))
        return Equilibria(x[:n], ok & explained & jnp.isfinite(size), size, steps)

    return jax.vmap(one)(q_guess, qdot)
