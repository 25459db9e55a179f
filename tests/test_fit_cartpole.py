"""``jl.fit`` as a research user meets it: a cart-pole (cart mass M, pole mass m, length l, viscous cart friction b)
measured in positions only at 50 Hz with noise, from data made independently (SciPy DOP853 of the hand-derived
equations of motion). Honest convergence, identifiability from the Jacobian whatever the optimizer, Student-t
intervals and delta-method standard errors. The 5-seed study and the timings are in
benchmarks/bench_fit_cartpole.py."""

import warnings

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from jax.tree_util import Partial
from scipy.integrate import solve_ivp

import jaxlagrange as jl
from jaxlagrange._stats import student_t_quantile

pytestmark = pytest.mark.timeout(300)

TRUE = {"M": 1.0, "m": 0.3, "l": 0.5, "b": 0.4}
START = {"M": 1.3, "m": 0.2, "l": 0.65, "b": 0.2}
G, SIGMA = 9.81, 2e-4


def chirp(t, xp=np):
    # 2 N, sweeping 0.2 → 2 Hz over 10 s (the pendulum's natural frequency, about 0.8 Hz, lies inside)
    return 2.0 * xp.sin(2 * np.pi * (0.2 * t + 0.5 * 1.8 * t**2 / 10.0))


def cart_pole(p, q, v, t):
    # L = ½(M + m)ẋ² + m l cos θ ẋ θ̇ + ½ m l² θ̇² + m g l cos θ, θ from hanging down
    M, m, l = p["M"], p["m"], p["l"]
    return (
        0.5 * (M + m) * v[0] ** 2
        + m * l * jnp.cos(q[1]) * v[0] * v[1]
        + 0.5 * m * l**2 * v[1] ** 2
        + m * G * l * jnp.cos(q[1])
    )


def drive(p, force, q, v, t):
    return jnp.stack([force(t) - p["b"] * v[0], jnp.zeros_like(v[1])])


def model(p, force=lambda t: chirp(t, jnp)):
    return jl.System(Partial(cart_pole, p), forces=Partial(drive, p, force))


def unforced(p):
    return model(p, force=lambda t: 0.0 * t)


def measure(windows, seed, force=chirp, y0=(0.0, 0.0, 0.0, 0.0)):
    """Positions every 0.02 s from the hand-derived equations
    ``[[M+m, m l cos θ], [m l cos θ, m l²]] (ẍ, θ̈) = (F − b ẋ + m l sin θ θ̇², −m g l sin θ)``, noise σ."""
    M, m, l, b = (TRUE[k] for k in ("M", "m", "l", "b"))

    def f(t, y):
        x, th, xd, thd = y
        A = np.array([[M + m, m * l * np.cos(th)], [m * l * np.cos(th), m * l**2]])
        r = np.array([force(t) - b * xd + m * l * np.sin(th) * thd**2, -m * G * l * np.sin(th)])
        return [xd, thd, *np.linalg.solve(A, r)]

    t = np.arange(10 * windows + 1) * 0.02
    sol = solve_ivp(f, (0, t[-1]), y0, t_eval=t, method="DOP853", rtol=1e-12, atol=1e-12)
    q = sol.y[:2].T + SIGMA * np.random.default_rng(seed).standard_normal((t.size, 2))
    return jl.Trajectory(jnp.asarray(t), jnp.asarray(q), None)


def fit(obs, fit_model=model, **kw):
    return jl.fit(fit_model, START, obs, dt=0.005, window=10, positive=True, weights=(1 / SIGMA**2, 0.0), **kw)


def test_student_t_quantile_matches_scipy():
    # the library computes t quantiles without SciPy (incomplete beta by continued fraction, then bisection)
    for dof in (1, 2, 3, 7, 30, 250, 5000):
        for p in (0.55, 0.8, 0.975, 0.995, 0.9995, 0.025):
            np.testing.assert_allclose(student_t_quantile(p, dof), scipy.stats.t.ppf(p, dof), rtol=1e-9)


@pytest.mark.slow
def test_chirp_driven_cart_pole_default_fit():
    # with the known chirp force every parameter is determined; Levenberg–Marquardt (the default, whatever the
    # number of window states: 30 windows × 4 + 4 numbers here) converges to the truth within 3σ and 5 %
    res = fit(measure(30, seed=1))
    assert res.optimizer == "levenberg_marquardt" and res.converged and res.convergence.reason == "converged"
    assert res.convergence.offset <= 1e-2 and res.steps < 30
    for k in TRUE:
        err = float(res.params[k]) - TRUE[k]
        assert abs(err) < 3 * float(res.stderr[k]) and abs(err) < 0.05 * TRUE[k], (k, err, res.stderr[k])
        assert res.identifiability[k] == "determined"
    # Student-t intervals: θ ∓ t_{0.975, ν} stderr with SciPy's quantile
    q = scipy.stats.t.ppf(0.975, res.dof)
    for k, (lo, hi) in res.interval(0.95).items():
        np.testing.assert_allclose([lo, hi], float(res.params[k]) + np.array([-q, q]) * float(res.stderr[k]), rtol=1e-9)
    # delta method for M/m against the closed-form gradient (1/m, −M/m²) with the covariance (order M, b, l, m)
    M, m = float(res.params["M"]), float(res.params["m"])
    g = np.array([1 / m, 0.0, 0.0, -M / m**2])
    np.testing.assert_allclose(res.stderr_of(lambda p: p["M"] / p["m"]), np.sqrt(g @ res.covariance @ g), rtol=1e-6)
    C = np.asarray(res.correlation)
    np.testing.assert_allclose(np.diag(C), 1.0, rtol=1e-12)
    np.testing.assert_allclose(C, C.T) and np.all(np.abs(C) <= 1 + 1e-12)
    np.testing.assert_allclose(C[2, 3], res.covariance[2, 3] / np.sqrt(res.covariance[2, 2] * res.covariance[3, 3]))


