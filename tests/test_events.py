"""``simulate(events=...)``: impacts against closed forms.

The physics checked: a ball dropped from height ``z0`` under gravity ``g`` onto a floor with restitution ``e``
hits at ``t₁ = (v₀ + √(v₀² + 2 g z₀))/g`` with speed ``v₁ = √(v₀² + 2 g z₀)``, then at
``t_k = t₁ + (2 v₁/g)(e + e² + … + e^{k−1})`` with speed ``e^{k−1} v₁`` before and ``e^k v₁`` after. RK4 is exact
for constant acceleration (its step is the Taylor polynomial of degree 4, and the motion is quadratic in ``t``),
so the discrete map is the exact one and the event times, speeds and their derivatives are the closed forms to
rounding. Newton's restitution law along a guard in the metric of a non-diagonal mass matrix is checked against
the impulse formula and ``n·q̇⁺ = −e n·q̇⁻``.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl

G = 9.81


def ball(q, v, t):
    return 0.5 * v @ v - G * q[0]


def floor(q, v, t):
    return q[0]


def closed_form(z0, v0, e, K):
    """(t_k, speed before, speed after) of the first K impacts."""
    v1 = np.sqrt(v0**2 + 2 * G * z0)
    t1 = (v0 + v1) / G
    k = np.arange(K)
    t = t1 + (2 * v1 / G) * np.array([np.sum(e ** np.arange(1, j + 1)) for j in k])
    return t, v1 * e**k, v1 * e ** (k + 1)


def drop(e, z0, v0=0.0, K=6, steps=300):
    ev = jl.Event(floor, restitution=e)
    q0, v0 = jnp.asarray(z0)[..., None], jnp.broadcast_to(jnp.asarray(v0), jnp.shape(z0))[..., None]
    return jl.simulate(ball, q0, v0, dt=0.01, steps=steps, events=[ev], max_events=K)


@pytest.mark.slow
def test_bouncing_ball_batch_each_at_its_own_closed_form():
    # twenty balls, twenty heights and launch speeds: every trajectory has its own impact times; more than the
    # two passes of 8 cover, so the search runs on the firing ones only (gathered, then scattered back)
    z0 = np.concatenate([[1.0, 0.3, 2.0], np.linspace(0.5, 1.5, 17)])
    v0 = np.concatenate([[0.0, 1.5, -0.7], np.linspace(-1.0, 1.0, 17)])
    e = 0.8
    tr = drop(e, z0, v0, steps=200)
    assert tr.events.t.shape == (20, 6) and tr.events.q.shape == (20, 6, 1) and tr.events.count.shape == (20,)
    for i in range(20):
        t, before, after = closed_form(z0[i], v0[i], e, 6)
        c = int(tr.events.count[i])
        assert c == np.sum(t < 2.0) and c >= 2
        np.testing.assert_allclose(tr.events.t[i, :c], t[:c], rtol=0, atol=1e-9)
        np.testing.assert_allclose(-tr.events.qdot_before[i, :c, 0], before[:c], rtol=0, atol=1e-9)
        np.testing.assert_allclose(tr.events.qdot[i, :c, 0], after[:c], rtol=0, atol=1e-9)
        assert np.max(np.abs(tr.events.q[i, :c, 0])) < 1e-12  # on the floor
        assert np.all(np.isnan(tr.events.t[i, c:])) and np.all(tr.events.which[i, c:] == -1)
        assert np.all(tr.events.which[i, :c] == 0)
    assert tr.ok.all() and not tr.events.stopped.any()
    # between impacts the saved states are free flight: z(t) from the last impact before t
    i, s = 0, 100  # t = 1.0, after the first impact at 0.4515 and before the second at 1.174
    t1, v1 = closed_form(z0[0], v0[0], e, 2)[0][0], closed_form(z0[0], v0[0], e, 1)[2][0]
    dt1 = tr.t[s] - t1
    np.testing.assert_allclose(tr.q[i, s, 0], v1 * dt1 - 0.5 * G * dt1**2, atol=1e-11)


def test_more_firing_in_one_step_than_the_passes_take():
    # eighteen of twenty balls dropped alike hit the floor in the same step: two passes of 8 take sixteen, the
    # dense pass the other two; each is at its closed form
    z0 = np.concatenate([np.full(18, 1.0), [0.3, 2.0]])
    v0 = np.zeros(20)
    tr = drop(0.8, z0, v0, K=3, steps=150)
    for i in range(20):
        t, before, after = closed_form(z0[i], v0[i], 0.8, 8)
        c = int(tr.events.count[i])  # every impact counted, the first three recorded
        assert c == np.sum(t < 1.5) and c >= 1 and bool(tr.events.overflow[i]) == (c > 3)
        k = min(c, 3)
        np.testing.assert_allclose(tr.events.t[i, :k], t[:k], rtol=0, atol=1e-9)
        np.testing.assert_allclose(tr.events.qdot[i, :k, 0], after[:k], rtol=0, atol=1e-9)
    np.testing.assert_allclose(tr.q[:18], np.broadcast_to(tr.q[0], tr.q[:18].shape), rtol=0, atol=1e-12)


@pytest.mark.slow  # forward and reverse mode through the events: 40–50 s of compilation at a load of 6
def test_event_time_derivatives_are_the_closed_forms():
    # d t_k/d e = (2 v₁/g) Σ_{j<k} j e^{j−1};  d t₁/d z₀ = 1/√(2 g z₀) (v₀ = 0), through the implicit-function
    # step; the speed after the third impact e³ v₁ has d/de = 3 e² v₁ (the state's derivative after events, too)
    e, z0 = 0.8, 1.0
    v1 = np.sqrt(2 * G * z0)

    def f(e, z0):
        ev = drop(e, z0).events
        return jnp.stack([ev.t[0], ev.t[1], ev.t[2], ev.qdot[2, 0]])

    dt_de = [2 * v1 / G * sum(j * e ** (j - 1) for j in range(1, k)) for k in (1, 2, 3)]
    J = np.asarray(jax.jacfwd(f, argnums=(0, 1))(e, z0))  # forward mode
    np.testing.assert_allclose(J[0, :3], dt_de[:3] if dt_de[0] else [0.0, *dt_de[1:]], rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(J[0, 3], 3 * e**2 * v1, rtol=1e-8)
    np.testing.assert_allclose(J[1, 0], 1 / v1, rtol=1e-8)
    # reverse mode, the same numbers
    g = jax.grad(lambda e, z0: f(e, z0) @ jnp.array([0.0, 0.0, 1.0, 1.0]), argnums=(0, 1))(e, z0)
    np.testing.assert_allclose(g[0], dt_de[2] + 3 * e**2 * v1, rtol=1e-8)
    np.testing.assert_allclose(g[1], J[1, 2] + J[1, 3], rtol=1e-8)


@pytest.mark.slow
def test_restitution_is_the_impulse_along_the_guard_in_the_metric_of_M():
    # a particle in the plane with a constant non-diagonal mass matrix, hitting the tilted wall n·q = 1
    M = jnp.array([[2.0, 0.6], [0.6, 1.0]])
    n = jnp.array([0.8, 0.6])

    def L(q, v, t):
        return 0.5 * v @ M @ v

    e = 0.6
    wall = jl.Event(lambda q, v, t: 1.0 - n @ q, restitution=e)
    tr = jl.simulate(L, jnp.zeros(2), jnp.array([1.0, 0.5]), dt=0.05, steps=40, events=[wall], max_events=2)
    assert int(tr.events.count) == 1
    vm, vp = np.asarray(tr.events.qdot_before[0]), np.asarray(tr.events.qdot[0])
    Minv_n = np.linalg.solve(np.asarray(M), -np.asarray(n))  # ∂guard/∂q = −n
    nn = -np.asarray(n)
    expected = vm - (1 + e) * (nn @ vm) / (nn @ Minv_n) * Minv_n
    np.testing.assert_allclose(vp, expected, rtol=0, atol=1e-14)
    np.testing.assert_allclose(n @ vp, -e * (n @ vm), atol=1e-14)
    np.testing.assert_allclose(n @ tr.events.q[0], 1.0, atol=1e-14)
    # e = 1 keeps the kinetic energy (the only energy here) to rounding across the impact
    tr1 = jl.simulate(L, jnp.zeros(2), jnp.array([1.0, 0.5]), dt=0.05, steps=40,
                      events=[jl.Event(wall.guard, restitution=1.0)], max_events=2)
    E = jax.vmap(lambda v: 0.5 * v @ M @ v)(tr1.qdot)
    np.testing.assert_allclose(E, E[0], rtol=1e-14)


@pytest.mark.slow
def test_terminal_event_stops_and_holds_the_post_reset_state():
    ev = jl.Event(floor, reset=lambda q, v, t: (q + 5.0, -v), terminal=True)
    tr = jl.simulate(ball, jnp.array([1.0]), jnp.array([0.0]), dt=0.01, steps=100, events=[ev])
    t1 = np.sqrt(2 / G)
    assert bool(tr.events.stopped) and int(tr.events.count) == 1
    np.testing.assert_allclose(tr.events.t[0], t1, atol=1e-12)
    after = np.asarray(tr.t) > t1
    np.testing.assert_allclose(tr.q[after, 0], 5.0, atol=1e-12)  # held where the reset put it
    np.testing.assert_allclose(tr.qdot[after, 0], np.sqrt(2 * G), atol=1e-10)


@pytest.mark.slow
def test_overflow_and_zeno_are_flagged():
    # e = 0.5: the impacts pile up at t∞ = t₁ + (2 v₁/g) e/(1 − e) ≈ 1.35 s, within the 2 s run
    tr = drop(0.5, 1.0, K=4, steps=200)
    assert bool(tr.events.overflow) and int(tr.events.count) > 4 and bool(tr.events.zeno)
    t, _, _ = closed_form(1.0, 0.0, 0.5, 4)
    np.testing.assert_allclose(tr.events.t, t, atol=1e-9)  # the first K kept


@pytest.mark.slow
def test_two_guards_fire_in_time_order():
    # a ball between a floor z = 0 and a ceiling z = 1.2, launched upwards: ceiling first, then the floor
    ceiling = jl.Event(lambda q, v, t: 1.2 - q[0], restitution=1.0)
    tr = jl.simulate(ball, jnp.array([1.0]), jnp.array([3.0]), dt=0.01, steps=100,
                     events=[jl.Event(floor, restitution=1.0), ceiling], max_events=3)
    # up to the ceiling: 1 + 3t − g t²/2 = 1.2; down from it at the same speed to the floor
    tc = (3 - np.sqrt(9 - 2 * G * 0.2)) / G
    vc = np.sqrt(9 - 2 * G * 0.2)
    tf = tc + (-vc + np.sqrt(vc**2 + 2 * G * 1.2)) / G
    np.testing.assert_array_equal(tr.events.which[:2], [1, 0])
    np.testing.assert_allclose(tr.events.t[:2], [tc, tf], atol=1e-12)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(), "exactly one"),
        (dict(reset=lambda q, v, t: (q, -v), restitution=0.5), "exactly one"),
        (dict(restitution=1.5), "restitution"),
        (dict(restitution=0.5, direction=2), "direction"),
    ],
)
def test_bad_events_are_refused_naming_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        jl.Event(floor, **kwargs)


def test_bad_guards_resets_and_options_are_refused_before_the_run():
    kw = dict(dt=0.01, steps=10)
    q0, v0 = jnp.array([1.0]), jnp.array([0.0])
    with pytest.raises(ValueError, match=r"events\[0\].guard.*scalar"):
        jl.simulate(ball, q0, v0, events=[jl.Event(lambda q, v, t: q, restitution=1.0)], **kw)
    with pytest.raises(ValueError, match=r"events\[0\].guard.*failed"):
        jl.simulate(ball, q0, v0, events=[jl.Event(lambda q, v: q[0], restitution=1.0)], **kw)
    with pytest.raises(ValueError, match=r"events\[0\].reset"):
        jl.simulate(ball, q0, v0, events=[jl.Event(floor, reset=lambda q, v, t: -v)], **kw)
    with pytest.raises(ValueError, match="variational"):
        jl.simulate(ball, q0, v0, method="variational", events=[jl.Event(floor, restitution=1.0)], **kw)
    with pytest.raises(ValueError, match="max_events"):
        jl.simulate(ball, q0, v0, events=[jl.Event(floor, restitution=1.0)], max_events=0, **kw)
    with pytest.raises(TypeError, match="events"):
        jl.simulate(ball, q0, v0, events=[floor], **kw)


@pytest.mark.slow
def test_fit_through_impacts_is_the_single_shooting_estimate():
    # jl.fit of a System with events integrates them (windows of 8 saves with continuity, the start state free):
    # its estimate equals single shooting's Gauss–Newton on the same heights in (e, z₀, ż₀), whose Jacobian is
    # forward mode through the impact times; the standard errors agree (σ̂² σ² (JᵀJ)⁻¹, σ̂² = RSS/ν), and e
    # is within 3σ of the truth
    from jaxlagrange import systems

    every, steps, sigma = 5, 200, 0.005
    truth = systems.bouncing_ball(e=0.75)
    exact = jl.simulate(truth, truth.q0, truth.qdot0, dt=0.01, steps=steps, save_every=every)
    z = np.asarray(exact.q[:, 0]) + sigma * np.random.default_rng(0).normal(size=exact.t.shape)
    obs = jl.Trajectory(exact.t, jnp.asarray(z)[:, None], None)
    res = jl.fit(lambda e: systems.bouncing_ball(e=e), jnp.array(0.6), obs, dt=0.01, weights=(1 / sigma**2, 0.0),
                 window=8)  # fmt: skip

    def heights(p):  # p = (e, z₀, ż₀)
        ball = systems.bouncing_ball(e=p[0])
        return jl.simulate(ball, p[1:2], p[2:3], dt=0.01, steps=steps, save_every=every).q[:, 0]

    residual = jax.jit(lambda p: heights(p) - z)
    jac = jax.jit(jax.jacfwd(residual))
    p = jnp.array([0.6, z[0], 0.0])
    for _ in range(10):
        r, J = np.asarray(residual(p)), np.asarray(jac(p))
        p = p - np.linalg.lstsq(J, r, rcond=None)[0]
    r, J = np.asarray(residual(p)), np.asarray(jac(p))
    s2 = (r @ r / sigma**2) / (r.size - 3)  # σ̂² = RSS/ν in the weighted residuals, ν = N − 3 unknowns
    se = sigma * np.sqrt(s2 * np.linalg.inv(J.T @ J)[0, 0])
    assert res.converged
    np.testing.assert_allclose(float(res.params), float(p[0]), rtol=1e-6)
    np.testing.assert_allclose(res.residual_variance, s2, rtol=1e-3)
    np.testing.assert_allclose(float(res.stderr), se, rtol=1e-3)
    assert abs(float(p[0]) - 0.75) < 3 * se


@pytest.mark.slow
def test_sweep_with_events_each_value_at_its_own_closed_form():
    # jl.sweep over gravity: the first impact at t₁ = √(2 z₀ / g) for each value
    def model(g):
        return lambda q, v, t: 0.5 * v @ v - g * q[0]

    gs = jnp.array([9.81, 3.7, 1.6])
    tr = jl.sweep(model, gs, jnp.array([1.0]), jnp.array([0.0]), dt=0.01, steps=150,
                  events=[jl.Event(floor, restitution=0.8)], max_events=2)
    np.testing.assert_allclose(tr.events.t[:, 0], np.sqrt(2 / np.asarray(gs)), atol=1e-10)


def test_cli_summary_line_of_events():
    # `jaxlagrange run` prints the events: their number, first and last times, and the flags raised
    from jaxlagrange.cli.run import _events

    nan = np.nan
    rec = jl.EventRecord(
        t=np.array([[0.5, 1.2, nan], [0.7, nan, nan]]), q=None, qdot=None, qdot_before=None, which=None,
        count=np.array([2, 1]), overflow=np.array([False, False]), zeno=np.array([False, True]),
        stopped=np.array([True, False]),
    )
    (line,) = _events(rec, 2)
    assert line == (
        "events: 3 (1–2 per trajectory), first at t = 0.5, last kept at t = 1.2; stopped (terminal) in 1, Zeno in 1"
    )
    assert _events(None, 1) == []
