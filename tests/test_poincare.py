"""``jl.poincare_section``: Hénon–Heiles crossings of ``x = 0`` against SciPy's event location.

The physics checked: the crossings lie on the section (to rounding, the dense output is solved to convergence),
on the energy surface ``E = ½(ẋ² + ẏ²) + V`` (to RK4's accuracy), and at the times and places of an independent
high-accuracy integration (DOP853 with event location, tight tolerances), converging at order 4.
"""

import functools

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import jaxlagrange as jl


def henon_heiles(q, v, t):
    x, y = q[0], q[1]
    return 0.5 * v @ v - 0.5 * (x * x + y * y) - x * x * y + y**3 / 3


def V(x, y):
    return 0.5 * (x * x + y * y) + x * x * y - y**3 / 3


def x_section(q, v, t):
    return q[0]


E, T = 1 / 12, 40.0
Y0 = np.array([0.1, -0.15, 0.2, 0.05])
Q0 = np.stack([np.zeros_like(Y0), Y0], -1)
V0 = np.stack([np.sqrt(2 * (E - V(0.0, Y0))), np.zeros_like(Y0)], -1)


@functools.cache
def _scipy_crossings(i):
    def rhs(t, y):
        return [y[2], y[3], -y[0] - 2 * y[0] * y[1], -y[1] - y[0] ** 2 + y[1] ** 2]

    def event(t, y):
        return y[0]

    event.direction = 1
    sol = solve_ivp(rhs, (0, T), np.concatenate([Q0[i], V0[i]]), method="DOP853", rtol=1e-13, atol=1e-13,
                    events=event)
    te, ye = sol.t_events[0], sol.y_events[0]
    keep = te > 1e-9  # the start lies on the section; the section's crossings are those after it
    return te[keep], ye[keep]


@pytest.mark.slow
def test_henon_heiles_section_on_the_surface_and_at_scipys_events():
    errs = []
    for dt in (0.02, 0.01):
        ps = jl.poincare_section(henon_heiles, Q0, V0, dt=dt, steps=int(round(T / dt)), section=x_section,
                                 max_crossings=12)
        assert ps.t.shape == (4, 12) and ps.q.shape == ps.qdot.shape == (4, 12, 2) and ps.count.shape == (4,)
        assert not ps.overflow.any() and ps.ok.all()
        err = 0.0
        for i in range(4):
            c = int(ps.count[i])
            q, v, t = np.asarray(ps.q[i, :c]), np.asarray(ps.qdot[i, :c]), np.asarray(ps.t[i, :c])
            assert np.max(np.abs(q[:, 0])) < 1e-15  # on x = 0 to rounding
            assert np.all(v[:, 0] > 0)  # crossed in the asked direction
            energy = 0.5 * np.sum(v**2, -1) + V(q[:, 0], q[:, 1])
            assert np.max(np.abs(energy - E)) < (2e-9 if dt == 0.02 else 2e-10)
            te, ye = _scipy_crossings(i)
            assert c == len(te)
            err = max(err, np.max(np.abs(t - te)), np.max(np.abs(q[:, 1] - ye[:, 1])), np.max(np.abs(v - ye[:, 2:])))
            assert np.all(np.isnan(np.asarray(ps.t[i, c:]))) and np.all(np.isnan(np.asarray(ps.q[i, c:])))
        errs.append(err)
    assert errs[1] < 3e-8, errs
    assert np.log2(errs[0] / errs[1]) > 3.5, errs  # located to the integrator's order


