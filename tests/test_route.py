"""The route table (``jaxlagrange/_route.py``): the documented decisions for the documented workloads, and every
route computing the same trajectory and gradient. Oracle for the latter: the routes against each other (they are
different programs: scalar entries or arrays, XLA's or polynomial sin/cos, struct-of-arrays or rows, recomputed or
stored reverse passes) and against central finite differences of the double pendulum with a torque ``A sin t``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import double_pendulum
from jax.tree_util import Partial

import jaxlagrange as jl
from jaxlagrange import _route, _simulate
from jaxlagrange._route import Workload, decide

# the double pendulum's Lagrangian: 9 scalar operations' worth of program, well inside the entry budget
DP = dict(n=2, state_bytes=32, size=30, trig=True)


def test_one_trajectory_forward_runs_on_entries_without_the_polynomials():
    r = decide(Workload(batch=1, steps=1000, save_every=1, **DP))
    assert (r.route, r.fast_math, r.columns, r.staged) == ("entries", False, False, False)


def test_a_large_batch_gets_polynomials_columns_and_staging():
    r = decide(Workload(batch=4096, steps=1000, save_every=1000, **DP))
    assert (r.route, r.fast_math, r.columns, r.staged) == ("entries", True, True, True)


def test_no_polynomials_without_trig_or_under_vmap():
    assert not decide(Workload(batch=4096, steps=10, save_every=1, **{**DP, "trig": False})).fast_math
    assert not decide(Workload(batch=4096, steps=10, save_every=1, batched=True, **DP)).fast_math


def test_one_trajectory_under_grad_recomputes_each_step_in_one_flat_scan_on_arrays_for_a_lookup():
    r = decide(Workload(batch=1, steps=300, save_every=1, reverse=True, **DP))  # no lookup: √ segments
    assert (r.route, r.fast_math, r.remat) == ("entries", False, True) and r.block is not None
    r = decide(Workload(batch=1, steps=300, save_every=1, reverse=True, lookup=True, **DP))
    assert (r.route, r.fast_math, r.block, r.chunk, r.remat) == ("arrays", False, None, None, True)
    # a large batch keeps the entry route and the polynomials under grad (4× faster than arrays at 4096)
    r = decide(Workload(batch=4096, steps=1000, save_every=1000, reverse=True, **DP))
    assert (r.route, r.fast_math, r.columns) == ("entries", True, True)
    # asking for the polynomials brings the entry route along
    r = decide(Workload(batch=4096, steps=300, save_every=1, reverse=True, **DP), fast_math=True)
    assert (r.route, r.fast_math) == ("entries", True)


def test_long_or_wide_runs_take_sqrt_segments():
    # 10⁵ steps of 64 trajectories carry 205 MB of states: √steps segments instead
    r = decide(Workload(batch=64, steps=100_000, save_every=1, reverse=True, **DP))
    assert r.remat and r.block is not None and 150 <= r.block <= 632
    r = decide(Workload(batch=64, steps=100_000, save_every=100_000, reverse=True, **DP))
    assert r.remat and r.chunk is not None and 150 <= r.chunk <= 632
    assert decide(Workload(batch=1, steps=300, save_every=1, **DP), checkpoint=True).block is not None
    r = decide(Workload(batch=1, steps=300, save_every=1, **DP), checkpoint=False)
    assert (r.block, r.chunk, r.remat) == (None, None, False)


def test_large_systems_take_arrays():
    assert decide(Workload(batch=1, steps=10, save_every=1, n=8, state_bytes=128)).route == "arrays"
    assert decide(Workload(batch=1, steps=10, save_every=1, n=4, state_bytes=64, size=400)).route == "arrays"


def _torque(a, q, qdot, t):
    return jnp.stack([a * jnp.sin(t), 0.0 * t])


def _final(a, q0, **options):
    tr = jl.simulate(double_pendulum, q0, jnp.zeros_like(q0), dt=1e-2, steps=40, forces=Partial(_torque, a), **options)
    return jnp.sum(tr.q[..., -1, :] ** 2) + jnp.sum(tr.qdot[..., -1, :] ** 2)


@pytest.mark.parametrize("route", ["entries", "arrays"])
@pytest.mark.parametrize("fast_math", [True, False])
@pytest.mark.slow
def test_every_route_gives_the_same_trajectory(route, fast_math, monkeypatch):
    q0 = jnp.array([[1.0, -0.5], [0.3, 0.2], [-0.7, 1.1]])
    ref = jl.simulate(double_pendulum, q0, jnp.zeros_like(q0), dt=1e-2, steps=40, forces=Partial(_torque, 0.4))
    monkeypatch.setitem(_simulate._FORCED, "route", route)
    tr = jl.simulate(
        double_pendulum, q0, jnp.zeros_like(q0), dt=1e-2, steps=40, forces=Partial(_torque, 0.4), fast_math=fast_math
    )
    np.testing.assert_allclose(tr.q, ref.q, rtol=0, atol=1e-12)


@pytest.mark.slow
def test_every_reverse_plan_gives_the_same_gradient():
    # the default (arrays, each step recomputed in a flat scan) against central differences, and the other plans
    # (√ segments, every step stored) against it (the polynomials under grad: tests/test_fast_loop.py)
    q0 = jnp.array([1.0, -0.5])
    grad = jax.jit(jax.grad(_final, argnums=(0, 1)), static_argnames=("fast_math", "checkpoint"))
    g = grad(0.4, q0)
    h = 1e-6
    np.testing.assert_allclose(g[0], (_final(0.4 + h, q0) - _final(0.4 - h, q0)) / (2 * h), rtol=1e-6)
    for options in ({"checkpoint": True}, {"checkpoint": False}):
        for a, b in zip(grad(0.4, q0, **options), g):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)


@pytest.mark.slow
def test_simulate_asks_the_table_with_the_transform_it_runs_under(monkeypatch):
    seen = []
    real = _route.decide

    def spy(w, **kw):
        seen.append(w)
        return real(w, **kw)

    monkeypatch.setattr(_route, "decide", spy)

    def final(k):  # a harmonic oscillator of stiffness k, a few steps: only the decision is looked at
        L = Partial(lambda k, q, v, t: 0.5 * v @ v - 0.5 * k * q @ q, k)
        return jl.simulate(L, jnp.ones(1), jnp.zeros(1), dt=0.1, steps=3).q[-1, 0]

    final(1.0)
    jax.grad(final)(1.0)
    jax.jacfwd(final)(1.0)
    jax.vmap(final)(jnp.array([1.0, 2.0]))
    assert [(w.reverse, w.batched) for w in seen] == [(False, False), (True, False), (False, False), (False, True)]


def test_a_table_looked_up_by_t_takes_arrays_for_a_small_batch_under_reverse_mode_only():
    assert decide(Workload(batch=1, steps=3000, save_every=1, lookup=True, reverse=True, **DP)).route == "arrays"
    # forward, the lookup's cost is a gather: entries stay faster
    assert decide(Workload(batch=1, steps=3000, save_every=1, lookup=True, **DP)).route == "entries"
    r = decide(Workload(batch=64, steps=1000, save_every=1, lookup=True, reverse=True, **DP))
    assert (r.route, r.fast_math) == ("entries", True)


def test_constrained_runs_take_sqrt_segments_under_reverse_mode_only():
    w = dict(batch=1, steps=1000, save_every=1000, constrained=True, **DP)
    r = decide(Workload(reverse=True, **w))
    assert r.remat and r.chunk is not None and 15 <= r.chunk <= 63
    r = decide(Workload(**w))  # forward: one flat scan
    assert (r.block, r.chunk) == (None, None)


def test_each_route_names_its_backend_and_the_problem_carries_it():
    # the table's routes by name, a Lagrangian that carries its own terms (and forward dynamics) on the array route,
    # and a clear refusal of a route that does not exist
    from jaxlagrange._backends import arrays, entries, tree
    from jaxlagrange._problem import make_problem

    class Own:  # a Lagrangian with its own Euler–Lagrange terms, as a multibody tree has
        def __call__(self, q, v, t):
            return 0.5 * v @ v

        euler_lagrange_terms = staticmethod(lambda q, v, t: (jnp.eye(q.shape[0]), jnp.zeros_like(q)))

    class OwnDynamics(Own):
        forward_dynamics = staticmethod(lambda q, v, t, Q: Q)

    plain = lambda q, v, t: 0.5 * v @ v  # noqa: E731
    assert _route.backend("entries", plain) is entries.ENTRIES
    assert _route.backend("arrays", plain) is arrays.ARRAYS
    assert _route.backend("arrays", Own()) is tree.TREE
    assert _route.backend("arrays", jl.System(OwnDynamics())) is tree.ARTICULATED
    assert _route.backend("entries", Own()) is entries.ENTRIES  # forced: the entry route traces L itself
    assert _route.backend("auto", plain) is None
    with pytest.raises(ValueError, match="unknown route 'scalar'"):
        _route.backend("scalar", plain)
    q = jnp.ones(2)
    problem = make_problem(Own()).routed(q, q, 0.0)
    assert (problem.backend, problem.route) == (tree.TREE, "arrays")
    assert make_problem(plain).routed(q, q, 0.0).backend is entries.ENTRIES
    # the backend is static: equal problems share one treedef, so one compiled program
    assert jax.tree_util.tree_structure(problem) == jax.tree_util.tree_structure(problem.replace(route="arrays"))
    np.testing.assert_allclose(jl.accelerations(OwnDynamics())(q, q, 0.0), jnp.zeros(2))


def test_the_articulated_body_route_needs_a_batch():
    # ABA's q̈ serves a tree from _ARTICULATED_MIN_BATCH trajectories per device on; below, CRBA and a solve (the
    # same M q̈ = f + Q): the backend follows the workload's batch, and both give the same accelerations
    from jaxlagrange._backends import tree
    from jaxlagrange._problem import make_problem

    one = decide(Workload(batch=1, steps=100, save_every=1, **DP))
    many = decide(Workload(batch=_route._ARTICULATED_MIN_BATCH, steps=100, save_every=1, **DP))
    assert (one.articulated, many.articulated) == (False, True)
    traced = []

    def aba(q, v, t, Q):
        traced.append(q.shape)
        return (Q - q) / 2.0

    class Own:
        def __call__(self, q, v, t):  # L = q̇·q̇ − ½ q·q: M = 2 I, f = −q
            return v @ v - 0.5 * q @ q

        euler_lagrange_terms = staticmethod(lambda q, v, t: (2.0 * jnp.eye(q.shape[0]), -q))
        forward_dynamics = staticmethod(aba)

    p = make_problem(Own())
    assert p.replace(route="arrays", articulated=False).backend is tree.TREE
    assert p.replace(route="arrays", articulated=True).backend is tree.ARTICULATED
    q = jnp.array([0.3, -0.2])
    runs = {}
    for b in (1, _route._ARTICULATED_MIN_BATCH):
        traced.clear()
        runs[b] = jl.simulate(Own(), jnp.broadcast_to(q, (b, 2)), jnp.zeros((b, 2)), dt=0.01, steps=10, devices=False)
        assert bool(traced) == (b >= _route._ARTICULATED_MIN_BATCH), b
    a, b = runs.values()
    np.testing.assert_allclose(a.q[0], b.q[0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(a.q[0, -1], q * np.cos(0.1 / np.sqrt(2)), rtol=0, atol=1e-9)  # q̈ = −q/2
