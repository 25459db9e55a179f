"""The routes the benchmarks compare: the engine, the same physics hand-written in JAX, numba, SymPy, SciPy, diffrax.

Every route integrates the same initial conditions with classical RK4 (except SciPy's adaptive ``solve_ivp`` and
diffrax's Tsit5, which are there for reference) and returns the final state, so the suite can check that the
routes agree before it times them. Units: ``m = l = 1``, ``g = 9.81``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

import jaxlagrange as jl
from jaxlagrange import _fastmath

G = 9.81


# --- double pendulum by angles ----------------------------------------------------------------------------------


def double_pendulum_lagrangian(q, qdot, t):
    """``L = θ̇₁² + ½ θ̇₂² + cos(θ₁ − θ₂) θ̇₁ θ̇₂ + 2 g cos θ₁ + g cos θ₂`` (unit masses and rods)."""
    th1, th2 = q[0], q[1]
    w1, w2 = qdot[0], qdot[1]
    return w1**2 + 0.5 * w2**2 + jnp.cos(th1 - th2) * w1 * w2 + 2 * G * jnp.cos(th1) + G * jnp.cos(th2)


def double_pendulum_lagrangian_p(p):
    """``double_pendulum_lagrangian`` with ``g = p[0]`` and the second bob's mass ``m₂ = p[1]`` (unit first mass and
    rods): ``L = ½(1 + m₂) θ̇₁² + ½ m₂ θ̇₂² + m₂ cos(θ₁ − θ₂) θ̇₁ θ̇₂ + (1 + m₂) g cos θ₁
    + m₂ g cos θ₂``; at ``p = (G, 1)`` it is ``double_pendulum_lagrangian``."""
    g, m2 = p[0], p[1]

    def L(q, qdot, t):
        th1, th2 = q[0], q[1]
        w1, w2 = qdot[0], qdot[1]
        return (
            0.5 * (1 + m2) * w1**2
            + 0.5 * m2 * w2**2
            + m2 * jnp.cos(th1 - th2) * w1 * w2
            + (1 + m2) * g * jnp.cos(th1)
            + m2 * g * jnp.cos(th2)
        )

    return L


def double_pendulum_eom(q, qdot, t):
    """Closed-form ``(θ̈₁, θ̈₂)`` of ``double_pendulum_lagrangian``, as a physicist would hand-write it."""
    th1, th2 = q[0], q[1]
    w1, w2 = qdot[0], qdot[1]
    c, s = jnp.cos(th1 - th2), jnp.sin(th1 - th2)
    den = 2 - c * c
    a1 = (-s * (w2**2 + w1**2 * c) - G * (2 * jnp.sin(th1) - c * jnp.sin(th2))) / den
    a2 = (s * (2 * w1**2 + w2**2 * c) + 2 * G * (jnp.sin(th1) * c - jnp.sin(th2))) / den
    return jnp.stack([a1, a2])


def double_pendulum_eom_fast(q, qdot, t):
    """``double_pendulum_eom`` with the polynomial ``sincos`` of ``jaxlagrange._fastmath`` for ``jnp.sin``/``jnp.cos``.

    The raw variant (NaN beyond ``|θ| = 10⁶``) is fine here: the benchmark's angles stay of order one.
    """
    th1, th2 = q[0], q[1]
    w1, w2 = qdot[0], qdot[1]
    s, c = _fastmath.sincos_raw(th1 - th2)
    s1, s2 = _fastmath.sin_raw(th1), _fastmath.sin_raw(th2)
    den = 2 - c * c
    a1 = (-s * (w2**2 + w1**2 * c) - G * (2 * s1 - c * s2)) / den
    a2 = (s * (2 * w1**2 + w2**2 * c) + 2 * G * (s1 * c - s2)) / den
    return jnp.stack([a1, a2])


def double_pendulum_state(batch: int, dtype=np.float64, seed: int = 0):
    """Angles and rates uniform in ``[−1, 1]``: a spread of regular and chaotic motions."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, (batch, 2)).astype(dtype), rng.uniform(-1, 1, (batch, 2)).astype(dtype)


# --- plane pendulum in Cartesian coordinates, held by a multiplier ----------------------------------------------


def cartesian_pendulum_lagrangian(q, qdot, t):
    """``L = ½ (ẋ² + ẏ²) − g y``."""
    return 0.5 * (qdot[0] ** 2 + qdot[1] ** 2) - G * q[1]


def cartesian_pendulum_constraint(q, t):
    """``C = x² + y² − l²`` with ``l = 1``."""
    return jnp.stack([q[0] ** 2 + q[1] ** 2 - 1.0])


