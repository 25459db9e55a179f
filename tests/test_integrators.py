"""Integrator accuracy and geometry: fitted convergence orders against a SciPy reference, long-run energy,
symplecticity of the variational map."""

import functools

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import jaxlagrange as jl

G = 9.81


# the seed's double pendulum with unequal masses and rods
double_pendulum = functools.partial(helpers.double_pendulum, m2=1.5, l2=0.8, g=G)


def driven_pendulum(q, v, t, m2=1.0, l=1.0, A=0.3, w=2.5):
    # the seed's pendulum with driven support x = A cos ωt (explicitly time-dependent)
    phi, dphi = q[0], v[0]
    return 0.5 * m2 * (-2 * l * A * w * jnp.sin(w * t) * dphi * jnp.cos(phi) + l**2 * dphi**2) + m2 * G * l * jnp.cos(
        phi
    )


def _reference(L, q0, v0, T):
    acc = jax.jit(jl.accelerations(L))

    def rhs(t, y):
        n = len(y) // 2
        return np.concatenate([y[n:], np.asarray(acc(jnp.array(y[:n]), jnp.array(y[n:]), t))])

    sol = solve_ivp(rhs, (0.0, T), np.concatenate([q0, v0]), method="DOP853", rtol=1e-13, atol=1e-13)
    return sol.y[:, -1]


@pytest.mark.parametrize(
    "method,order,dts",
    [("rk4", 4, [0.02, 0.01, 0.005, 0.0025]), ("variational", 2, [0.02, 0.01, 0.005, 0.0025])],
)
@pytest.mark.parametrize("system", ["double", "driven"])
@pytest.mark.slow
def test_convergence_order(method, order, dts, system):
    # log(error) against log(dt) has slope = the method's order (4 for RK4, 2 for the midpoint variational rule).
    L, q0, v0 = {
        "double": (double_pendulum, np.array([1.0, -0.5]), np.array([0.0, 0.3])),
        "driven": (driven_pendulum, np.array([0.4]), np.array([0.0])),
    }[system]
    T = 1.0
    ref = _reference(L, q0, v0, T)
    errs = []
    for dt in dts:
        tr = jl.simulate(
            L, jnp.array(q0), jnp.array(v0), dt=dt, steps=round(T / dt), method=method, save_every=round(T / dt)
        )
        y = np.concatenate([tr.q[-1], tr.qdot[-1]])
        errs.append(np.max(np.abs(y - ref)))
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    print(f"{system} {method}: errors {errs}, fitted order {slope:.3f}")
    assert abs(slope - order) < 0.3