@pytest.mark.slow
def test_truncated_fit_is_not_converged_and_warns():
    # 15 L-BFGS steps are far from the optimum: converged is False, with a warning that gives the criterion and
    # points at this file; the standard errors are flagged as computed away from an optimum
    with pytest.warns(UserWarning, match=r"did not converge \(steps exhausted.*standard errors long") as rec:
        res = fit(measure(10, seed=2), optimizer="lbfgs", steps=15)
    assert res.converged is False and res.steps == 15 and res.convergence.offset > res.convergence.gtol
    assert {w.filename for w in rec} == {__file__}


@pytest.mark.parametrize(
    "optimizer",
    [None] + [pytest.param(o, marks=pytest.mark.slow) for o in ("lbfgs", "gauss_newton", "adam")],
)
@pytest.mark.slow
def test_still_data_determine_nothing_with_any_optimizer(optimizer):
    # no force and the pole hanging still: the positions are pure noise, which no parameter moves by more than a
    # noise standard deviation. Whatever the optimizer, no parameter is reported as determined, and a fit that
    # says converged has not run away.
    # free windows of 0.2 s (continuity=False): with continuity, the single 10 s motion from a fitted first state
    # a noise level off the equilibrium oscillates at √(g/l), which "determines" l by the linearization alone
    obs = measure(10, seed=3, force=lambda t: 0.0)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        res = fit(obs, unforced, optimizer=optimizer, steps=60, continuity=False)
    assert all(v != "determined" for v in res.identifiability.values()), res.identifiability
    ident = [w for w in rec if issubclass(w.category, jl.IdentifiabilityWarning)]
    assert ident and all(w.filename == __file__ for w in ident)
    ratios = [float(res.params[k]) / START[k] for k in START]
    if res.converged:
        assert all(np.isfinite(ratios)) and max(max(ratios), 1 / min(ratios)) < 1e3, ratios
    else:
        assert any("did not converge" in str(w.message) for w in rec)


@pytest.mark.slow
def test_released_pole_ratios_are_determined():
    # released from 0.5 rad with no force: scaling M, m and b together leaves the motion unchanged, so they are
    # undetermined alone, but M/m and b/m (and l) are determined; stderr_of gives them finite standard errors
    # that cover the truth
    obs = measure(20, seed=4, force=lambda t: 0.0, y0=(0.0, 0.5, 0.0, 0.0))
    with pytest.warns(jl.IdentifiabilityWarning, match=r"do not determine a combination of .*params\['M'\]") as rec:
        res = fit(obs, unforced)
    assert rec[0].filename == __file__
    assert res.converged
    assert [res.identifiability[k] for k in ("M", "m", "b", "l")] == ["undetermined"] * 3 + ["determined"]
    assert np.isinf(res.stderr["M"]) and np.isinf(res.interval()["M"][1])
    assert abs(float(res.params["l"]) - TRUE["l"]) < 3 * float(res.stderr["l"])
    for fn, truth in (
        (lambda p: p["M"] / p["m"], TRUE["M"] / TRUE["m"]),
        (lambda p: p["b"] / p["m"], TRUE["b"] / TRUE["m"]),
    ):
        se = res.stderr_of(fn)
        assert np.isfinite(se) and 0 < se < 0.1 * truth
        assert abs(float(fn(res.params)) - truth) < 3 * se
    assert np.isinf(res.stderr_of(lambda p: p["M"]))  # along the undetermined scale


def held_input(p, q, v, t, u):
    return jnp.stack([u[0] - p["b"] * v[0], jnp.zeros_like(v[1])])


@pytest.mark.slow
def test_logged_held_input_recovers_the_parameters():
    # controls=: the chirp logged at the observation times and held between them (zero-order hold, as a data
    # logger records it), one row per observation interval. The data integrate each interval with its constant
    # force (DOP853 restarted at every observation), so the fit must hold each row over its interval exactly.
    M, m, l, b = (TRUE[k] for k in ("M", "m", "l", "b"))
    t = np.arange(151) * 0.02
    U = chirp(t[:-1])[:, None]
    y, ys = np.zeros(4), [np.zeros(4)]
    for i in range(t.size - 1):

        def f(_, y, F=U[i, 0]):
            A = np.array([[M + m, m * l * np.cos(y[1])], [m * l * np.cos(y[1]), m * l**2]])
            r = np.array([F - b * y[2] + m * l * np.sin(y[1]) * y[3] ** 2, -m * G * l * np.sin(y[1])])
            return [y[2], y[3], *np.linalg.solve(A, r)]

        y = solve_ivp(f, (t[i], t[i + 1]), y, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
        ys.append(y)
    q = np.array(ys)[:, :2] + SIGMA * np.random.default_rng(5).standard_normal((t.size, 2))
    obs = jl.Trajectory(jnp.asarray(t), jnp.asarray(q), None)
    res = fit(obs, lambda p: jl.System(Partial(cart_pole, p), forces=Partial(held_input, p)), controls=U)
    assert res.converged
    for k in TRUE:
        assert abs(float(res.params[k]) - TRUE[k]) < 3 * float(res.stderr[k]), (k, res.params[k], res.stderr[k])
    with pytest.raises(ValueError, match=r"controls must have shape \(\.\.\., S − 1, k\) = \(\.\.\., 150, k\)"):
        fit(obs, controls=U[:-1])
