"""``jl.fit`` recovers parameters from data made independently (SciPy ``solve_ivp`` of hand-derived equations of
motion, plus noise), compiles once, reports progress, and rejects bad input."""

import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.tree_util import Partial
from scipy.integrate import solve_ivp

import jaxlagrange as jl

pytestmark = pytest.mark.timeout(300)

TRUE = {"m1": 1.0, "m2": 0.8, "l1": 1.0, "l2": 1.3, "g": 9.81}


def double_pendulum_rhs(p, c=0.0):
    """Hand-derived equations of the double pendulum by angles, with damping Q = −c q̇:
    ``M q̈ = r``, ``M = [[(m1+m2) l1², m2 l1 l2 cos Δ], [m2 l1 l2 cos Δ, m2 l2²]]``,
    ``r = (−m2 l1 l2 sin Δ θ̇2² − (m1+m2) g l1 sin θ1 − c θ̇1, m2 l1 l2 sin Δ θ̇1² − m2 g l2 sin θ2 − c θ̇2)``."""
    m1, m2, l1, l2, g = (p[k] for k in ("m1", "m2", "l1", "l2", "g"))

    def f(t, y):
        a, b, va, vb = y
        s, co = np.sin(a - b), np.cos(a - b)
        M = np.array([[(m1 + m2) * l1**2, m2 * l1 * l2 * co], [m2 * l1 * l2 * co, m2 * l2**2]])
        r = np.array(
            [
                -m2 * l1 * l2 * s * vb**2 - (m1 + m2) * g * l1 * np.sin(a) - c * va,
                m2 * l1 * l2 * s * va**2 - m2 * g * l2 * np.sin(b) - c * vb,
            ]
        )
        return [va, vb, *np.linalg.solve(M, r)]

    return f


def measure(rhs, y0, T, dt_obs, sigma, seed):
    """Samples every ``dt_obs`` of the SciPy solution (DOP853, tolerances 1e-12) with Gaussian noise ``σ``."""
    t = np.arange(round(T / dt_obs) + 1) * dt_obs
    sol = solve_ivp(rhs, (0.0, t[-1]), y0, t_eval=t, rtol=1e-12, atol=1e-12, method="DOP853")
    n = len(y0) // 2
    rng = np.random.default_rng(seed)
    noisy = sol.y.T + sigma * rng.standard_normal(sol.y.T.shape)
    return t, noisy[:, :n], noisy[:, n:]


def dp_lagrangian(p, q, v, t):
    # double pendulum by angles; m1, l1, g known, m2 and l2 fitted
    m1, l1, g = 1.0, 1.0, 9.81
    m2, l2 = p["m2"], p["l2"]
    return (
        0.5 * (m1 + m2) * l1**2 * v[0] ** 2
        + 0.5 * m2 * l2**2 * v[1] ** 2
        + m2 * l1 * l2 * jnp.cos(q[0] - q[1]) * v[0] * v[1]
        + (m1 + m2) * g * l1 * jnp.cos(q[0])
        + m2 * g * l2 * jnp.cos(q[1])
    )


def dp_model(p):
    return Partial(dp_lagrangian, p)


START = {"m2": 1.25 * TRUE["m2"], "l2": 0.75 * TRUE["l2"]}  # 25% off


def rel_errors(params, keys=("m2", "l2")):
    return {k: abs(float(params[k]) / TRUE[k] - 1) for k in keys}


