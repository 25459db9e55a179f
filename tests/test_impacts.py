"""The impact catalog (``systems.impacts``) against independent closed forms and references.

- double pendulum with an elbow stop: the stop's impulse is internal, so the angular momentum about the pivot,
  ``p₁ + p₂``, is kept, and Newton's law reverses the relative rate, ``(θ̇₂ − θ̇₁)⁺ = −e (θ̇₂ − θ̇₁)⁻``: two
  conditions that fix the post-impact velocities without the mass-matrix formula; ``e = 1`` keeps the energy;
- rimless wheel: the stride map's closed-form fixed point and eigenvalue ``cos²(2α)`` (Coleman, Chatterjee & Ruina
  1997), by ``jax.grad`` through one event-terminated stride;
- compass gait: Goswami, Thuilot & Espiau's (1998) impact matrices ``Q⁺ q̇⁺ = Q⁻ q̇⁻``, and the period-one gait
  and its multipliers against SciPy (``solve_ivp`` with events at rtol 1e-12, the equations of motion from SymPy,
  Newton with finite differences).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxlagrange.systems import impacts

import jaxlagrange as jl
from jaxlagrange import systems


@pytest.mark.slow
def test_elbow_stop_keeps_the_angular_momentum_and_reverses_the_relative_rate():
    sys = systems.double_pendulum_stop(e=0.7)
    tr = jl.simulate(sys, sys.q0, sys.qdot0, dt=0.005, steps=400, save_every=400)
    ev = tr.events
    c = int(ev.count)
    assert c >= 2 and not bool(ev.overflow)
    p = jl.momenta(sys)
    for k in range(c):
        q, vm, vp = ev.q[k], ev.qdot_before[k], ev.qdot[k]
        np.testing.assert_allclose(abs(q[1] - q[0]), 1.0, atol=1e-12)  # at the stop
        np.testing.assert_allclose(jnp.sum(p(q, vp, 0.0)), jnp.sum(p(q, vm, 0.0)), rtol=1e-12)
        np.testing.assert_allclose(vp[1] - vp[0], -0.7 * (vm[1] - vm[0]), rtol=1e-12)
    assert np.all(np.abs(np.asarray(tr.q[..., 1] - tr.q[..., 0])) <= 1.0 + 1e-12)
    # e = 1: the energy is kept across the impacts, to RK4's accuracy (about 2e-7 at this step and these rates,
    # with or without impacts)
    el = systems.double_pendulum_stop(e=1.0)
    tr = jl.simulate(el, el.q0, el.qdot0, dt=0.005, steps=400, save_every=20)
    E = jax.vmap(jl.energy(el), in_axes=(0, 0, None))(tr.q, tr.qdot, 0.0)
    assert int(tr.events.count) >= 1
    np.testing.assert_allclose(E, E[0], rtol=1e-6)


@pytest.mark.slow
def test_rimless_wheel_stride_fixed_point_and_eigenvalue_cos2_2alpha():
    w = systems.rimless_wheel()
    alpha = float(w.params["alpha"])
    omega = float(w.qdot0[0])  # the closed-form fixed point

    def stride_rate(om):
        return impacts.stride(w, jnp.stack([-alpha, om]), dt=2e-3, steps=800)[1]

    np.testing.assert_allclose(stride_rate(omega), omega, rtol=1e-7)
    np.testing.assert_allclose(jax.grad(stride_rate)(omega), np.cos(2 * alpha) ** 2, rtol=1e-7)


def test_compass_gait_impact_is_goswamis():
    cg = systems.compass_gait()
    m, mH, a, b = 5.0, 10.0, 0.5, 0.5
    l = a + b
    q, v = jnp.array([0.3235, -0.2187]), jnp.array([-0.9, 0.8])
    qp, vp = impacts.heel_strike(cg.params, q, v, 0.0)
    c = np.cos(q[1] - q[0])  # cos 2α, 2α the angle between the legs
    Qm = np.array([[-m * a * b, -m * a * b + (mH * l**2 + 2 * m * a * l) * c], [0, -m * a * b]])
    Qp = np.array([[m * b * (b - l * c), m * l * (l - b * c) + m * a**2 + mH * l**2], [m * b**2, -m * b * l * c]])
    w = np.linalg.solve(Qp, Qm @ np.asarray(v)[::-1])  # Goswami's order: (swing, stance)
    np.testing.assert_allclose(qp, q[::-1], rtol=0, atol=0)
    np.testing.assert_allclose(vp, w[::-1], rtol=1e-13)


def _scipy_gait(gamma, m=5.0, mH=10.0, a=0.5, b=0.5, g=9.81):
    """The stride map of the compass gait in SciPy: EOM from SymPy, heel strike by Goswami's matrices."""
    import sympy as sp
    from scipy.integrate import solve_ivp

    ts, tn, ws, wn = sp.symbols("ts tn ws wn")
    l = a + b
    pts = [
        (m, sp.Matrix([a * sp.sin(ts), a * sp.cos(ts)])),
        (mH, sp.Matrix([l * sp.sin(ts), l * sp.cos(ts)])),
        (m, sp.Matrix([l * sp.sin(ts) - b * sp.sin(tn), l * sp.cos(ts) - b * sp.cos(tn)])),
    ]
    q, w = sp.Matrix([ts, tn]), sp.Matrix([ws, wn])
    T = sum(mi * ((r.jacobian(q) * w).T * (r.jacobian(q) * w))[0] / 2 for mi, r in pts)
    V = sum(mi * g * r[1] for mi, r in pts)
    L = T - V
    M = sp.hessian(L, w)
    f = sp.Matrix([sp.diff(L, qi) for qi in q]) - sp.Matrix([sp.diff(L, wi) for wi in w]).jacobian(q) * w
    Mf, ff = sp.lambdify((ts, tn, ws, wn), M), sp.lambdify((ts, tn, ws, wn), f)

    def rhs(t, y):
        acc = np.linalg.solve(np.array(Mf(*y), float), np.array(ff(*y), float).ravel())
        return [y[2], y[3], acc[0], acc[1]]

    def strike(t, y):
        return y[0] + y[1] - 2 * gamma

    strike.terminal, strike.direction = True, 1

    def P(x):
        # the stride starts on the guard and rises off it: the first 0.05 s without events (no heel strike there)
        tol = dict(method="DOP853", rtol=1e-12, atol=1e-12)
        start = solve_ivp(rhs, (0, 0.05), x, **tol).y[:, -1]
        sol = solve_ivp(rhs, (0.05, 3), start, events=strike, **tol)
        y = sol.y_events[0][0]
        c = np.cos(y[1] - y[0])
        Qm = np.array([[-m * a * b, -m * a * b + (mH * l**2 + 2 * m * a * l) * c], [0, -m * a * b]])
        Qp = np.array([[m * b * (b - l * c), m * l * (l - b * c) + m * a**2 + mH * l**2], [m * b**2, -m * b * l * c]])
        wv = np.linalg.solve(Qp, Qm @ y[2:][::-1])
        return np.array([y[1], y[0], wv[1], wv[0]])

    return P


