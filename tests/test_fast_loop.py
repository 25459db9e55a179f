"""The fast float64 sin/cos inside the integration loop (``simulate(fast_math=...)``): the same trajectories as XLA's
sin/cos to rounding, an exact redo of any step where an argument leaves the polynomials' range, and results that
do not depend on the batch size. Oracle: the same run with ``fast_math=False`` and the hand-derived double
pendulum equations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import double_pendulum, double_pendulum_eom

import jaxlagrange as jl

pytestmark = pytest.mark.timeout(300)


def _states(B):
    return jnp.stack([jnp.array([1.0, -0.5]) + 0.01 * i for i in range(B)]), jnp.zeros((B, 2))


@pytest.mark.slow
def test_fast_and_exact_agree_to_rounding():
    q0, v0 = _states(24)
    fast = jl.simulate(double_pendulum, q0, v0, dt=1e-2, steps=200, fast_math=True)
    exact = jl.simulate(double_pendulum, q0, v0, dt=1e-2, steps=200, fast_math=False)
    np.testing.assert_allclose(fast.q, exact.q, rtol=0, atol=1e-11)  # 200 chaotic-ish steps amplify 1-ulp trig
    # and the accelerations along the run are the closed form's
    a = jax.vmap(jl.accelerations(double_pendulum), (0, 0, None))(fast.q[:, -1], fast.qdot[:, -1], 0.0)
    np.testing.assert_allclose(a, jax.vmap(double_pendulum_eom)(fast.q[:, -1], fast.qdot[:, -1]), atol=1e-11)


def test_out_of_range_argument_is_redone_exactly():
    # L = ½v² + cos(q + 10⁷): sin/cos arguments beyond the polynomials' range 10⁶ every step; the batch-level
    # redo must give exactly the fast_math=False run, and nothing is flagged
    L = lambda q, v, t: 0.5 * v @ v + jnp.cos(q[0] + 1e7)
    q0, v0 = jnp.array([[0.3], [0.1]]), jnp.zeros((2, 1))
    fast = jl.simulate(L, q0, v0, dt=1e-2, steps=50, fast_math=True)
    exact = jl.simulate(L, q0, v0, dt=1e-2, steps=50, fast_math=False)
    assert np.asarray(fast.ok).all()
    np.testing.assert_array_equal(np.asarray(fast.q), np.asarray(exact.q))


@pytest.mark.slow
def test_trajectory_does_not_depend_on_batch_size():
    # each trajectory's bits are the same whether it runs alone, in a batch of 19 or of 48
    q0, v0 = _states(48)
    ref = jl.simulate(double_pendulum, q0, v0, dt=1e-2, steps=60, fast_math=True)
    for B in (1, 19, 37):
        tr = jl.simulate(double_pendulum, q0[:B], v0[:B], dt=1e-2, steps=60, fast_math=True)
        np.testing.assert_array_equal(np.asarray(tr.q), np.asarray(ref.q[:B]))


@pytest.mark.slow
def test_gradient_through_the_fast_loop():
    # reverse mode through the cond-guarded fast step, against central differences
    def f(l2):
        L = lambda q, v, t: double_pendulum(q, v, t, l2=l2)
        return jl.simulate(L, jnp.array([1.0, -0.5]), jnp.zeros(2), dt=1e-2, steps=50, fast_math=True).q[-1, 1]

    h = 1e-6
    np.testing.assert_allclose(jax.grad(f)(1.1), (f(1.1 + h) - f(1.1 - h)) / (2 * h), rtol=1e-6)


def test_staged_evaluation_is_the_same_equations():
    # the staged q̈ (``_motion._staged``: a conditional that is only a compilation boundary) is the closed form's
    # at a finite t, and NaN (a flagged step) at a non-finite one
    from jaxlagrange._motion import solve
    from jaxlagrange._problem import make_problem

    problem = make_problem(double_pendulum, None, None, None, "cholesky")
    q, v = jnp.array([0.7, -1.2]), jnp.array([0.3, 0.9])
    problem = problem.routed(q, v, jnp.zeros(())).replace(staged=True, fast_math=True)
    a, lam = jax.jit(lambda q, v, t: solve(problem, q, v, t))(q, v, jnp.asarray(0.5))
    assert lam is None
    np.testing.assert_allclose(a, double_pendulum_eom(q, v), rtol=1e-13)
    bad, _ = jax.jit(lambda q, v, t: solve(problem, q, v, t))(q, v, jnp.asarray(jnp.nan))
    assert np.isnan(np.asarray(bad)).all()