@pytest.mark.slow
def test_recovers_double_pendulum_from_noisy_positions_and_velocities():
    # 3 s of a double pendulum, 301 samples, σ = 1e-3 on q and q̇: m2 and l2 from 25% off to within 1%.
    # Levenberg–Marquardt (the default for two parameters) and Gauss–Newton reach the minimum L-BFGS reaches, in
    # fewer steps, and at least as accurately.
    t, q, v = measure(double_pendulum_rhs(TRUE), [1.2, -0.6, 0.0, 0.0], 3.0, 0.01, 1e-3, seed=0)
    obs = jl.Trajectory(jnp.asarray(t), jnp.asarray(q), jnp.asarray(v))
    # free windows (continuity=False): the estimator L-BFGS fits, so that the two minima are the same
    res = jl.fit(dp_model, START, obs, dt=0.01, steps=40, positive=True, continuity=False)
    assert res.optimizer == "levenberg_marquardt" and res.jacobian == "fwd" and res.converged
    assert max(rel_errors(res.params).values()) < 0.01, res.params
    assert res.losses.shape == (res.steps,) and res.steps < 40
    assert res.loss < 1e-3 * float(res.losses[0])
    assert set(res.grad_norm) == {"m2", "l2"} and res.wall_time > 0
    assert res.initial_states.q.shape == (30, 2)
    lbfgs = jl.fit(dp_model, START, obs, dt=0.01, steps=40, positive=True, optimizer="lbfgs")
    assert lbfgs.steps == 40 and lbfgs.jacobian == "fwd"  # the Jacobian at the returned point, for every optimizer
    # LM stops within gtol = 0.01 standard errors of the minimum: no further than that from where L-BFGS ends
    assert res.loss <= lbfgs.loss * (1 + 1e-6)
    for key in ("m2", "l2"):
        assert abs(float(res.params[key]) - float(lbfgs.params[key])) < 0.05 * float(res.stderr[key])
    # the Gauss–Newton uncertainty is the same whichever optimizer found the minimum
    np.testing.assert_allclose(lbfgs.covariance, res.covariance, rtol=1e-4)


@pytest.mark.slow
def test_recovers_from_several_chaotic_trajectories_at_once():
    # three high-energy (chaotic) runs stacked on a leading axis; multiple shooting keeps the loss smooth
    y0s = [[2.0, 2.5, 0.0, 0.0], [2.5, -1.0, 0.0, 1.0], [3.0, 0.5, -1.0, 0.0]]
    runs = [measure(double_pendulum_rhs(TRUE), y0, 3.0, 0.01, 1e-3, seed=i) for i, y0 in enumerate(y0s)]
    obs = jl.Trajectory(
        jnp.asarray(runs[0][0]),
        jnp.asarray(np.stack([r[1] for r in runs])),
        jnp.asarray(np.stack([r[2] for r in runs])),
    )
    res = jl.fit(dp_model, START, obs, dt=0.01, steps=40, positive=True)
    assert max(rel_errors(res.params).values()) < 0.01, res.params
    assert res.initial_states.q.shape == (3, 30, 2)


@pytest.mark.slow
def test_unobserved_velocities_are_fitted():
    # q only (σ = 1e-3): the windows' initial states become parameters, started from finite differences
    t, q, _ = measure(double_pendulum_rhs(TRUE), [1.2, -0.6, 0.0, 0.0], 3.0, 0.01, 1e-3, seed=1)
    obs = jl.Trajectory(jnp.asarray(t), jnp.asarray(q), None)
    res = jl.fit(dp_model, START, obs, dt=0.01, steps=100, window=30, positive=True)
    assert max(rel_errors(res.params).values()) < 0.01, res.params
    # the fitted window velocities follow the true motion
    exact = (
        solve_ivp(
            double_pendulum_rhs(TRUE),
            (0, 3),
            [1.2, -0.6, 0, 0],
            t_eval=np.asarray(res.initial_states.t),
            rtol=1e-12,
            atol=1e-12,
            method="DOP853",
        )
        .y[2:]
        .T
    )
    assert np.max(np.abs(np.asarray(res.initial_states.qdot) - exact)) < 0.05


@pytest.mark.slow
def test_damping_force_and_mass_together():
    # a System with a generalized force Q = −c q̇ (Rayleigh damping): fit c together with m2
    true_c = 0.3
    t, q, v = measure(double_pendulum_rhs(TRUE, c=true_c), [1.2, -0.6, 0.0, 0.0], 3.0, 0.01, 1e-3, seed=2)
    obs = jl.Trajectory(jnp.asarray(t), jnp.asarray(q), jnp.asarray(v))

    def damping(p, q, v, t):
        return -p["c"] * v

    def model(p):
        return jl.System(Partial(dp_lagrangian, {"m2": p["m2"], "l2": TRUE["l2"]}), forces=Partial(damping, p))

    res = jl.fit(model, {"m2": 1.25 * TRUE["m2"], "c": 0.75 * true_c}, obs, dt=0.01, steps=40, positive=True)
    assert abs(float(res.params["m2"]) / TRUE["m2"] - 1) < 0.01
    assert abs(float(res.params["c"]) / true_c - 1) < 0.02