def cartesian_pendulum_eom(q, qdot, t):
    """``ẍ = −(v² − g y) x / l²``, ``ÿ = −(v² − g y) y / l² − g``."""
    k = qdot[0] ** 2 + qdot[1] ** 2 - G * q[1]
    return jnp.stack([-k * q[0], -k * q[1] - G])


def cartesian_pendulum_project(q, qdot, iters=1):
    """The projection the engine's ``RK4()`` applies, hand-written for ``M = I``, ``J = 2 (x, y)``: ``iters`` Newton
    steps ``q ← q − Jᵀ C / (J Jᵀ)``, then ``q̇ ← q̇ − Jᵀ (J q̇) / (J Jᵀ)``."""
    for _ in range(iters):
        c = q[0] ** 2 + q[1] ** 2 - 1.0
        s = c / (4 * (q[0] ** 2 + q[1] ** 2))
        q = jnp.stack([q[0] - 2 * q[0] * s, q[1] - 2 * q[1] * s])
    s = (q[0] * qdot[0] + q[1] * qdot[1]) / (q[0] ** 2 + q[1] ** 2)
    return q, jnp.stack([qdot[0] - q[0] * s, qdot[1] - q[1] * s])


def cartesian_pendulum_state(batch: int, dtype=np.float64, seed: int = 0):
    """Bobs on the unit circle at angles in ``[−2, 2]`` from the bottom, with tangential rates in ``[−2, 2]``."""
    rng = np.random.default_rng(seed)
    phi, w = rng.uniform(-2, 2, batch), rng.uniform(-2, 2, batch)
    q = np.stack([np.sin(phi), -np.cos(phi)], -1)
    v = np.stack([np.cos(phi) * w, np.sin(phi) * w], -1)
    return q.astype(dtype), v.astype(dtype)


# --- N-link chain by angles ---------------------------------------------------------------------------------------


def chain_lagrangian(q, qdot, t):
    """Unit point masses on unit massless rods, angles from the downward vertical:
    ``L = Σ_k ½ (ẋ_k² + ẏ_k²) − g y_k`` with ``x_k = Σ_{j≤k} sin θ_j``, ``y_k = −Σ_{j≤k} cos θ_j``."""
    y = -jnp.cumsum(jnp.cos(q))
    vx = jnp.cumsum(jnp.cos(q) * qdot)
    vy = jnp.cumsum(jnp.sin(q) * qdot)
    return jnp.sum(0.5 * (vx**2 + vy**2) - G * y)


def chain_state(n: int, batch: int, dtype=np.float64, seed: int = 0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.5, 0.5, (batch, n)).astype(dtype), rng.uniform(-0.5, 0.5, (batch, n)).astype(dtype)


# --- routes -----------------------------------------------------------------------------------------------------


def rk4_scan(eom, q, v, dt, steps, project=None):
    """Classical RK4 on ``q̇ = v``, ``v̇ = eom(q, v, t)`` in ``lax.scan``, final state only; ``project(q, v)`` after
    each step when given."""

    def body(carry, k):
        q, v = carry
        t = k * dt
        h = 0.5 * dt
        a1 = eom(q, v, t)
        a2 = eom(q + h * v, v + h * a1, t + h)
        a3 = eom(q + h * (v + h * a1), v + h * a2, t + h)
        a4 = eom(q + dt * (v + h * a2), v + dt * a3, t + dt)
        q = q + (dt / 6) * (v + 2 * (v + h * a1) + 2 * (v + h * a2) + (v + dt * a3))
        v = v + (dt / 6) * (a1 + 2 * a2 + 2 * a3 + a4)
        if project is not None:
            q, v = project(q, v)
        return (q, v), None

    return jax.lax.scan(body, (q, v), jnp.arange(steps, dtype=q.dtype))[0]


@functools.cache
def hand_route(eom, dt: float, steps: int, project=None):
    """The hand-written EOM with the same RK4, ``vmap`` over the batch and ``jit``: ``(q0, v0) -> (q, v)``."""
    return jax.jit(jax.vmap(lambda q, v: rk4_scan(eom, q, v, jnp.asarray(dt, q.dtype), steps, project)))