@pytest.mark.slow
def test_periodic_orbit_finds_the_rimless_wheels_closed_form_gait():
    # Newton with jacfwd on the stride map, from a guess 20% off: the fixed point ω* and the multipliers, 0 for θ
    # (every stride ends at θ = −α) and cos²(2α) for ω
    w = systems.rimless_wheel()
    alpha, omega = float(w.params["alpha"]), float(w.qdot0[0])
    orbit = jl.periodic_orbit(lambda x: impacts.stride(w, x, dt=2e-3, steps=800), jnp.array([-alpha, 0.8 * omega]))
    assert orbit.converged and orbit.iterations <= 6
    np.testing.assert_allclose(orbit.x, [-alpha, omega], rtol=1e-7)
    np.testing.assert_allclose(np.sort(np.abs(orbit.multipliers)), [0.0, np.cos(2 * alpha) ** 2], atol=1e-7)


@pytest.mark.slow
@pytest.mark.timeout(900)  # a batch of strides compiles for minutes on a loaded 2-core machine
def test_compass_gait_period_one_gait_and_multipliers_against_scipy():
    # the same Newton with central differences on both sides: JAX's strides (one batch of 9: the state and its
    # ±h perturbations) and SciPy's (DOP853 with event location at rtol 1e-12)
    cg = systems.compass_gait()
    gamma = float(cg.params["gamma"])
    h = 1e-6

    @jax.jit
    def batch(X):
        tr = jl.simulate(cg, X[:, :2], X[:, 2:], dt=1e-3, steps=1500, save_every=1500, max_events=1)
        return jnp.concatenate([tr.q[:, -1], tr.qdot[:, -1]], -1)

    # the post-impact states lie on the guard θ_s + θ_ns = 2γ, and so do their images: the map is taken on the
    # guard's tangent space, basis T (4, 3); its multipliers are those of DP restricted there, and 0 (off the guard)
    T = np.array([[1, -1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], float).T
    T[:, 0] /= np.sqrt(2)

    def P_jax(x):
        X = np.concatenate([x[None], x + h * T.T, x - h * T.T, x[None], x[None]])  # a batch of 9
        Y = np.asarray(batch(jnp.asarray(X)))
        return Y[0], T.T @ ((Y[1:4] - Y[4:7]) / (2 * h)).T

    P = _scipy_gait(gamma)

    def P_scipy(x):
        return P(x), T.T @ np.stack([(P(x + h * e) - P(x - h * e)) / (2 * h) for e in T.T], axis=1)

    fixed = []
    for stride_map in (P_jax, P_scipy):
        x = np.asarray(jnp.concatenate([cg.q0, cg.qdot0]))
        for _ in range(6):  # Newton on the guard
            Px, A = stride_map(x)
            x = x - T @ np.linalg.solve(A - np.eye(3), T.T @ (Px - x))
        mult = np.append(np.linalg.eigvals(stride_map(x)[1]), 0.0)
        fixed.append((x, mult[np.argsort(-np.abs(mult))]))
    (x_jax, m_jax), (x_ref, m_ref) = fixed
    np.testing.assert_allclose(x_jax, x_ref, rtol=0, atol=1e-8)
    np.testing.assert_allclose(m_jax, m_ref, atol=1e-6)
    assert np.all(np.abs(m_jax) < 1)  # the gait at 3° is stable