@pytest.mark.slow
def test_neural_network_potential_term():
    # L = ½ẋ² − ½ k x² − NN(x) with a small tanh MLP in plain jnp learns the quartic part of V = ½x² + ½x⁴
    t = np.arange(201) * 0.02
    rng = np.random.default_rng(3)
    qs, vs = [], []
    for x0 in (0.5, 1.0):
        sol = solve_ivp(
            lambda t, y: [y[1], -y[0] - 2 * y[0] ** 3], (0, t[-1]), [x0, 0.0], t_eval=t, rtol=1e-12, atol=1e-12
        )
        qs.append(sol.y[0][:, None] + 1e-3 * rng.standard_normal((t.size, 1)))
        vs.append(sol.y[1][:, None] + 1e-3 * rng.standard_normal((t.size, 1)))
    obs = jl.Trajectory(jnp.asarray(t), jnp.asarray(np.stack(qs)), jnp.asarray(np.stack(vs)))

    def mlp(w, x):
        return jnp.dot(w["W2"], jnp.tanh(w["W1"] * x + w["b1"]))

    def lagrangian(w, q, v, t):
        x = q[0]
        return 0.5 * v[0] ** 2 - 0.5 * w["k"] * x**2 - (mlp(w, x) - mlp(w, 0.0))

    k1, k2 = jax.random.split(jax.random.key(0))
    w0 = {"k": 0.7, "W1": jax.random.normal(k1, (12,)), "b1": jnp.zeros(12), "W2": 0.1 * jax.random.normal(k2, (12,))}
    res = jl.fit(lambda w: Partial(lagrangian, w), w0, obs, dt=0.02, steps=150)
    assert res.loss < 1e-2 * float(res.losses[0])
    xs = jnp.linspace(-1.0, 1.0, 9)  # inside the range the data visits
    force = jax.vmap(jax.grad(lambda x: lagrangian(res.params, jnp.array([x]), jnp.zeros(1), 0.0)))(xs)
    np.testing.assert_allclose(force, -xs - 2 * xs**3, atol=0.05 * 3.0)


# --- a cheap one-coordinate model for the mechanics of fit itself


def oscillator(p, q, v, t):
    return 0.5 * p["m"] * v[0] ** 2 - 0.5 * p["k"] * q[0] ** 2


def oscillator_data(k=2.0, m=1.0, n=101, dt=0.05):
    # closed form x = cos(ω t), ω = √(k/m)
    t = np.arange(n) * dt
    w = np.sqrt(k / m)
    return jl.Trajectory(jnp.asarray(t), jnp.asarray(np.cos(w * t))[:, None], jnp.asarray(-w * np.sin(w * t))[:, None])


@pytest.mark.slow
def test_compiles_once_and_reports_progress(capsys):
    # the model is traced a fixed number of times per fit, however many optimizer steps and progress chunks
    calls = {"n": 0}

    def model(p):
        calls["n"] += 1
        return Partial(oscillator, {"m": 1.0, "k": p["k"]})

    obs = oscillator_data()
    counts, seen = [], []
    for steps in (20, 60):
        calls["n"] = 0
        res = jl.fit(
            model,
            {"k": 1.5},
            obs,
            dt=0.05,
            steps=steps,
            optimizer="lbfgs",
            progress=True,
            log_every=10,
            callback=lambda step, loss, p: seen.append(step),
        )
        counts.append(calls["n"])
        assert res.steps == steps and res.losses.shape == (steps,)
    assert counts[0] == counts[1]
    out = capsys.readouterr().out
    assert "step 10/20" in out and "step 60/60" in out
    assert seen == [10, 20, 10, 20, 30, 40, 50, 60]
    assert abs(float(res.params["k"]) - 2.0) < 1e-2


@pytest.mark.slow
def test_least_squares_progress_and_callback(capsys):
    # Levenberg–Marquardt reports from inside its compiled loop; returning True from the callback stops it there
    obs = oscillator_data()
    seen = []
    res = jl.fit(
        lambda p: Partial(oscillator, {"m": 1.0, "k": p["k"]}),
        {"k": 1.5},
        obs,
        dt=0.05,
        steps=50,
        optimizer="levenberg_marquardt",
        progress=True,
        log_every=1,
        callback=lambda step, loss, p: seen.append((step, float(p["k"]))) or step >= 3,
    )
    assert res.steps == 3 and res.losses.shape == (3,) and [s for s, _ in seen] == [1, 2, 3]
    assert "fit: step 3/50" in capsys.readouterr().out
    assert res.params["k"] == seen[-1][1]
    # run to convergence: the closed-form k = 2 (the data are exact, so to the integrator's accuracy)
    for optimizer in ("levenberg_marquardt", "gauss_newton"):
        model = lambda p: Partial(oscillator, {"m": 1.0, "k": p["k"]})
        res = jl.fit(model, {"k": 1.8}, obs, dt=0.05, steps=50, optimizer=optimizer)
        assert res.converged and res.steps < 50 and abs(float(res.params["k"]) - 2.0) < 1e-4