@functools.cache
def hand_route_soa(eom, dt: float, steps: int):
    """The same RK4 on a struct of arrays: the carry is one ``(B,)`` array per coordinate and ``eom`` acts on whole
    batches (the closed forms here are elementwise), ``jit`` only: ``(q0, v0) -> (q, v)``.

    Why this layout: under ``vmap(scan)`` the EOM's ``jnp.stack([a1, a2])`` becomes a ``concatenate`` inside the
    loop's fusions, and XLA:CPU emits those fusions as scalar code; with one array per coordinate the slices of the
    stack fold away and every fusion is vectorized (4 doubles a lane on AVX2). With XLA's scalar ``sin``/``cos`` that
    changes little; with polynomial ones it is the difference between 1× and several ×.
    """

    def axpy(x, c, y):
        return tuple(a + c * b for a, b in zip(x, y))

    def run(q0, v0):
        n = q0.shape[-1]
        dt_ = jnp.asarray(dt, q0.dtype)
        h = 0.5 * dt_

        def acc(q, v, t):
            a = eom(q, v, t)
            return tuple(a[i] for i in range(n))

        def body(carry, k):
            q, v = carry
            t = k * dt_
            a1 = acc(q, v, t)
            v2 = axpy(v, h, a1)
            a2 = acc(axpy(q, h, v), v2, t + h)
            v3 = axpy(v, h, a2)
            a3 = acc(axpy(q, h, v2), v3, t + h)
            v4 = axpy(v, dt_, a3)
            a4 = acc(axpy(q, dt_, v3), v4, t + dt_)
            q = tuple(x + (dt_ / 6) * (w + 2 * w2 + 2 * w3 + w4) for x, w, w2, w3, w4 in zip(q, v, v2, v3, v4))
            v = tuple(w + (dt_ / 6) * (b1 + 2 * b2 + 2 * b3 + b4) for w, b1, b2, b3, b4 in zip(v, a1, a2, a3, a4))
            return (q, v), None

        split = lambda x: tuple(x[:, i] for i in range(n))  # noqa: E731
        q, v = jax.lax.scan(body, (split(q0), split(v0)), jnp.arange(steps, dtype=q0.dtype))[0]
        return jnp.stack(q, -1), jnp.stack(v, -1)

    return jax.jit(run)


@functools.cache
def numba_double_pendulum(dt: float, steps: int):
    """``double_pendulum_eom`` and the same RK4 as ``rk4_scan``, compiled by numba (``@njit(parallel=True)``, IEEE
    arithmetic, libm ``sin``/``cos``) with ``prange`` over the batch: ``threads -> ((q0, v0) -> (q, v))``."""
    import numba

    @numba.njit(inline="always")
    def acc(th1, th2, w1, w2):
        c, s = np.cos(th1 - th2), np.sin(th1 - th2)
        den = 2 - c * c
        a1 = (-s * (w2**2 + w1**2 * c) - G * (2 * np.sin(th1) - c * np.sin(th2))) / den
        a2 = (s * (2 * w1**2 + w2**2 * c) + 2 * G * (np.sin(th1) * c - np.sin(th2))) / den
        return a1, a2

    @numba.njit(parallel=True)
    def integrate(q0, v0, dt, steps):
        q, v = np.empty_like(q0), np.empty_like(v0)
        h = 0.5 * dt
        for b in numba.prange(q0.shape[0]):
            x1, x2, w1, w2 = q0[b, 0], q0[b, 1], v0[b, 0], v0[b, 1]
            for _ in range(steps):
                a11, a12 = acc(x1, x2, w1, w2)
                a21, a22 = acc(x1 + h * w1, x2 + h * w2, w1 + h * a11, w2 + h * a12)
                a31, a32 = acc(x1 + h * (w1 + h * a11), x2 + h * (w2 + h * a12), w1 + h * a21, w2 + h * a22)
                a41, a42 = acc(x1 + dt * (w1 + h * a21), x2 + dt * (w2 + h * a22), w1 + dt * a31, w2 + dt * a32)
                x1 = x1 + (dt / 6) * (w1 + 2 * (w1 + h * a11) + 2 * (w1 + h * a21) + (w1 + dt * a31))
                x2 = x2 + (dt / 6) * (w2 + 2 * (w2 + h * a12) + 2 * (w2 + h * a22) + (w2 + dt * a32))
                w1 = w1 + (dt / 6) * (a11 + 2 * a21 + 2 * a31 + a41)
                w2 = w2 + (dt / 6) * (a12 + 2 * a22 + 2 * a32 + a42)
            q[b, 0], q[b, 1], v[b, 0], v[b, 1] = x1, x2, w1, w2
        return q, v

    def route(threads: int):
        def run(q0, v0):
            numba.set_num_threads(threads)
            return integrate(np.asarray(q0), np.asarray(v0), dt, steps)

        return run

    return route


def numba_threads() -> int:
    """The number of threads numba's all-cores route uses (numba's default: one per core)."""
    import numba

    return numba.config.NUMBA_NUM_THREADS


