"""``jl.neural``: the neural Lagrangians have the stated structure, their accelerations agree with the Lagrangian
Neural Networks formula written independently with ``jax.hessian`` and ``jnp.linalg.pinv``, their parameters are
data (no recompilation), and they train (optax on accelerations, and ``jl.fit`` on trajectories)."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from scipy.integrate import solve_ivp

import jaxlagrange as jl

pytestmark = pytest.mark.timeout(300)


def lnn_accelerations(L, q, v):
    # Cranmer et al. 2020, eq. (5): q̈ = (∇_q̇∇_q̇ᵀ L)⁻¹ [∇_q L − (∇_q∇_q̇ᵀ L) q̇], with the pseudo-inverse
    grad_q = jax.grad(L, 0)(q, v, 0.0)
    H_vv = jax.hessian(L, 1)(q, v, 0.0)
    H_qv = jax.jacfwd(jax.grad(L, 1), 0)(q, v, 0.0)  # [i, j] = ∂²L/∂q̇_i∂q_j
    return jnp.linalg.pinv(H_vv) @ (grad_q - H_qv @ v)


def random_states(key, batch, n, dtype):
    kq, kv = jax.random.split(key)
    return jax.random.uniform(kq, (batch, n), dtype, -np.pi, np.pi), jax.random.normal(kv, (batch, n), dtype)


@pytest.mark.slow
def test_parameter_shapes_and_scalar_lagrangians():
    p = jl.neural.init_mlp_lagrangian(jax.random.key(0), 3, hidden=(16, 8), dtype=jnp.float32)
    assert [layer["W"].shape for layer in p] == [(16, 6), (8, 16), (1, 8)]
    assert all(layer["W"].dtype == jnp.float32 for layer in p)
    s = jl.neural.init_structured(jax.random.key(1), 3, hidden=(16,), n_features=6)
    assert [layer["W"].shape for layer in s["mass"]] == [(16, 6), (6, 16)]  # n(n+1)/2 = 6 entries of C
    assert [layer["W"].shape for layer in s["potential"]] == [(16, 6), (1, 16)]
    q, v = jnp.ones(3), jnp.ones(3)
    L = jl.neural.structured_lagrangian(s, features=jl.neural.angle_features)
    assert jl.neural.mlp_lagrangian(p)(q.astype(jnp.float32), v.astype(jnp.float32), 0.0).shape == ()
    assert L(q, v, 0.0).shape == () and L(q, v, 0.0).dtype == jnp.float64
    C = L.cholesky_factor(q)
    np.testing.assert_array_equal(C, jnp.tril(C))


@pytest.mark.slow
def test_structured_mass_matrix_is_spd_and_is_the_hessian_of_L():
    # M = CCᵀ + εI has eigenvalues ≥ ε at every state, and equals ∂²L/∂q̇² taken by autodiff of the scalar L
    n, eps = 3, 1e-3
    L = jl.neural.structured_lagrangian(jl.neural.init_structured(jax.random.key(2), n), eps=eps)
    qs, vs = random_states(jax.random.key(3), 64, n, jnp.float64)
    M = jax.vmap(L.mass_matrix)(qs)
    np.testing.assert_allclose(M, jnp.swapaxes(M, 1, 2), atol=1e-14)
    assert float(jnp.min(jnp.linalg.eigvalsh(M))) >= eps * (1 - 1e-9)
    np.testing.assert_allclose(jax.vmap(jl.mass_matrix(L), (0, 0, None))(qs, vs, 0.0), M, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("dtype, rtol", [(jnp.float64, 1e-10), (jnp.float32, 1e-4)])
@pytest.mark.slow
def test_structured_accelerations_match_the_lnn_formula(dtype, rtol):
    # the engine's Euler–Lagrange solve against the LNN paper's pinv formula, on random states
    n = 2
    L = jl.neural.structured_lagrangian(
        jl.neural.init_structured(jax.random.key(4), n, n_features=2 * n, dtype=dtype),
        features=jl.neural.angle_features,
    )
    qs, vs = random_states(jax.random.key(5), 256, n, dtype)
    engine = jax.jit(jax.vmap(jl.accelerations(L), (0, 0, None)))(qs, vs, jnp.zeros((), dtype))
    paper = jax.jit(jax.vmap(lambda q, v: lnn_accelerations(L, q, v)))(qs, vs)
    assert engine.dtype == dtype
    np.testing.assert_allclose(engine, paper, rtol=rtol, atol=rtol * float(jnp.max(jnp.abs(paper))))


def test_parameters_are_data_no_recompilation():
    # a new parameter value of either model reuses the compiled function
    traces = {"n": 0}

    @jax.jit
    def acc(L, q, v):
        traces["n"] += 1
        return jl.accelerations(L)(q, v, 0.0)

    q, v = jnp.array([0.1, 0.2]), jnp.array([0.3, -0.1])
    for seed in (0, 1, 2):
        acc(jl.neural.structured_lagrangian(jl.neural.init_structured(jax.random.key(seed), 2, hidden=(8,))), q, v)
    assert traces["n"] == 1


def pendulum_accelerations(q, v):
    # plane pendulum, g/l = 9.81: θ̈ = −(g/l) sin θ (the seed's equation)
    return -9.81 * jnp.sin(q)


@pytest.mark.slow
def test_structured_model_trains_on_accelerations_with_optax():
    # Adam on the mean squared error of q̈ (the LNN training objective) for a plane pendulum: the loss falls 10×
    qs, vs = random_states(jax.random.key(6), 256, 1, jnp.float64)
    target = pendulum_accelerations(qs, vs)
    params = jl.neural.init_structured(jax.random.key(7), 1, hidden=(32, 32), n_features=2)

    def loss(p):
        L = jl.neural.structured_lagrangian(p, features=jl.neural.angle_features)
        return jnp.mean((jax.vmap(jl.accelerations(L), (0, 0, None))(qs, vs, 0.0) - target) ** 2)

    opt = optax.adam(3e-3)

    @jax.jit
    def step(p, state):
        value, g = jax.value_and_grad(loss)(p)
        updates, state = opt.update(g, state)
        return optax.apply_updates(p, updates), state, value

    state = opt.init(params)
    first = float(loss(params))
    for _ in range(300):
        params, state, value = step(params, state)
    assert float(loss(params)) < 0.1 * first, (first, float(loss(params)))


@pytest.mark.slow
def test_structured_model_trains_with_fit_on_trajectories():
    # jl.fit takes the parameter pytree as it is: a harmonic oscillator (ẍ = −2x, SciPy DOP853) from trajectories
    t = np.arange(41) * 0.05
    sols = [
        solve_ivp(lambda t, y: [y[1], -2.0 * y[0]], (0, t[-1]), [x0, 0.0], t_eval=t, rtol=1e-12, atol=1e-12)
        for x0 in (0.5, 1.0)
    ]
    obs = jl.Trajectory(
        jnp.asarray(t),
        jnp.asarray(np.stack([s.y[0][:, None] for s in sols])),
        jnp.asarray(np.stack([s.y[1][:, None] for s in sols])),
    )
    p0 = jl.neural.init_structured(jax.random.key(8), 1, hidden=(4,))
    with pytest.warns(UserWarning, match="not determined by the data"):  # network weights: many null directions
        res = jl.fit(jl.neural.structured_lagrangian, p0, obs, dt=0.05, steps=40)
    assert res.optimizer == "levenberg_marquardt"  # 26 parameters
    assert res.loss < 0.01 * float(res.losses[0])
    assert jax.tree_util.tree_structure(res.params) == jax.tree_util.tree_structure(p0)
    L = jl.neural.structured_lagrangian(res.params)
    xs = jnp.linspace(-0.8, 0.8, 5)
    acc = jax.vmap(lambda x: jl.accelerations(L)(jnp.array([x]), jnp.zeros(1), 0.0)[0])(xs)
    np.testing.assert_allclose(acc, -2.0 * xs, atol=0.2)


@pytest.mark.slow
def test_mlp_accelerations_with_pinv_match_the_lnn_formula():
    # a random MLP Lagrangian (4 → 128 → 128 → 1, softplus) has an indefinite ∂²L/∂q̇²: the engine's least-squares
    # solve (solver="pinv") gives the LNN paper's accelerations, finite at every state
    key = jax.random.key(9)
    L = jl.neural.mlp_lagrangian(jl.neural.init_mlp_lagrangian(key, 2, (128, 128), dtype=jnp.float32))
    L64 = jl.neural.mlp_lagrangian(jax.tree_util.tree_map(lambda x: x.astype(jnp.float64), L.params))
    q32, v32 = random_states(jax.random.key(10), 256, 2, jnp.float32)
    q64, v64 = q32.astype(jnp.float64), v32.astype(jnp.float64)

    def both(L, q, v):
        engine = jax.jit(jax.vmap(jl.accelerations(L, solver="pinv"), (0, 0, None)))(q, v, jnp.zeros((), q.dtype))
        return engine, jax.jit(jax.vmap(lambda q, v: lnn_accelerations(L, q, v)))(q, v)

    e64, p64 = both(L64, q64, v64)
    np.testing.assert_allclose(e64, p64, rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(p64))))
    # float32: as accurate as the formula against the float64 result, and equal to it to 1e-5 where M is well
    # conditioned (where it is not, cond(M) ~ 1e4 here, both float32 routes are off by ~1e-3, alike)
    e32, p32 = both(L, q32, v32)
    assert e32.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(e32)))
    norm = np.linalg.norm(np.asarray(p64), axis=1)
    err_engine = np.linalg.norm(np.asarray(e32, np.float64) - p64, axis=1) / norm
    err_paper = np.linalg.norm(np.asarray(p32, np.float64) - p64, axis=1) / norm
    assert np.all(err_engine <= 2 * err_paper + 1e-5), np.max(err_engine - 2 * err_paper)
    cond = np.linalg.cond(np.asarray(jax.vmap(jl.mass_matrix(L64), (0, 0, None))(q64, v64, 0.0)))
    well = cond < 100
    assert well.sum() > 100
    agree = np.linalg.norm(np.asarray(e32 - p32, np.float64), axis=1) / np.linalg.norm(np.asarray(p32), axis=1)
    assert np.max(agree[well]) < 1e-5, np.max(agree[well])