@pytest.mark.slow
def test_solver_option_reaches_simulate():
    # solver= passes through to jl.simulate: the LU and least-squares solves give the same fit as Cholesky here
    obs = oscillator_data()
    model = lambda p: Partial(oscillator, {"m": 1.0, "k": p["k"]})
    fits = [jl.fit(model, {"k": 1.8}, obs, dt=0.05, solver=s) for s in ("cholesky", "lu", "pinv")]
    for res in fits[1:]:
        np.testing.assert_allclose(float(res.params["k"]), float(fits[0].params["k"]), rtol=1e-10)
    assert abs(float(fits[0].params["k"]) - 2.0) < 1e-4
    with pytest.raises(ValueError, match="solver"):
        jl.fit(model, {"k": 1.8}, obs, dt=0.05, solver="qr")


@pytest.mark.slow
def test_adam_callback_stops_early_and_positivity_mask():
    # returning True from the callback stops the fit; a mask fits only the chosen leaves in log space
    obs = oscillator_data(k=2.0, m=1.0)
    res = jl.fit(
        lambda p: Partial(oscillator, {"m": 1.0, "k": p["k"]}),
        {"k": 1.5},
        obs,
        dt=0.05,
        steps=300,
        optimizer="adam",
        log_every=100,
        positive={"k": True},
        callback=lambda step, loss, p: step >= 200,
    )
    assert res.steps == 200 and res.losses.shape == (200,)
    assert abs(float(res.params["k"]) - 2.0) < 1e-2
    with pytest.raises(ValueError, match="optimizer"):
        jl.fit(lambda p: Partial(oscillator, p), {"m": 1.0, "k": 1.5}, obs, dt=0.05, steps=5, optimizer="sgd")
    with pytest.raises(ValueError, match="must be > 0"):
        jl.fit(lambda p: Partial(oscillator, p), {"m": -1.0, "k": 1.5}, obs, dt=0.05, steps=5, positive=True)
    with pytest.raises(ValueError, match="positive must be"):
        jl.fit(lambda p: Partial(oscillator, p), {"m": 1.0, "k": 1.5}, obs, dt=0.05, steps=5, positive=[True])