def engine_route(L, dt: float, steps: int, **options):
    """``jl.simulate`` with the final state only: ``(q0, v0) -> (q, v)``."""

    def run(q0, v0):
        tr = jl.simulate(L, q0, v0, dt=dt, steps=steps, save_every=steps, **options)
        return tr.q[:, -1], tr.qdot[:, -1]

    return run


def diffrax_route(eom, dt: float, steps: int):
    """diffrax ``Tsit5`` with a constant step on the hand-written EOM (7 stages a step, so not the same work)."""
    import diffrax

    def one(q, v):
        n = q.shape[-1]
        term = diffrax.ODETerm(lambda t, y, args: jnp.concatenate([y[n:], eom(y[:n], y[n:], t)]))
        sol = diffrax.diffeqsolve(
            term,
            diffrax.Tsit5(),
            t0=0.0,
            t1=dt * steps,
            dt0=dt,
            y0=jnp.concatenate([q, v]),
            stepsize_controller=diffrax.ConstantStepSize(),
            saveat=diffrax.SaveAt(t1=True),
            max_steps=steps,
        )
        y = sol.ys[-1]
        return y[:n], y[n:]

    return jax.jit(jax.vmap(one))


def sympy_double_pendulum():
    """SymPy's ``LagrangesMethod`` on the same double pendulum, its explicit ``rhs()`` (``M⁻¹ f`` solved
    symbolically) ``lambdify``-ed to NumPy: ``eom(q, v) -> q̈`` on whole batches ``(B, 2)``."""
    import sympy as sp
    from sympy.physics.mechanics import LagrangesMethod, dynamicsymbols

    th1, th2 = dynamicsymbols("theta1 theta2")
    w1, w2 = dynamicsymbols("theta1 theta2", 1)
    Ls = w1**2 + sp.Rational(1, 2) * w2**2 + sp.cos(th1 - th2) * w1 * w2 + 2 * G * sp.cos(th1) + G * sp.cos(th2)
    lm = LagrangesMethod(Ls, [th1, th2])
    lm.form_lagranges_equations()
    rhs = lm.rhs()  # (θ̇₁, θ̇₂, θ̈₁, θ̈₂)
    a = sp.symbols("a0:4")
    subs = {th1: a[0], th2: a[1], w1: a[2], w2: a[3]}
    acc = sp.lambdify(a, [rhs[2].subs(subs), rhs[3].subs(subs)], "numpy")

    def eom(q, v):
        a1, a2 = acc(q[:, 0], q[:, 1], v[:, 0], v[:, 1])
        return np.stack([a1, a2], -1)

    return eom


def numpy_rk4(eom, q, v, dt, steps):
    """Batched classical RK4 in NumPy on ``v̇ = eom(q, v)``."""
    for _ in range(steps):
        h = 0.5 * dt
        a1 = eom(q, v)
        a2 = eom(q + h * v, v + h * a1)
        a3 = eom(q + h * (v + h * a1), v + h * a2)
        a4 = eom(q + dt * (v + h * a2), v + dt * a3)
        q, v = (
            q + (dt / 6) * (v + 2 * (v + h * a1) + 2 * (v + h * a2) + (v + dt * a3)),
            v + (dt / 6) * (a1 + 2 * a2 + 2 * a3 + a4),
        )
    return q, v


def scipy_double_pendulum(q0, v0, t1, rtol=1e-11, atol=1e-13, method="RK45"):
    """SciPy ``solve_ivp``, one trajectory at a time, on the closed-form EOM in NumPy. The default tolerance gives
    about the error of RK4 at ``dt = 1e-3`` over ``t = 1`` (``~1e-11``), so both do the same job."""
    from scipy.integrate import solve_ivp

    def rhs(t, y):
        th1, th2, w1, w2 = y
        c, s = np.cos(th1 - th2), np.sin(th1 - th2)
        den = 2 - c * c
        a1 = (-s * (w2**2 + w1**2 * c) - G * (2 * np.sin(th1) - c * np.sin(th2))) / den
        a2 = (s * (2 * w1**2 + w2**2 * c) + 2 * G * (np.sin(th1) * c - np.sin(th2))) / den
        return [w1, w2, a1, a2]

    out = []
    for q, v in zip(q0, v0):
        sol = solve_ivp(rhs, (0.0, t1), np.concatenate([q, v]), method=method, rtol=rtol, atol=atol)
        out.append(sol.y[:, -1])
    out = np.asarray(out)
    return out[:, :2], out[:, 2:]
