"""The default ``jl.fit`` is the maximum-likelihood estimate of the whole trajectory: multiple shooting with
continuity gives the single-shooting estimate and covariance (checked against SciPy ``least_squares`` and the
Gauss–Newton covariance of its Jacobian), covers the truth as often as a 95 % interval should, converges on a
chaotic system where single shooting does not, and a refit compiles nothing."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.tree_util import Partial
from scipy import optimize, stats
from scipy.integrate import solve_ivp

import jaxlagrange as jl

pytestmark = pytest.mark.timeout(300)

G = 9.81
TRUE = {"b": 0.3, "l": 0.8, "m": 1.0}  # sorted: the flattened parameter order
SIGMA = 1e-3
DT_OBS, DT = 0.02, 0.01
START = {"b": 0.4, "l": 0.7, "m": 1.2}


def chirp(t):
    return 0.5 * np.sin(2 * np.pi * (0.2 + 0.1 * t) * t)


def exact_pendulum(T):
    """The driven damped pendulum ``m l² θ̈ = u − b θ̇ − m g l sin θ`` under the chirp logged at the observation
    times and held until the next one (DOP853 restarted at every observation, tolerances 1e-12)."""
    t = np.arange(round(T / DT_OBS) + 1) * DT_OBS
    U = chirp(t[:-1])[:, None]
    m, l, b = TRUE["m"], TRUE["l"], TRUE["b"]
    y, ys = np.array([0.3, 0.0]), [np.array([0.3, 0.0])]
    for i in range(t.size - 1):

        def f(_, y, u=U[i, 0]):
            return [y[1], (u - b * y[1] - m * G * l * np.sin(y[0])) / (m * l * l)]

        y = solve_ivp(f, (t[i], t[i + 1]), y, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
        ys.append(y)
    return t, U, np.array(ys)


def lagrangian(p, q, v, t):
    return 0.5 * p["m"] * p["l"] ** 2 * v[0] ** 2 + p["m"] * G * p["l"] * jnp.cos(q[0])


def force(p, q, v, t, u):
    return jnp.stack([u[0] - p["b"] * v[0]])


def model(p):
    return jl.System(Partial(lagrangian, p), forces=Partial(force, p))


def observe(t, ys, seed):
    q = ys[:, :1] + SIGMA * np.random.default_rng(seed).standard_normal((t.size, 1))
    return jl.Trajectory(jnp.asarray(t), jnp.asarray(q), None)


def fit(obs, U, **kw):
    return jl.fit(model, START, obs, dt=DT, positive=True, weights=(1 / SIGMA**2, 0.0), controls=U, **kw)


@pytest.fixture(scope="module")
def pendulum():
    return exact_pendulum(6.0)


def vec(tree):
    return np.array([float(tree[k]) for k in sorted(TRUE)])


@pytest.mark.slow
def test_default_fit_is_the_single_shooting_estimate_and_scipy_least_squares(pendulum):
    # positions only, σ = 1e-3, a logged chirp: the estimate with continuity (windows of 10 intervals) is the
    # single-shooting one, and both are SciPy's (MINPACK's Levenberg–Marquardt) on the same residuals
    # r = (q_sim(θ, q0, v0) − q_obs)/σ, with σ̂² (JᵀJ)⁻¹ of its Jacobian for the standard errors
    t, U, ys = pendulum
    obs = observe(t, ys, 0)
    tight = {"tolerances": {"gtol": 1e-8}}
    tied, single = fit(obs, U, **tight), fit(obs, U, window=None, **tight)
    assert tied.converged and single.converged
    assert tied.continuity and tied.continuity_defect < 1e-10
    assert single.continuity_defect is None

    steps = (t.size - 1) * round(DT_OBS / DT)
    qobs = np.asarray(obs.q[:, 0])

    @jax.jit
    def residuals(y):
        p = dict(zip(sorted(TRUE), y[:3]))
        tr = jl.simulate(model(p), y[3:4], y[4:5], dt=DT, steps=steps, save_every=2, controls=jnp.asarray(U))
        return (tr.q[:, 0] - qobs) / SIGMA

    jac = jax.jit(jax.jacfwd(residuals))
    y0 = np.array([*vec(START), qobs[0], 0.0])
    ref = optimize.least_squares(
        lambda y: np.asarray(residuals(y)), y0, jac=lambda y: np.asarray(jac(y)), method="lm",
        xtol=1e-15, ftol=1e-15, gtol=1e-15,
    )  # fmt: skip
    J = np.asarray(jac(ref.x))
    s2 = 2 * ref.cost / (J.shape[0] - J.shape[1])
    ref_se = np.sqrt(np.diag(s2 * np.linalg.inv(J.T @ J)))[:3]
    for res in (tied, single):
        np.testing.assert_allclose(vec(res.params), ref.x[:3], rtol=1e-6)
        np.testing.assert_allclose(vec(res.stderr), ref_se, rtol=1e-3)
    # the free windows (continuity=False) are another estimator: much wider intervals
    free = fit(obs, U, continuity=False)
    assert not free.continuity and np.all(vec(free.stderr) > 10 * ref_se)


@pytest.mark.slow
def test_intervals_of_the_default_fit_cover_the_truth_at_their_level(pendulum):
    # 40 noise seeds on the same motion: each parameter's 95 % interval holds the truth a binomial(40, 0.95)
    # number of times, and the z scores (estimate − truth)/stderr have unit spread (chi-square bounds). One
    # compiled fit serves every seed (the compile cache)
    t, U, ys = pendulum
    z, hits = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jl.IdentifiabilityWarning)
        for seed in range(40):
            res = fit(observe(t, ys, 100 + seed), U)
            assert res.converged
            z.append((vec(res.params) - vec(TRUE)) / vec(res.stderr))
            lo, hi = (vec({k: v[i] for k, v in res.interval(0.95).items()}) for i in (0, 1))
            hits.append((lo <= vec(TRUE)) & (vec(TRUE) <= hi))
    z, hits = np.array(z), np.array(hits)
    low = stats.binom.ppf(1e-3, 40, 0.95)
    assert np.all(hits.sum(0) >= low), hits.sum(0)
    spread = np.std(z, axis=0, ddof=1)
    bounds = np.sqrt(stats.chi2.ppf([5e-4, 1 - 5e-4], 39) / 39)
    assert np.all((bounds[0] < spread) & (spread < bounds[1])), spread


@pytest.mark.slow
def test_chaotic_double_pendulum_converges_where_single_shooting_does_not():
    # 10 s of a double pendulum released at large angles (chaotic), angles only, σ = 1e-3, from 20 % off: single
    # shooting is lost among the local minima of a 10 s chaotic trajectory; the windows tied by continuity reach
    # the maximum-likelihood estimate, within 3 of its standard errors of the truth
    from test_fit import TRUE as DP
    from test_fit import double_pendulum_rhs, dp_model, measure

    t, q, _ = measure(double_pendulum_rhs(DP), [2.0, 2.5, 0.0, 0.0], 10.0, 0.02, SIGMA, 3)
    obs = jl.Trajectory(jnp.asarray(t), jnp.asarray(q), None)
    start = {"m2": 1.2 * DP["m2"], "l2": 0.8 * DP["l2"]}
    kw = {"dt": 0.01, "positive": True, "weights": (1 / SIGMA**2, 0.0)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        single = jl.fit(dp_model, start, obs, window=None, steps=40, **kw)
    assert not single.converged
    res = jl.fit(dp_model, start, obs, steps=100, **kw)
    assert res.converged and res.continuity_defect < 1e-6
    for k in start:
        assert abs(float(res.params[k]) - DP[k]) < 3 * float(res.stderr[k]), (k, res.params[k], res.stderr[k])


def oscillator(p, q, v, t):
    return 0.5 * v[0] ** 2 - 0.5 * p["k"] * q[0] ** 2


@pytest.mark.slow
def test_a_refit_of_the_same_structure_compiles_nothing():
    # the compiled Jacobian and solver are keyed on the traced program, not on the Python objects: a fresh lambda
    # building the same model, new data of the same shapes and another params0 reuse every compiled program
    # (counted by JAX's own backend-compile events)
    events = []

    def listen(event, duration, **kw):
        # the lowering of a program to StableHLO: every compile starts with it, including one that the persistent
        # compilation cache (the suite's, see conftest.py) then answers without calling XLA
        if event == "/jax/core/compile/jaxpr_to_mlir_module_duration":
            events.append(event)

    t = np.arange(41) * 0.05

    def data(seed):
        rng = np.random.default_rng(seed)
        q = np.cos(np.sqrt(2.0) * t)[:, None] + SIGMA * rng.standard_normal((t.size, 1))
        return jl.Trajectory(jnp.asarray(t), jnp.asarray(q), None)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        fits = []
        for i in range(2):
            before = len(events)
            res = jl.fit(lambda p: Partial(oscillator, p), {"k": 1.5 + 0.1 * i}, data(i), dt=0.05, window=10,
                         weights=(1 / SIGMA**2, 0.0))  # fmt: skip
            fits.append((res, len(events) - before))
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert fits[0][1] > 0  # the listener sees compiles
    assert fits[1][1] == 0
    for res, _ in fits:  # ω² = 2 within 3σ: each fit fitted its own data
        assert res.converged and abs(float(res.params["k"]) - 2.0) < 3 * float(res.stderr["k"])


def exact_fast_input(T):
    """The pendulum under an input logged at every integration step (``DT``), held over each step: DOP853
    restarted at every step, tolerances 1e-12; observed every ``DT_OBS``."""
    n = round(T / DT)
    ts = np.arange(n + 1) * DT
    U = chirp(ts[:-1])[:, None] + 0.2 * np.sign(np.sin(2 * np.pi * 7 * ts[:-1]))[:, None]  # 7 Hz square on top
    m, l, b = TRUE["m"], TRUE["l"], TRUE["b"]
    y, ys = np.array([0.3, 0.0]), [np.array([0.3, 0.0])]
    for i in range(n):

        def f(_, y, u=U[i, 0]):
            return [y[1], (u - b * y[1] - m * G * l * np.sin(y[0])) / (m * l * l)]

        y = solve_ivp(f, (ts[i], ts[i + 1]), y, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
        ys.append(y)
    every = round(DT_OBS / DT)
    return ts[::every], U, np.array(ys)[::every]


@pytest.mark.slow
def test_controls_logged_faster_than_the_observations():
    # an input logged at every step of dt (two rows per observation interval), held over each step as the data
    # were made: the fit takes it on the integration grid and recovers (m, l, b) within 3σ; one row per
    # observation interval (the input sampled at the observations) misses half the 7 Hz square wave and biases
    # the estimates by many standard errors
    t, U, ys = exact_fast_input(4.0)
    obs = observe(t, ys, 1)
    res = fit(obs, U)
    assert res.converged
    for k in TRUE:
        assert abs(float(res.params[k]) - TRUE[k]) < 3 * float(res.stderr[k]), (k, res.params[k], res.stderr[k])
    coarse = fit(obs, U[::2])  # one row per observation interval: the input at its start, held over it
    z = np.abs(vec(coarse.params) - vec(TRUE)) / vec(coarse.stderr)
    assert z.max() > 5, z


def test_controls_of_another_row_count_are_refused():
    # 60 observation intervals of 2 steps: 60 rows (per interval) or a divisor of 120 steps are accepted
    t = np.arange(61) * DT_OBS
    obs = jl.Trajectory(jnp.asarray(t), jnp.zeros((61, 1)), None)
    with pytest.raises(ValueError, match=r"controls must have shape .* or \(\.\.\., R, k\) with R dividing the 120"):
        fit(obs, np.zeros((70, 1)))


def test_observations_of_a_failed_simulation_are_refused():
    # a run flagged ok=False (its states after the failure, up to 1e66 in the report of issue 30, are not a motion
    # of the system) is refused before anything compiles, naming the flag and the failed batch element
    t = np.arange(21) * 0.05
    q = np.stack([np.cos(t), 10.0 ** (3 * t)])[..., None]  # the second trajectory blows up
    traj = jl.Trajectory(jnp.asarray(t), jnp.asarray(q), None, ok=np.array([True, False]), failed_at=np.array([-1, 5]))
    with pytest.raises(ValueError, match=r"observed: the trajectory is flagged ok=False \(batch index \(1,\)\)"):
        jl.fit(lambda p: Partial(oscillator, p), {"k": 1.0}, traj, dt=0.05)


def test_continuity_needs_a_least_squares_optimizer():
    # the optax loops fit free windows only: asking them for continuity is refused up front, and continuity must
    # be a bool
    t = np.arange(41) * 0.05
    obs = jl.Trajectory(jnp.asarray(t), jnp.asarray(np.cos(t)[:, None]), None)
    model = lambda p: Partial(oscillator, p)  # noqa: E731
    with pytest.raises(ValueError, match="continuity=True needs optimizer='levenberg_marquardt'"):
        jl.fit(model, {"k": 1.0}, obs, dt=0.05, optimizer="lbfgs", continuity=True)
    with pytest.raises(ValueError, match="continuity must be True, False or None"):
        jl.fit(model, {"k": 1.0}, obs, dt=0.05, continuity="yes")