@pytest.mark.slow
def test_warns_when_the_loss_ignores_parameters():
    # a parameter the model never reads has an identically zero gradient: that is almost surely a bug
    obs = oscillator_data()
    with pytest.warns(UserWarning, match=r"params\['unused'\]"):
        jl.fit(lambda p: Partial(oscillator, {"m": 1.0, "k": p["k"]}), {"k": 1.5, "unused": 3.0}, obs, dt=0.05, steps=2)
    with pytest.warns(UserWarning, match="does not depend on the parameters"):
        jl.fit(lambda p: Partial(oscillator, {"m": 1.0, "k": 2.0}), {"k": 1.5}, obs, dt=0.05, steps=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jl.fit(lambda p: Partial(oscillator, {"m": 1.0, "k": p["k"]}), {"k": 1.5}, obs, dt=0.05, steps=50)


def test_bad_inputs():
    obs = oscillator_data()
    model = lambda p: Partial(oscillator, p)
    p0 = {"m": 1.0, "k": 1.5}
    with pytest.raises(ValueError, match=r"integration grid.*observed.t\[1\]"):
        jl.fit(model, p0, obs, dt=0.03, steps=5)
    with pytest.raises(ValueError, match="S = 101"):
        jl.fit(model, p0, obs._replace(q=obs.q[:50]), dt=0.05, steps=5)
    with pytest.raises(ValueError, match="observed.qdot must have the shape"):
        jl.fit(model, p0, obs._replace(qdot=obs.qdot[:, :0]), dt=0.05, steps=5)
    with pytest.raises(ValueError, match="2 coordinates"):
        jl.fit(
            lambda p: jl.System(Partial(oscillator, p), q0=jnp.zeros(2), qdot0=jnp.zeros(2)), p0, obs, dt=0.05, steps=5
        )
    with pytest.raises(ValueError, match="w_q must be a scalar or shape"):
        jl.fit(model, p0, obs, dt=0.05, steps=5, weights=(jnp.ones(3), 1.0))
    with pytest.raises(ValueError, match="strictly increasing"):
        jl.fit(model, p0, obs._replace(t=obs.t[::-1]), dt=0.05, steps=5)
    with pytest.raises(ValueError, match="jl.Trajectory"):
        jl.fit(model, p0, (obs.t, obs.q), dt=0.05, steps=5)
    with pytest.raises(ValueError, match="shape"):
        jl.fit(lambda p: lambda q, v, t: q * v, p0, obs, dt=0.05, steps=5)  # not a scalar Lagrangian


# --- uncertainty and identifiability


@pytest.mark.slow
def test_covariance_matches_the_closed_form_gauss_newton_estimate():
    # x = cos(ωt), ω = √k: the Jacobian of (x, ẋ) with respect to k is known in closed form, so σ² (JᵀJ)⁻¹ with
    # σ² = RSS/(N − 1) can be computed independently of the integrator and of the log-space fit (positive=True)
    k_true, sigma = 2.0, 0.01
    t = np.arange(81) * 0.05
    w = np.sqrt(k_true)
    rng = np.random.default_rng(7)
    x = np.cos(w * t) + sigma * rng.standard_normal(t.size)
    v = -w * np.sin(w * t) + sigma * rng.standard_normal(t.size)
    x[0], v[0] = 1.0, 0.0  # released from rest at a known displacement: the window starts there
    obs = jl.Trajectory(jnp.asarray(t), jnp.asarray(x)[:, None], jnp.asarray(v)[:, None])
    model = lambda p: Partial(oscillator, {"m": 1.0, "k": p["k"]})
    res = jl.fit(model, {"k": 1.5}, obs, dt=0.01, window=None, positive=True)
    k = float(res.params["k"])
    wk, tt = np.sqrt(k), t[1:]
    r = np.concatenate([np.cos(wk * tt) - x[1:], -wk * np.sin(wk * tt) - v[1:]])
    J = np.concatenate([-tt * np.sin(wk * tt) / (2 * wk), -(np.sin(wk * tt) + wk * tt * np.cos(wk * tt)) / (2 * wk)])
    var = (r @ r) / (r.size - 1) / (J @ J)
    assert res.covariance.shape == (1, 1)
    np.testing.assert_allclose(float(res.covariance[0, 0]), var, rtol=1e-3)
    np.testing.assert_allclose(float(res.stderr["k"]), np.sqrt(var), rtol=1e-3)
    np.testing.assert_allclose(res.residual_variance, sigma**2, rtol=0.25)  # σ² estimated from the residuals
    assert abs(k - k_true) < 3 * np.sqrt(var) and res.unidentified == ()


@pytest.mark.slow
def test_stderr_coverage_over_noise_seeds():
    # 24 damped oscillators q̈ = −k q − c q̇ with their own (k, c) and their own noise (σ = 0.01), fitted together
    # as one 24-coordinate system: the Jacobian is block diagonal, so each block is the fit of one noise seed
    # (with σ² pooled), and one compiled fit stands for 24. Data: SciPy DOP853 at rtol 1e-12. The same study over
    # 100 seeds and more, with tighter bands: benchmarks/bench_stderr_coverage.py.
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_stderr_coverage import coverage  # the study itself, one copy

    P = 24
    res, z_k, z_c = coverage(P)
    assert res.converged and res.covariance.shape == (2 * P, 2 * P)
    # flattened order: tree_leaves of {"c", "k"}, so c first
    np.testing.assert_allclose(np.sqrt(np.diag(res.covariance))[:P], res.stderr["c"])
    z = np.concatenate([z_k, z_c])
    within3 = [int(np.sum(np.abs(zi) < 3)) for zi in (z[:P], z[P:])]
    assert min(within3) >= P - 1, within3  # nominal 99.7%: at most one of P outside 3σ
    # nominal 68%, ±3 binomial standard deviations over 2P values: fails for stderr off by about 1.6× either way
    assert 0.48 <= np.mean(np.abs(z) < 1) <= 0.88, np.mean(np.abs(z) < 1)


@pytest.mark.slow
def test_plane_pendulum_mass_is_flagged_unidentifiable():
    # L = ½ m l² θ̇² + m g l cos θ: m cancels from θ̈ = −(g/l) sin θ, so no data determine it; l is determined
    g, l_true = 9.81, 1.0
    t, q, v = measure(lambda t, y: [y[1], -g / l_true * np.sin(y[0])], [1.0, 0.0], 2.0, 0.02, 1e-3, seed=5)
    obs = jl.Trajectory(jnp.asarray(t), jnp.asarray(q), jnp.asarray(v))

    def pendulum(p, q, v, t):
        return 0.5 * p["m"] * p["l"] ** 2 * v[0] ** 2 + p["m"] * g * p["l"] * jnp.cos(q[0])

    with pytest.warns(UserWarning, match=r"params\['m'\] is not determined by the data"):
        res = jl.fit(lambda p: Partial(pendulum, p), {"m": 2.0, "l": 0.8}, obs, dt=0.02, positive=True)
    assert np.isinf(res.stderr["m"]) and np.isfinite(res.stderr["l"])
    assert np.all(np.isinf(res.covariance[1])) and np.isfinite(res.covariance[0, 0])  # order: l, m
    assert abs(float(res.params["l"]) - l_true) < 0.01
    assert len(res.unidentified) == 1 and res.singular_values[-1] < 1e-8 * res.singular_values[0]


def test_a_scale_common_to_all_of_L_is_flagged():
    # L = ½ m ẋ² − ½ k x²: only k/m enters ẍ = −(k/m) x, so the warning names the combination δm/m = δk/k
    obs = oscillator_data(k=2.0, m=1.0)
    with pytest.warns(
        UserWarning,
        match=r"combination of params\['k'\], params\['m'\].*1·δparams\['k'\]/params\['k'\] \+ 1·δparams\['m'\]",
    ):
        res = jl.fit(lambda p: Partial(oscillator, p), {"m": 1.0, "k": 1.5}, obs, dt=0.05, positive=True)
    assert np.isinf(res.stderr["m"]) and np.isinf(res.stderr["k"])
    assert abs(float(res.params["k"]) / float(res.params["m"]) - 2.0) < 1e-3  # the ratio is determined


@pytest.mark.slow
def test_schur_complement_step_equals_the_dense_solve():
    # the structured Levenberg–Marquardt step (each window's state eliminated onto the parameters) against a dense
    # solve of (JᵀJ + λD) δ = −Jᵀr with the block-arrowhead J assembled in NumPy
    from jaxlagrange._fit_solve import Linear, normal_step

    rng = np.random.default_rng(0)
    W, m, k, d = 6, 9, 3, 4
    X, Z, r = rng.standard_normal((W, m, k)), rng.standard_normal((W, m, d)), rng.standard_normal((W, m))
    Dx, Ds, lam = rng.uniform(0.5, 2, k), rng.uniform(0.5, 2, (W, d)), 0.3
    J = np.zeros((W * m, k + W * d))
    for j in range(W):
        J[j * m : (j + 1) * m, :k] = X[j]
        J[j * m : (j + 1) * m, k + j * d : k + (j + 1) * d] = Z[j]
    D = np.concatenate([Dx, Ds.ravel()])
    dense = np.linalg.solve(J.T @ J + lam * np.diag(D), -J.T @ r.ravel())
    dx, ds, Jd = normal_step(
        Linear(jnp.asarray(r), jnp.asarray(X), jnp.asarray(Z)), lam, jnp.asarray(Dx), jnp.asarray(Ds)
    )
    np.testing.assert_allclose(np.concatenate([dx, np.ravel(ds)]), dense, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.ravel(Jd), J @ dense, rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_optimistix_instance_and_tolerances():
    # an optimistix solver instance runs on the flattened residuals (dense), and the result is judged by the same
    # criterion as every other optimizer; tolerances= tightens it
    import optimistix as optx

    obs = oscillator_data()
    model = lambda p: Partial(oscillator, {"m": 1.0, "k": p["k"]})
    res = jl.fit(model, {"k": 1.8}, obs, dt=0.05, steps=50, optimizer=optx.LevenbergMarquardt(rtol=1e-10, atol=1e-12))
    assert res.optimizer == "LevenbergMarquardt" and res.converged and abs(float(res.params["k"]) - 2.0) < 1e-4
    tight = jl.fit(model, {"k": 1.8}, obs, dt=0.05, tolerances={"gtol": 1e-6})
    assert tight.converged and tight.convergence.gtol == 1e-6
    with pytest.raises(ValueError, match="tolerances must be a dict"):
        jl.fit(model, {"k": 1.8}, obs, dt=0.05, tolerances={"rtol": 1.0})
