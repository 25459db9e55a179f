"""Higher-order variational integrators (``jl.Variational(order=4 | 6)``): symmetric compositions of the midpoint
step. Measured orders against a SciPy DOP853 reference, constrained runs included (each substep is a RATTLE-type
step), energy bounded over 10⁵ steps, and (in test_integrators) the one-step map symplectic to rounding."""

import functools

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import jaxlagrange as jl
from jaxlagrange._integrators.variational import composition

pytestmark = pytest.mark.timeout(300)

double_pendulum = functools.partial(helpers.double_pendulum, m2=1.5, l2=0.8)


def _reference(L, q0, v0, T):
    acc = jax.jit(jl.accelerations(L))

    def rhs(t, y):
        n = len(y) // 2
        return np.concatenate([y[n:], np.asarray(acc(jnp.array(y[:n]), jnp.array(y[n:]), t))])

    return solve_ivp(rhs, (0.0, T), np.concatenate([q0, v0]), method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]


def test_composition_fractions():
    # Yoshida's triple jump: Σγ = 1, and Σγ³ = 0 (order 4), Σγ⁵ = 0 as well (order 6) kill the odd error terms
    for order, k in ((2, 1), (4, 3), (6, 9)):
        g = np.array(composition(order))
        assert g.size == k
        np.testing.assert_allclose(g.sum(), 1.0, rtol=1e-14)
        for p in range(3, order, 2):
            np.testing.assert_allclose((g**p).sum(), 0.0, atol=1e-13)


@pytest.mark.parametrize("order, dts, tol", [(4, [0.02, 0.01, 0.005, 0.0025], 0.35), (6, [0.02, 0.01, 0.005], 0.5)])
@pytest.mark.slow
def test_measured_order(order, dts, tol):
    q0, v0 = np.array([1.0, -0.5]), np.array([0.0, 0.3])
    T = 1.0
    ref = _reference(double_pendulum, q0, v0, T)
    errs = []
    for dt in dts:
        n = round(T / dt)
        tr = jl.simulate(
            double_pendulum,
            jnp.array(q0),
            jnp.array(v0),
            dt=dt,
            steps=n,
            save_every=n,
            method=jl.Variational(order=order, newton_iters=8),
        )
        errs.append(np.max(np.abs(np.concatenate([tr.q[-1], tr.qdot[-1]]) - ref)))
        assert bool(tr.ok)  # the backward substep (γ < 0) converges like the others and is not flagged
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    print(f"Variational(order={order}): errors {errs}, fitted order {slope:.3f}")
    assert abs(slope - order) < tol


@pytest.mark.slow
def test_constrained_order_4():
    # the plane pendulum held by a rod in Cartesian coordinates, against the same pendulum by angle (DOP853):
    # every substep lands on the rod, and the composition still has order 4
    g, l, th0 = 9.81, 1.0, 1.0
    L = lambda q, v, t: 0.5 * v @ v - g * q[1]
    C = lambda q, t: jnp.array([q @ q - l**2])
    sol = solve_ivp(
        lambda t, y: [y[1], -g / l * np.sin(y[0])], (0, 1.0), [th0, 0.0], method="DOP853", rtol=1e-13, atol=1e-13
    )
    ref = l * np.array([np.sin(sol.y[0, -1]), -np.cos(sol.y[0, -1])])
    errs, dts = [], [0.1, 0.05, 0.025]
    for dt in dts:
        n = round(1.0 / dt)
        tr = jl.simulate(
            L,
            jnp.array([np.sin(th0), -np.cos(th0)]),
            jnp.zeros(2),
            dt=dt,
            steps=n,
            constraints=C,
            method=jl.Variational(order=4, newton_iters=8),
        )
        assert np.max(np.abs(np.sum(np.asarray(tr.q) ** 2, axis=-1) - 1.0)) < 1e-12  # on the rod at every save
        errs.append(np.max(np.abs(np.asarray(tr.q[-1]) - ref)))
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    print(f"constrained Variational(order=4): errors {errs}, fitted order {slope:.3f}")
    assert abs(slope - 4) < 0.35


@pytest.mark.parametrize("order", [4, 6])
@pytest.mark.slow
def test_energy_bounded_over_1e5_steps(order):
    # the plane pendulum by angle at 10⁵ steps: a symplectic map keeps the energy error bounded, no drift
    L = lambda q, v, t: 0.5 * v @ v + jnp.cos(q[0])
    tr = jl.simulate(
        L,
        jnp.array([2.0]),
        jnp.array([0.0]),
        dt=0.05,
        steps=100_000,
        save_every=100,
        method=jl.Variational(order=order),
    )
    E = np.asarray(jax.vmap(jl.energy(L), (0, 0, None))(tr.q, tr.qdot, 0.0))
    rel = np.abs((E - E[0]) / E[0])
    first, second = rel[: len(rel) // 2].max(), rel[len(rel) // 2 :].max()
    print(f"order {order}: max |ΔE/E| {rel.max():.3e} (halves {first:.3e}, {second:.3e})")
    assert rel.max() < (1e-5 if order == 4 else 1e-6)
    assert second < 1.5 * first + 1e-13


def test_bad_order_is_refused():
    with pytest.raises(ValueError, match="2, 4 or 6"):
        jl.Variational(order=3)