@pytest.mark.slow
def test_overflow_directions_and_errors():
    kw = dict(dt=0.02, steps=2000, section=x_section)
    few = jl.poincare_section(henon_heiles, Q0[:2], V0[:2], max_crossings=3, **kw)
    full = jl.poincare_section(henon_heiles, Q0[:2], V0[:2], max_crossings=12, **kw)
    assert few.overflow.all() and not full.overflow.any()
    np.testing.assert_array_equal(few.count, full.count)  # the number found, beyond the slots
    np.testing.assert_array_equal(few.t, full.t[:, :3])
    # the crossings back through x = 0 (ẋ < 0) alternate with the forward ones; both directions are their union
    back = jl.poincare_section(henon_heiles, Q0[:2], V0[:2], max_crossings=12, direction=-1, **kw)
    both = jl.poincare_section(henon_heiles, Q0[:2], V0[:2], max_crossings=24, direction=0, **kw)
    assert np.all(np.asarray(back.qdot[0, : int(back.count[0]), 0]) < 0)
    np.testing.assert_array_equal(both.count, full.count + back.count)
    merged = np.sort(np.concatenate([full.t[0, : int(full.count[0])], back.t[0, : int(back.count[0])]]))
    np.testing.assert_allclose(both.t[0, : int(both.count[0])], merged, rtol=1e-14)
    with pytest.raises(ValueError, match="direction"):
        jl.poincare_section(henon_heiles, Q0, V0, max_crossings=3, direction=2, **kw)
    with pytest.raises(ValueError, match="max_crossings"):
        jl.poincare_section(henon_heiles, Q0, V0, max_crossings=0, **kw)
    with pytest.raises(ValueError, match="scalar"):
        jl.poincare_section(henon_heiles, Q0, V0, max_crossings=3, dt=0.02, steps=10, section=lambda q, v, t: q)


# The driven damped pendulum θ̈ = −ω₀² sin θ − γ θ̇ + A cos(ω t), drive period 2π/ω = 2 = 200 steps of 0.01
OMEGA = np.pi


def driven(q, v, t):
    return 0.5 * v @ v + 1.5**2 * jnp.cos(q[0])


DRIVEN = jl.System(driven, forces=lambda q, v, t: jnp.array([-0.2 * v[0] + 1.2 * jnp.cos(OMEGA * t)]))


def strobe(q, v, t):
    return jnp.sin(OMEGA * t / 2)


@pytest.mark.parametrize("batch", [(), (3,)])
def test_stroboscopic_section_in_t_equals_the_saved_states(batch):
    # a section in t alone crosses at t = 2k (the drive's period) whatever the state: the crossings are the states
    # that simulate saves at those grid times (the bug: a section using t crashed, the step's start time came
    # out of the vmapped step with the batch axis)
    q0 = jnp.broadcast_to(jnp.array([0.3]), (*batch, 1)) * (1 + jnp.arange(int(np.prod(batch))).reshape(*batch, 1))
    v0 = jnp.zeros_like(q0)
    ps = jl.poincare_section(DRIVEN, q0, v0, dt=0.01, steps=1000, section=strobe, direction=0, max_crossings=6)
    tr = jl.simulate(DRIVEN, q0, v0, dt=0.01, steps=1000, save_from=2.0, save_every=200)
    assert ps.ok.all() and np.all(np.asarray(ps.count) >= 4)
    np.testing.assert_allclose(ps.t[..., :4], tr.t[:4] * np.ones((*batch, 1)), rtol=0, atol=1e-10)
    np.testing.assert_allclose(ps.q[..., :4, :], tr.q[..., :4, :], rtol=0, atol=1e-10)
    np.testing.assert_allclose(ps.qdot[..., :4, :], tr.qdot[..., :4, :], rtol=0, atol=1e-10)


@pytest.mark.slow
def test_size_and_argument_refusals():
    kw = dict(dt=0.02, steps=10, section=x_section)
    # the result's size is refused up front, as simulate's (the bug: 3 × 8 GB were allocated and died)
    with pytest.raises(ValueError, match="max_crossings"):
        jl.poincare_section(henon_heiles, Q0, V0, max_crossings=10**9, **kw)
    # a NumPy integer and a concrete array direction are accepted
    a = jl.poincare_section(henon_heiles, Q0, V0, max_crossings=np.int64(2), direction=jnp.array(1), **kw)
    assert a.t.shape == (4, 2)
    for bad in (lambda q, v, t: q[0] > 0, lambda q, v, t: jnp.int32(1), lambda q, v, t: q[0] + 1j):
        with pytest.raises(ValueError, match="real floating scalar"):
            jl.poincare_section(henon_heiles, Q0, V0, max_crossings=2, dt=0.02, steps=10, section=bad)
    # a singular mass matrix at the initial state is refused before the run
    with pytest.raises(ValueError, match="mass matrix"):
        jl.poincare_section(lambda q, v, t: 0.5 * v[0] ** 2, jnp.zeros(2), jnp.zeros(2), max_crossings=2, **kw)
