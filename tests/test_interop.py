"""jl.vector_field with diffrax: adaptive steps, events, gradients, constraints.

Oracles: SciPy's DOP853 on the hand-written double-pendulum equations, the exact pendulum period
T = 4 √(l/g) K(sin²(φ₀/2)), central finite differences, and the angle form of the Cartesian pendulum.
"""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
from jax.tree_util import Partial
from scipy.integrate import solve_ivp
from scipy.special import ellipk

import jaxlagrange as jl
from jaxlagrange import systems

G = 9.81


def double_pendulum_rhs(t, y, m1=1.0, m2=1.0, l1=1.0, l2=1.0, g=G):
    """The double pendulum's equations of motion written out by hand (angles from the downward vertical)."""
    th1, th2, w1, w2 = y
    d = th1 - th2
    den = 2 * m1 + m2 - m2 * np.cos(2 * d)
    a1 = (
        -g * (2 * m1 + m2) * np.sin(th1)
        - m2 * g * np.sin(th1 - 2 * th2)
        - 2 * np.sin(d) * m2 * (w2**2 * l2 + w1**2 * l1 * np.cos(d))
    ) / (l1 * den)
    a2 = (2 * np.sin(d) * (w1**2 * l1 * (m1 + m2) + g * (m1 + m2) * np.cos(th1) + w2**2 * l2 * m2 * np.cos(d))) / (
        l2 * den
    )
    return [w1, w2, a1, a2]


def solve(vf, y0, t1, *, rtol=1e-10, atol=1e-10, saveat=None, event=None, t0=0.0):
    return diffrax.diffeqsolve(
        diffrax.ODETerm(vf),
        diffrax.Tsit5(),
        t0,
        t1,
        1e-3,
        y0,
        saveat=saveat or diffrax.SaveAt(t1=True),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        event=event,
        max_steps=100_000,
    )


def test_tsit5_adaptive_matches_dop853():
    # chaotic double pendulum from (2, 2.5) rad for 2 s: Tsit5 + PID at rtol 1e-10 against DOP853 at 1e-13
    dp = systems.catalog()["double_pendulum"]()
    sol = solve(jl.vector_field(dp), (dp.q0, dp.qdot0), 2.0)
    ref = solve_ivp(double_pendulum_rhs, (0.0, 2.0), [2.0, 2.5, 0.0, 0.0], method="DOP853", rtol=1e-13, atol=1e-13)
    y = np.concatenate([sol.ys[0][-1], sol.ys[1][-1]])
    np.testing.assert_allclose(y, ref.y[:, -1], rtol=0, atol=1e-8)  # measured 1.2e-9


def test_event_finds_the_quarter_period():
    # released from rest at φ₀, the pendulum first passes the bottom at T/4, T = 4 √(l/g) K(k²), k = sin(φ₀/2)
    phi0, l = 2.0, 1.3
    pendulum = systems.catalog()["plane_pendulum"](l=l)
    event = diffrax.Event(lambda t, y, args, **kw: y[0][0], root_finder=optx.Newton(rtol=1e-13, atol=1e-13))
    sol = solve(jl.vector_field(pendulum), (jnp.array([phi0]), jnp.zeros(1)), 10.0, rtol=1e-12, atol=1e-12, event=event)
    quarter = np.sqrt(l / G) * ellipk(np.sin(phi0 / 2) ** 2)
    assert abs(float(sol.ts[-1]) - quarter) < 1e-11, (float(sol.ts[-1]), quarter)  # measured 1e-13
    np.testing.assert_allclose(sol.ys[0][-1], [0.0], atol=1e-9)


@pytest.mark.slow
def test_gradient_through_diffeqsolve_matches_finite_differences():
    # d φ(t₁)/d l through diffrax's checkpointed adjoint, with l a data leaf of a Partial Lagrangian
    def lagrangian(l, q, v, t):
        return 0.5 * l**2 * v[0] ** 2 + G * l * jnp.cos(q[0])

    def final_angle(l):
        vf = jl.vector_field(Partial(lagrangian, l))
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(vf), diffrax.Tsit5(), 0.0, 3.0, 1e-2, (jnp.array([1.2]), jnp.zeros(1))
        )
        return sol.ys[0][-1, 0]

    l, h = 1.1, 1e-5
    fd = (final_angle(l + h) - final_angle(l - h)) / (2 * h)
    np.testing.assert_allclose(jax.grad(final_angle)(l), fd, rtol=1e-8)
    # and vmap over initial angles
    vf = jax.vmap(lambda a: solve(jl.vector_field(Partial(lagrangian, l)), (a[None], jnp.zeros(1)), 1.0).ys[0][-1, 0])
    finals = vf(jnp.array([0.3, 1.2]))
    singles = [
        solve(jl.vector_field(Partial(lagrangian, l)), (jnp.array([a]), jnp.zeros(1)), 1.0).ys[0][-1, 0]
        for a in (0.3, 1.2)
    ]
    np.testing.assert_allclose(finals, singles, rtol=1e-12)


@pytest.mark.slow
def test_constrained_vector_field_and_projection():
    # the Cartesian pendulum (a System with its rod) against the angle form: x = l sin φ, y = −l cos φ; the
    # solution drifts off C = 0 slowly, and project() puts it back to rounding
    l, phi0 = 1.0, 1.0
    cart = systems.catalog()["plane_pendulum_cartesian"](l=l, phi0=phi0)
    angle = systems.catalog()["plane_pendulum"](l=l)
    ts = jnp.linspace(0.0, 5.0, 11)
    vf = jl.vector_field(cart)
    sol = solve(vf, (cart.q0, cart.qdot0), 5.0, rtol=1e-10, atol=1e-10, saveat=diffrax.SaveAt(ts=ts))
    ref = solve(jl.vector_field(angle), (jnp.array([phi0]), jnp.zeros(1)), 5.0, saveat=diffrax.SaveAt(ts=ts))
    phi = ref.ys[0][:, 0]
    np.testing.assert_allclose(sol.ys[0], jnp.stack([l * jnp.sin(phi), -l * jnp.cos(phi)], axis=1), atol=1e-7)
    q, v = vf.project(sol.ts, sol.ys)
    C = jax.vmap(cart.constraints)(q, ts)
    np.testing.assert_allclose(C, 0.0, atol=1e-14)
    np.testing.assert_allclose(jnp.sum(q * v, axis=1), 0.0, atol=1e-13)  # velocities tangent to the circle
    assert jax.tree_util.tree_leaves(cart.params)[0] in jax.tree_util.tree_leaves(vf)  # parameters are leaves
