"""Sensitivity of the flow: the maximal Lyapunov exponent (Benettin) and the finite-time flow Jacobian.

The flow ``Φ_t`` maps an initial state ``x₀ = (q₀, q̇₀)`` to the state ``x(t)`` that ``jl.simulate`` reaches. Its
tangent map ``δx(t) = ∂Φ_t/∂x₀ · δx₀`` is one forward-mode ``jvp`` through the integrator, so neither the
variational equations nor the Jacobian need to be written by hand.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._checks import check_dt, check_initial_state, check_states, check_steps, check_time
from ._problem import make_problem
from ._pytree import combine, is_tracer, partition
from ._simulate import simulate


def _checked(problem, q0, qdot0, dt, steps, t0):
    """The shared input checks of ``simulate``, for the Lyapunov tools."""
    steps = check_steps(steps)
    q0, qdot0, dtype = check_states(q0, qdot0)
    check_dt(dt, dtype)
    check_time(t0)
    n = q0.shape[-1]
    check_initial_state(problem, q0.reshape(-1, n), qdot0.reshape(-1, n), jnp.asarray(t0, dtype))
    return q0, qdot0, dtype


def _flow(problem, x, t, dt, steps, method):
    """``Φ``: the state ``(q, q̇)`` stacked as ``(2n,)`` after ``steps`` steps of ``dt`` from ``x`` at ``t``."""
    n = x.shape[-1] // 2
    tr = simulate(problem, x[:n], x[n:], dt=dt, steps=steps, t0=t, method=method, save_every=steps, check=False)
    return jnp.concatenate([tr.q[-1], tr.qdot[-1]])


@functools.partial(jax.jit, static_argnames=("static", "method", "block", "n_blocks"))
def _benettin(data, x0, d0, t0, dt, *, static, method, block, n_blocks):
    problem = combine(data, static)

    def one(x0):
        def renormalize(carry, k):
            x, d, total = carry
            t = t0 + (k * block) * dt
            x, d = jax.jvp(lambda y: _flow(problem, y, t, dt, block, method), (x,), (d,))
            growth = jnp.linalg.norm(d)
            total = total + jnp.log(growth)
            return (x, d / growth, total), total

        ks = jnp.arange(n_blocks)
        _, totals = jax.lax.scan(renormalize, (x0, d0, jnp.zeros((), x0.dtype)), ks)
        return totals

    return jax.vmap(one)(x0)


def lyapunov_exponent(
    L: Callable,
    q0,
    qdot0,
    *,
    dt,
    steps: int,
    renormalize_every: int = 10,
    method="rk4",
    t0=0.0,
    constraints: Callable | None = None,
    forces: Callable | None = None,
    velocity_constraints: Callable | None = None,
    tangent=None,
    return_history: bool = False,
):
    """The maximal Lyapunov exponent ``λ = lim (1/t) ln |δx(t)| / |δx(0)|`` of the flow of ``L`` (Benettin's method).

    A tangent vector ``δx = (δq, δq̇)`` is carried along the trajectory by the ``jvp`` of the integrator's flow,
    and every ``renormalize_every`` steps (time ``τ = renormalize_every · dt``) it is rescaled to unit length; the
    logarithms of the growth factors add up to ``λ ≈ Σ_k ln |δx_k| / (K τ)`` after ``K`` renormalizations. The
    renormalization keeps ``δx`` finite however chaotic the motion; it does not bias the result. For a regular
    (integrable) motion ``λ → 0`` like ``ln t / t``; for a linear system ``ẍ = k x`` it is ``√k``.

    Args:
      L: a Lagrangian ``L(q, qdot, t)`` or a ``jl.System``.
      q0, qdot0: ``(..., n)``; leading axes are a batch, each member gets its own exponent.
      dt, steps, method, t0, constraints, forces, velocity_constraints: as in ``jl.simulate``; the exponent is
        estimated over ``t = steps · dt``, and ``steps`` must be a multiple of ``renormalize_every``.
      tangent: initial ``δx`` of shape ``(2n,)``; default a fixed random direction (``jax.random.key(0)``), which
        has a component along the most unstable direction with probability one.
      return_history: also return the running estimates.

    Returns:
      ``λ`` of shape ``(...)``, in units of 1/time. With ``return_history``: ``(λ, t (K,), λ(t) (..., K))``, the
        estimate ``Σ_{j≤k} ln |δx_j| / t_k`` after each renormalization.
    """
    problem = make_problem(L, constraints, forces, velocity_constraints)
    q0, qdot0, dtype = _checked(problem, q0, qdot0, dt, steps, t0)
    r = renormalize_every
    if not isinstance(r, (int, np.integer)) or isinstance(r, bool) or r < 1 or steps % r:
        raise ValueError(f"renormalize_every must be a positive integer that divides steps={steps}, got {r!r}")
    batch, n = q0.shape[:-1], q0.shape[-1]
    x0 = jnp.concatenate([q0, qdot0], axis=-1).reshape(-1, 2 * n)
    if tangent is None:
        tangent = jax.random.normal(jax.random.key(0), (2 * n,), dtype)
    tangent = jnp.asarray(tangent, dtype)
    if tangent.shape != (2 * n,):
        raise ValueError(f"tangent must have shape (2n,) = ({2 * n},), got {tangent.shape}")
    if not is_tracer(tangent) and not np.linalg.norm(np.asarray(tangent)) > 0:
        raise ValueError("tangent must be a non-zero vector")
    tangent = tangent / jnp.linalg.norm(tangent)
    data, static = partition(problem)
    totals = _benettin(
        data,
        x0,
        tangent,
        jnp.asarray(t0, dtype),
        jnp.asarray(dt, dtype),
        static=static,
        method=method,
        block=int(r),
        n_blocks=int(steps // r),
    )
    times = jnp.asarray(dt, dtype) * r * jnp.arange(1, steps // r + 1, dtype=dtype)
    running = (totals / times).reshape(*batch, -1)
    lam = running[..., -1]
    if return_history:
        return lam, times, running
    return lam


@functools.partial(jax.jit, static_argnames=("static", "method", "steps"))
def _jacobian(data, x0, t0, dt, *, static, method, steps):
    problem = combine(data, static)
    return jax.vmap(jax.jacfwd(lambda x: _flow(problem, x, t0, dt, steps, method)))(x0)


def flow_jacobian(
    L: Callable,
    q0,
    qdot0,
    *,
    dt,
    steps: int,
    method="rk4",
    t0=0.0,
    constraints: Callable | None = None,
    forces: Callable | None = None,
    velocity_constraints: Callable | None = None,
):
    """The finite-time Jacobian of the flow, ``∂(q(t), q̇(t)) / ∂(q₀, q̇₀)`` at ``t = t0 + steps · dt``.

    Computed by ``jax.jacfwd`` through the integrator: ``2n`` tangent directions pushed forward at once. For a
    Hamiltonian flow written in ``(q, p)`` it would be symplectic; in ``(q, q̇)`` its determinant is
    ``det M(q₀) / det M(q(t))`` (Liouville), ``1`` when the mass matrix is constant.

    Returns:
      ``(..., 2n, 2n)``, rows ``(q, q̇)`` at ``t``, columns ``(q₀, q̇₀)``.
    """
    problem = make_problem(L, constraints, forces, velocity_constraints)
    q0, qdot0, dtype = _checked(problem, q0, qdot0, dt, steps, t0)
    batch, n = q0.shape[:-1], q0.shape[-1]
    x0 = jnp.concatenate([q0, qdot0], axis=-1).reshape(-1, 2 * n)
    data, static = partition(problem)
    J = _jacobian(
        data, x0, jnp.asarray(t0, dtype), jnp.asarray(dt, dtype), static=static, method=method, steps=int(steps)
    )
    return J.reshape(*batch, 2 * n, 2 * n)
