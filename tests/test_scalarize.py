"""``scalarize``: the entry-by-entry evaluation of a jaxpr computes what the function computes, values and
derivatives, under ``jit`` and ``vmap``, for the primitives Lagrangians use (and by fallback for the others)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxlagrange._scalarize import scalarize


def _f(q, v, t):
    a = jnp.stack([q[0], q[1] * 2])
    b = jnp.dot(v, v) + jnp.sum(v**2) + jnp.linalg.norm(q) + jnp.cumsum(q)[-1]
    c = jnp.where(q[0] > 0, q[0], -q[0]) + jnp.array([1.0, 2.0]) @ a
    d = jnp.concatenate([q, v])[3] + jnp.max(q) + q[jnp.array(1)] + jnp.arctan2(q[0], q[1])
    e = jnp.outer(q, v).T @ jnp.arange(2.0) + jnp.pad(q, (1, 2))[1:3] + jnp.flip(jnp.cumsum(v[::-1]))
    w = jnp.prod(jnp.broadcast_to(q, (2, 2)), axis=0) + jnp.reshape(jnp.outer(v, q), (4,))[1:3]
    # softplus is a custom_jvp: no entrywise rule, evaluated on stacked arrays
    return b + c + d + t * jnp.exp(-(q[0] ** 3)) + jnp.sum(e * jnp.tanh(q)) + jnp.sum(w) + jax.nn.softplus(q[0])


def _g(q, v, t):
    g = scalarize(_f, q, v, t)
    return g([q[0], q[1]], [v[0], v[1]], t)[0][()]


def test_scalarized_values_and_gradients_match():
    # same scalar value and the same gradient (reverse mode through the rewritten program), batched and jitted
    rng = np.random.default_rng(0)
    Q, V = jnp.asarray(rng.normal(size=(5, 2))), jnp.asarray(rng.normal(size=(5, 2)))
    t = jnp.asarray(0.3)
    got = jax.jit(jax.vmap(lambda q, v: _g(q, v, t)))(Q, V)
    ref = jax.jit(jax.vmap(lambda q, v: _f(q, v, t)))(Q, V)
    np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-14)
    dgot = jax.jit(jax.vmap(jax.grad(lambda q, v: _g(q, v, t), argnums=(0, 1))))(Q, V)
    dref = jax.jit(jax.vmap(jax.grad(lambda q, v: _f(q, v, t), argnums=(0, 1))))(Q, V)
    for a, b in zip(dgot, dref):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-13, atol=1e-13)


def test_scalarized_closes_over_traced_parameters():
    # parameters that are tracers of an outer jit (a Partial's data) enter as traced constants, not baked values
    def L(p, q):
        return p["k"] * jnp.dot(q, q) + jnp.sum(p["m"] * q)

    @jax.jit
    def via_entries(p, q):
        g = scalarize(lambda x: L(p, x), q)
        return g([q[0], q[1], q[2]])[0][()]

    q = jnp.asarray([0.1, -0.4, 2.0])
    for k in (1.0, 3.0):
        p = {"k": jnp.asarray(k), "m": jnp.asarray([1.0, 2.0, 3.0])}
        np.testing.assert_allclose(float(via_entries(p, q)), float(L(p, q)), rtol=1e-15)


def test_fast_math_evaluates_a_sin_cos_pair_once():
    # fast_math replaces every float64 sin/cos of a traced entry by the polynomial pair (a custom_jvp function), one
    # pair per entry: sin and cos of q0 share one, cos q1 has its own, and sin of the constant 2 stays exact
    def f(q):
        return jnp.sin(q[0]) * jnp.cos(q[0]) + jnp.cos(q[1]) + jnp.sin(2.0) * q[1]

    q = jnp.asarray([0.3, -1.2])
    for fast, pairs, trig in ((True, 2, 1), (False, 0, 4)):
        g = scalarize(f, q, fast_math=fast)
        h = functools.partial(lambda g, q: g([q[0], q[1]])[0][()], g)
        names = [e.primitive.name for e in jax.make_jaxpr(h)(q).jaxpr.eqns]
        assert names.count("custom_jvp_call") == pairs
        assert names.count("sin") + names.count("cos") == trig
        np.testing.assert_allclose(float(h(q)), float(f(q)), rtol=1e-15)