@pytest.mark.slow
def test_variational_energy_bounded_over_1e5_steps():
    # Symplectic integration of a conservative system: energy error oscillates, bounded, with no secular drift.
    q0, v0 = jnp.array([1.2, -0.4]), jnp.array([0.0, 0.0])
    tr = jl.simulate(double_pendulum, q0, v0, dt=1e-2, steps=100_000, method="variational", save_every=10)
    E = jax.vmap(jl.energy(double_pendulum), (0, 0, None))(tr.q, tr.qdot, 0.0)
    rel = np.abs(np.asarray(E - E[0]) / E[0])
    first, second = rel[: len(rel) // 2].max(), rel[len(rel) // 2 :].max()
    print(f"variational 1e5 steps: max rel energy error {rel.max():.3e} (halves {first:.3e}, {second:.3e})")
    assert rel.max() < 5e-3
    # no secular drift: the second half's envelope is no larger than the first's (with margin for oscillation)
    assert second < 1.5 * first
    # and the mean error does not trend: slope over the run is tiny against the error size
    slope = np.polyfit(np.arange(len(rel)) / len(rel), rel, 1)[0]
    assert abs(slope) < 0.5 * rel.max()


@pytest.mark.parametrize("order", [2, 4, 6])
@pytest.mark.slow
def test_variational_map_is_symplectic(order):
    # The one-step map (q, p) → (q', p') preserves the canonical 2-form: Dφᵀ Ω Dφ = Ω (the compositions of order
    # 4 and 6 too).
    integ = jl.Variational(order=order, newton_iters=10)
    from jaxlagrange._problem import make_problem

    prob = make_problem(double_pendulum)
    M = jl.mass_matrix(double_pendulum)

    def phi(y):
        q, p = y[:2], y[2:]
        v = jnp.linalg.solve(M(q, jnp.zeros(2), 0.0), p)  # L is quadratic in v with M(q) only
        (q1, _, p1), _ = integ.step(prob, (q, v, p), 0.0, 0.05)
        return jnp.concatenate([q1, p1])

    y0 = jnp.array([0.9, -0.3, 0.4, 0.2])
    D = jax.jacfwd(phi)(y0)
    Om = jnp.block([[jnp.zeros((2, 2)), jnp.eye(2)], [-jnp.eye(2), jnp.zeros((2, 2))]])
    np.testing.assert_allclose(D.T @ Om @ D, Om, atol=1e-11)


@pytest.mark.slow
def test_rk4_energy_drift_is_small_and_fourth_order():
    # RK4 is not symplectic, but its energy error at dt = 1e-3 over 10 s is tiny and scales as dt⁴.
    q0, v0 = jnp.array([1.2, -0.4]), jnp.array([0.0, 0.0])
    errs = []
    for dt in (2e-3, 1e-3):
        tr = jl.simulate(double_pendulum, q0, v0, dt=dt, steps=round(4 / dt), save_every=round(4 / dt) // 4)
        E = jax.vmap(jl.energy(double_pendulum), (0, 0, None))(tr.q, tr.qdot, 0.0)
        errs.append(float(jnp.max(jnp.abs(E - E[0]) / jnp.abs(E[0]))))
    assert errs[1] < 1e-9
    assert errs[0] / errs[1] > 12  # at least fourth order (2⁴ = 16)


@pytest.mark.parametrize("method,order", [("rk4", 4), ("variational", 2)])
def test_damped_oscillator_forces_converge_to_closed_form(method, order):
    # m ẍ = −k x − c ẋ (Q = −c q̇): x(t) = e^{−γt}(x₀ cos ω_d t + (γ x₀/ω_d) sin ω_d t), γ = c/2m.
    m, k, c, x0 = 1.0, 4.0, 0.6, 0.8
    L = lambda q, v, t: 0.5 * m * v @ v - 0.5 * k * q @ q  # noqa: E731
    Q = lambda q, v, t: -c * v  # noqa: E731
    gam = c / (2 * m)
    wd = np.sqrt(k / m - gam**2)
    T = 2.0
    exact = np.exp(-gam * T) * (x0 * np.cos(wd * T) + gam * x0 / wd * np.sin(wd * T))
    dts = [0.04, 0.02, 0.01]
    errs = []
    for dt in dts:
        n = round(T / dt)
        tr = jl.simulate(L, jnp.array([x0]), jnp.array([0.0]), dt=dt, steps=n, forces=Q, method=method, save_every=n)
        errs.append(abs(float(tr.q[-1, 0]) - exact))
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert abs(slope - order) < 0.3
    assert errs[-1] < (1e-7 if order == 4 else 1e-3)


def test_rk4_stages_in_a_loop_are_the_unrolled_stages():
    # RK4's four stages as one lax.scan body (the backend of a tree on the loops) evaluate the same sums in the same
    # order as the stages traced one by one: x⁺ = x + dt/6 (k₁ + 2k₂ + 2k₃ + k₄), equal to rounding. The step of a
    # driven pendulum (t enters q̈) on arrays and on the entry route's tuples of scalars, and a robot arm's step
    # (the UR5, whose backend takes the loop) against its stages unrolled.
    from jaxlagrange._integrators import rk4
    from jaxlagrange._problem import make_problem

    a = jl.accelerations(driven_pendulum)
    q, v, t, dt = jnp.array([0.4]), jnp.array([-1.3]), 0.7, 0.05
    for x in ((q, v), ((q[0],), (v[0],))):

        def acc(q, v, t):
            out = a(jnp.stack(q) if isinstance(q, tuple) else q, jnp.stack(v) if isinstance(v, tuple) else v, t)
            return tuple(out) if isinstance(q, tuple) else out

        looped = jax.jit(lambda q, v: rk4._looped(acc, q, v, t, dt))(*x)
        unrolled = jax.jit(lambda q, v: rk4._unrolled(acc, q, v, t, dt))(*x)
        np.testing.assert_allclose(np.ravel(looped), np.ravel(unrolled), rtol=1e-15, atol=1e-15)

    arm = jl.multibody.from_urdf(jl.multibody.bundled_urdf("ur5"))
    problem = make_problem(arm).routed(jnp.zeros(6), jnp.zeros(6), 0.0)
    assert problem.backend.stages_in_loop
    assert not make_problem(double_pendulum).routed(jnp.zeros(2), jnp.zeros(2), 0.0).backend.stages_in_loop
    q0, v0 = jnp.array([0.3, -0.6, 1.2, -0.4, 1.0, 0.0]), jnp.array([0.5, -1.0, 0.2, 0.8, -0.3, 1.1])
    step = jax.jit(lambda q, v: jl.RK4().step(problem, (q, v), 0.0, 1e-2)[0])
    unrolled = jax.jit(lambda q, v: rk4._unrolled(jl.accelerations(arm), q, v, 0.0, 1e-2))
    np.testing.assert_allclose(np.ravel(step(q0, v0)), np.ravel(unrolled(q0, v0)), rtol=1e-13, atol=1e-13)
