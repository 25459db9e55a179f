"""``jl.simulate`` as the contract states it: shapes, batches, dtype, no recompilation, transformations, errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl
from jaxlagrange._simulate import _run


def pendulum(p, q, v, t):
    # plane pendulum by angle, parameters as data
    return 0.5 * p["m"] * p["l"] ** 2 * v[0] ** 2 + p["m"] * p["g"] * p["l"] * jnp.cos(q[0])


def L_dp(q, v, t):
    return (
        1.0 * v[0] ** 2
        + 0.5 * v[1] ** 2
        + jnp.cos(q[0] - q[1]) * v[0] * v[1]
        + 2 * 9.81 * jnp.cos(q[0])
        + 9.81 * jnp.cos(q[1])
    )


P = {"m": 1.0, "l": 1.0, "g": 9.81}


def test_shapes_and_initial_state_at_index_0():
    tr = jl.simulate(L_dp, jnp.array([1.0, 0.5]), jnp.zeros(2), dt=0.01, steps=20, save_every=5)
    assert tr.t.shape == (5,) and tr.q.shape == (5, 2) and tr.qdot.shape == (5, 2) and tr.multipliers is None
    np.testing.assert_allclose(tr.t, 0.01 * np.arange(0, 21, 5))
    np.testing.assert_array_equal(tr.q[0], [1.0, 0.5])


@pytest.mark.slow
def test_save_every_picks_every_kth_state():
    # The saved states are exactly the states of the unsubsampled run at multiples of save_every.
    q0, v0 = jnp.array([1.0, 0.5]), jnp.array([0.1, -0.2])
    for method in ("rk4", "variational"):
        full = jl.simulate(L_dp, q0, v0, dt=0.01, steps=30, method=method)
        sub = jl.simulate(L_dp, q0, v0, dt=0.01, steps=30, method=method, save_every=10)
        np.testing.assert_allclose(sub.q, full.q[::10], rtol=0, atol=1e-14)
        np.testing.assert_allclose(sub.qdot, full.qdot[::10], rtol=0, atol=1e-14)


@pytest.mark.slow
def test_batch_over_two_leading_axes_equals_loop():
    # Independent initial conditions in a (2, 3) batch give the same trajectories as one-by-one runs.
    rng = np.random.default_rng(1)
    q0, v0 = rng.normal(size=(2, 3, 2)), rng.normal(size=(2, 3, 2))
    tr = jl.simulate(L_dp, q0, v0, dt=0.01, steps=10, t0=0.3)
    assert tr.q.shape == (2, 3, 11, 2)
    for i in range(2):
        for j in range(3):
            one = jl.simulate(L_dp, q0[i, j], v0[i, j], dt=0.01, steps=10, t0=0.3)
            np.testing.assert_allclose(tr.q[i, j], one.q, rtol=0, atol=1e-13)
            np.testing.assert_allclose(tr.qdot[i, j], one.qdot, rtol=0, atol=1e-13)


@pytest.mark.parametrize("method", ["rk4", "variational"])
@pytest.mark.slow
def test_float32_in_float32_out(method):
    # dtype follows q0/qdot0, even with x64 enabled: float32 stays float32, float64 stays float64.
    L = jax.tree_util.Partial(pendulum, P)
    tr = jl.simulate(L, jnp.array([0.5], jnp.float32), jnp.array([0.0], jnp.float32), dt=0.01, steps=10, method=method)
    assert tr.q.dtype == tr.qdot.dtype == tr.t.dtype == jnp.float32
    tr64 = jl.simulate(L, jnp.array([0.5]), jnp.array([0.0]), dt=0.01, steps=10, method=method)
    assert tr64.q.dtype == jnp.float64
    np.testing.assert_allclose(tr.q, tr64.q, rtol=1e-5, atol=1e-6)


def test_new_parameter_values_do_not_recompile():
    # A Partial's arguments are data: changing g or l reuses the compiled simulation (count compilations).
    q0, v0 = jnp.array([0.5]), jnp.array([0.0])
    jl.simulate(jax.tree_util.Partial(pendulum, P), q0, v0, dt=0.01, steps=7)
    before = _run._cache_size()
    outs = []
    for g in (9.0, 3.7, 24.8):
        outs.append(jl.simulate(jax.tree_util.Partial(pendulum, {**P, "g": g}), q0, v0, dt=0.01, steps=7).q[-1, 0])
    assert _run._cache_size() == before
    # and the parameter really changed the physics: stronger gravity swings further from the start in the same time
    assert outs[2] < outs[0] < outs[1]


def test_small_angle_pendulum_matches_closed_form():
    # φ(t) = φ₀ cos(√(g/l) t) for small φ₀ (harmonic limit of the plane pendulum).
    phi0 = 1e-4
    tr = jl.simulate(
        jax.tree_util.Partial(pendulum, P), jnp.array([phi0]), jnp.array([0.0]), dt=1e-3, steps=2000, save_every=100
    )
    np.testing.assert_allclose(tr.q[:, 0], phi0 * np.cos(np.sqrt(9.81) * np.asarray(tr.t)), atol=1e-10)


@pytest.mark.slow
def test_works_under_jit_vmap_and_grad():
    # simulate composes with jit, vmap and grad; grad matches a central finite difference.
    def final(g, q0):
        L = jax.tree_util.Partial(pendulum, {**P, "g": g})
        return jl.simulate(L, q0, jnp.zeros(1), dt=0.01, steps=50, save_every=50).q[-1, 0]

    q0 = jnp.array([0.4])
    np.testing.assert_allclose(jax.jit(final)(9.81, q0), final(9.81, q0), rtol=1e-14)
    vm = jax.vmap(final, in_axes=(0, None))(jnp.array([9.0, 9.81]), q0)
    np.testing.assert_allclose(vm, [final(9.0, q0), final(9.81, q0)], rtol=1e-13)
    g = jax.grad(final)(9.81, q0)
    h = 1e-5
    fd = (final(9.81 + h, q0) - final(9.81 - h, q0)) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-6)


def test_time_dependent_lagrangian_uses_t0():
    # Starting a driven system at t0 equals continuing a run that started earlier (explicit t enters correctly).
    L = lambda q, v, t: 0.5 * v[0] ** 2 - 0.5 * q[0] ** 2 + q[0] * jnp.sin(3 * t)  # noqa: E731
    a = jl.simulate(L, jnp.array([0.2]), jnp.array([0.0]), dt=0.01, steps=20)
    b = jl.simulate(L, a.q[10], a.qdot[10], dt=0.01, steps=10, t0=a.t[10])
    np.testing.assert_allclose(b.q, a.q[10:], atol=1e-14)
    np.testing.assert_allclose(b.t, a.t[10:], atol=1e-14)


# --- bad input: each gets a ValueError that names the problem -------------------------------------------------


def _sim(**kw):
    args = dict(L=L_dp, q0=jnp.array([1.0, 0.5]), qdot0=jnp.zeros(2), dt=0.01, steps=10)
    args.update(kw)
    L, q0, v0 = args.pop("L"), args.pop("q0"), args.pop("qdot0")
    return jl.simulate(L, q0, v0, **args)


@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(dt=0.0), "dt must be a positive, finite"),
        (dict(dt=-0.1), "dt must be a positive, finite"),
        (dict(dt=float("nan")), "dt must be a positive, finite"),
        (dict(dt=float("inf")), "dt must be a positive, finite"),
        (dict(steps=0), "steps must be an integer >= 1"),
        (dict(steps=2.5), "steps must be an integer >= 1"),
        (dict(save_every=3), "save_every must be a positive integer that divides steps=10"),
        (dict(method="euler"), "unknown method 'euler'"),
        (dict(qdot0=jnp.zeros(3)), "q0 and qdot0 must have the same shape"),
        (dict(q0=jnp.array([jnp.nan, 0.0])), "q0 contains non-finite"),
        (dict(qdot0=jnp.array([0.0, jnp.inf])), "qdot0 contains non-finite"),
        (dict(L=lambda q, v, t: 0.5 * v**2), "must return a scalar"),
        (dict(L=lambda q, v, t: 0.5 * v[0] ** 2 - q[1] ** 2), "singular"),
        (dict(L=lambda q, v, t: 0.5 * v[0] ** 2 - 0.5 * v[1] ** 2), "indefinite"),
        (dict(forces=lambda q, v, t: jnp.zeros(3)), r"forces Q\(q, qdot, t\) must return shape \(2,\)"),
    ],
)
def test_bad_input_raises_named_valueerror(kw, match):
    with pytest.raises(ValueError, match=match):
        _sim(**kw)


def test_singular_mass_matrix_in_batch_names_the_element():
    # a mass term that vanishes at q[0] = 0 is singular only for that batch element
    L = lambda q, v, t: 0.5 * (q[0] ** 2) * v[0] ** 2  # noqa: E731
    with pytest.raises(ValueError, match="batch element 1"):
        jl.simulate(L, jnp.array([[1.0], [0.0], [2.0]]), jnp.ones((3, 1)), dt=0.01, steps=2)


def test_checks_skip_tracers():
    # value checks never run on tracers, so jit around simulate with traced q0 and dt works
    f = jax.jit(lambda q0, dt: _sim(q0=q0, dt=dt).q[-1])
    np.testing.assert_allclose(f(jnp.array([1.0, 0.5]), 0.01), _sim().q[-1], rtol=1e-14)
