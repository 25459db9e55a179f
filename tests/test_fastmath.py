"""``_fastmath``: the polynomial float64 sin/cos against NumPy's libm (values within 1 ulp, special values as
``jnp.sin``/``jnp.cos``), its derivatives against the closed forms ``sin' = cos``, ``cos' = −sin`` to every order
the engine takes, and the scalarized Lagrangians with ``fast_math`` against the same programs with XLA's trig."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxlagrange import _fastmath as fm
from jaxlagrange import systems
from jaxlagrange._scalarize import scalarize

B = fm.FAST_RANGE


def _ulps(got, ref):
    """``|got − ref|`` in units of the spacing of doubles at ``ref`` (NumPy's libm value)."""
    return np.abs(np.asarray(got) - ref) / np.spacing(np.abs(ref))


_raw = jax.jit(fm.sincos_raw)
_safe = jax.jit(fm.sincos)


def _max_ulps(x):
    """Max ulp error of (sin, cos) of the raw and the safe variant against NumPy, and whether both variants agree."""
    s, c = _raw(x)
    s2, c2 = _safe(x)
    same = np.array_equal(np.asarray(s), np.asarray(s2)) and np.array_equal(np.asarray(c), np.asarray(c2))
    return float(_ulps(s, np.sin(x)).max()), float(_ulps(c, np.cos(x)).max()), same


def _points(seed: int, n: int = 2_500_000) -> list:
    """4 n points over the claimed range: uniform on |r| ≤ π/4 (kernel alone), on [−50, 50] (typical angles), on
    [−B, B] (large reductions), and log-uniform magnitudes 10⁻⁸ … B of either sign."""
    rng = np.random.default_rng(seed)
    return [
        rng.uniform(-np.pi / 4, np.pi / 4, n),
        rng.uniform(-50, 50, n),
        rng.uniform(-B, B, n),
        rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-8, np.log10(B), n),
    ]


def test_within_one_ulp_of_numpy_on_1e7_points():
    for x in _points(1):
        us, uc, same = _max_ulps(x)
        assert us <= 1.0 and uc <= 1.0, (x.min(), x.max(), us, uc)
        assert same, "safe and raw variants differ inside the fast range"


def test_nearest_doubles_to_every_multiple_of_half_pi():
    # the hardest arguments for the reduction: the doubles nearest to k π/2 for every k up to B·2/π (and their
    # neighbours), where sin or cos is as small as 1e-18 and any error in r shows in full
    k = np.arange(1, int(B * 2 / np.pi), dtype=np.float64)
    x = k * fm._P1 + k * fm._P2  # within an ulp of k π/2; the exact nearest double is this one or a neighbour
    x = np.concatenate([x, np.nextafter(x, 0), np.nextafter(x, np.inf)])
    x = np.concatenate([x, -x[::7]])
    us, uc, _ = _max_ulps(x)
    assert us <= 1.0 and uc <= 1.0, (us, uc)


def _same(a, b):
    """Equal values, NaN in the same places, and the same sign of zero."""
    a, b = np.asarray(a), np.asarray(b)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.signbit(a[a == 0]), np.signbit(b[b == 0]))


def test_special_values_as_jnp():
    # NaN, ±inf, ±0, subnormals, tiny, and beyond the fast range: exactly what jnp.sin/jnp.cos give
    x = np.array(
        [np.nan, np.inf, -np.inf, 0.0, -0.0, 5e-324, -5e-324, 1e-310, -1e-300, 2.0**-27, -(2.0**-26)]
        + [np.nextafter(B, np.inf), -np.nextafter(B, np.inf), 1e7, -3e9, 1e300, -np.finfo(np.float64).max]
    )
    s, c = _safe(x)
    _same(s, jnp.sin(x))
    _same(c, jnp.cos(x))
    assert np.signbit(np.asarray(_raw(x)[0])[4]), "sin(−0.0) is −0.0 in the raw variant too"


def test_multiples_of_half_pi_and_the_edge_of_the_range():
    # fl(k π/2) for small k (sin, cos of order 1e-16 there) and the largest arguments of the fast path, against NumPy
    x = np.concatenate([np.arange(-16, 17) * (np.pi / 2), [B, -B, np.nextafter(B, 0), B - 0.5, -(B - np.pi)]])
    us, uc, same = _max_ulps(x)
    assert us <= 1.0 and uc <= 1.0 and same


def test_raw_variant_is_nan_beyond_the_range():
    # the contract of the batch-level fallback: NaN for |x| > B, NaN and ±inf, finite everywhere inside
    x = jnp.asarray([np.nextafter(B, np.inf), -1.5 * B, 1e300, np.inf, -np.inf, np.nan])
    s, c = _raw(x)
    assert np.all(np.isnan(s)) and np.all(np.isnan(c))
    inside = jnp.asarray([B, -B, 0.0, 123.4])
    assert np.all(np.isfinite(np.asarray(_raw(inside))))
    # NaN propagates into the derivative too, so a NaN state after a step flags that step whatever the order
    assert np.isnan(float(jax.grad(fm.sin_raw)(2 * B)))


@pytest.mark.parametrize("variant", ["raw", "safe"])
def test_derivatives_are_the_closed_forms(variant):
    # sin' = cos, sin'' = −sin, sin''' = −cos, sin'''' = sin (and cos' = −sin, ...) to 1 ulp of NumPy, via grad of
    # grad under vmap, and jvp of the pair; each derivative is the same fast pair, so the errors stay at 1 ulp
    sin, cos, sincos = (fm.sin_raw, fm.cos_raw, fm.sincos_raw) if variant == "raw" else (fm.sin, fm.cos, fm.sincos)
    x = np.random.default_rng(2).uniform(-30, 30, 20_000)
    d = sin
    expected = [np.cos(x), -np.sin(x), -np.cos(x), np.sin(x)]
    for order, ref in enumerate(expected, 1):
        d = jax.grad(d)
        assert _ulps(jax.jit(jax.vmap(d))(x), ref).max() <= 1.0, order
    d = cos
    for order, ref in enumerate([-np.sin(x), -np.cos(x), np.sin(x)], 1):
        d = jax.grad(d)
        assert _ulps(jax.jit(jax.vmap(d))(x), ref).max() <= 1.0, order
    dx = np.random.default_rng(3).normal(size=x.shape)
    (s, c), (ds, dc) = jax.jit(lambda x, dx: jax.jvp(sincos, (x,), (dx,)))(x, dx)
    np.testing.assert_allclose(
        ds, np.cos(x) * dx, rtol=2.0**-51, atol=0
    )  # 1 ulp in the pair, half an ulp in the product
    np.testing.assert_allclose(
        dc, -np.sin(x) * dx, rtol=2.0**-51, atol=0
    )  # 1 ulp in the pair, half an ulp in the product


@pytest.mark.slow
def test_float32_within_one_ulp_of_the_correctly_rounded_value():
    # float32 has its own kernels (reduction in float64, FreeBSD's float polynomials in float32). Oracle: NumPy's
    # float64 sin/cos rounded to float32, i.e. the correctly rounded value to within double rounding; 10⁷ points
    # over the claimed range (NumPy's own float32 sin is itself up to 1 ulp off this reference)
    for x in _points(3):
        x = x.astype(np.float32)
        x64 = x.astype(np.float64)
        for variant in (_raw, _safe):
            s, c = variant(x)
            assert s.dtype == c.dtype == np.float32
            for got, ref in ((s, np.sin(x64)), (c, np.cos(x64))):
                assert _ulps(np.asarray(got, np.float64), ref.astype(np.float32)).max() <= 1.0
    # the special values behave as jnp.sin/jnp.cos: NaN, ±inf, ±0, a float32 subnormal, beyond the range
    special = jnp.array([0.0, -0.0, np.nan, np.inf, -np.inf, 1e-30, -1e-40, 2e6, -3e7], jnp.float32)
    s, c = _safe(special)
    np.testing.assert_array_equal(np.signbit(s), np.signbit(jnp.sin(special)))
    np.testing.assert_allclose(s, jnp.sin(special), rtol=2e-7, atol=0)
    np.testing.assert_allclose(c, jnp.cos(special), rtol=2e-7, atol=0)


def test_other_dtypes_use_jnp():
    # float16 and bfloat16 have no fast path: the result is jnp.sin/jnp.cos, bit for bit, in the input's dtype
    for dtype in (jnp.float16, jnp.bfloat16):
        x = jnp.linspace(-10, 10, 101, dtype=dtype)
        for fast, ref in ((fm.sin, jnp.sin), (fm.cos, jnp.cos), (fm.sin_raw, jnp.sin), (fm.cos_raw, jnp.cos)):
            y = fast(x)
            assert y.dtype == dtype
            np.testing.assert_array_equal(y, ref(x))


def test_fallback_redoes_the_step_exactly_where_the_fast_path_is_nan():
    # one RK-like update x + h sin x of a batch: with every |x| ≤ B the fast step's result, bit for bit; with one
    # entry beyond B the exact (jnp.sin) step's result for the whole batch, bit for bit, and finite
    fast = lambda x: x + 0.1 * fm.sin_raw(x)
    exact = lambda x: x + 0.1 * jnp.sin(x)
    plain = fm.with_fallback(fast, exact)
    step = jax.jit(plain)
    x = np.random.default_rng(6).uniform(-10, 10, 1000)
    np.testing.assert_array_equal(step(x), jax.jit(fast)(x))
    x[17] = 3 * B
    got = step(x)
    np.testing.assert_array_equal(got, jax.jit(exact)(x))
    assert np.all(np.isfinite(got))
    # the exact branch sits under a cond, so the common case does not run it
    assert "cond" in {e.primitive.name for e in jax.make_jaxpr(plain)(x).jaxpr.eqns}


# --- scalarize(..., fast_math=True): the engine's route through L ----------------------------------------------


def _lagrangians():
    cat = systems.catalog()
    dp, ch = cat["double_pendulum"](), cat["chain"](N=5)
    rng = np.random.default_rng(4)
    return [
        (dp, rng.uniform(-3, 3, (64, 2)), rng.uniform(-2, 2, (64, 2))),
        (ch, rng.uniform(-3, 3, (64, 5)), rng.uniform(-2, 2, (64, 5))),
    ]


@pytest.mark.parametrize("index", [0, 1], ids=["double_pendulum", "chain"])
@pytest.mark.slow
def test_scalarized_lagrangian_fast_math_matches(index):
    # L, and its 1st, 2nd and 3rd directional derivatives (the orders the engine takes: momenta, mass matrix, the
    # time derivative of the mass matrix) with fast sin/cos agree with XLA's sin/cos to 1e-14, batched and jitted
    L, Q, V = _lagrangians()[index]
    n = Q.shape[1]
    t = jnp.asarray(0.0)

    def via(fast):
        def f(q, v, dq, dv):
            g = scalarize(L, q, v, t, fast_math=fast)
            h = lambda q, v: g(list(q), list(v), t)[0][()]
            d1 = lambda q, v: jax.jvp(h, (q, v), (dq, dv))[1]
            d2 = lambda q, v: jax.jvp(d1, (q, v), (dq, dv))[1]
            d3 = lambda q, v: jax.jvp(d2, (q, v), (dq, dv))[1]
            return jnp.stack([h(q, v), d1(q, v), d2(q, v), d3(q, v)])

        return jax.jit(jax.vmap(f))

    rng = np.random.default_rng(5)
    dQ, dV = rng.normal(size=(64, n)), rng.normal(size=(64, n))
    fast, exact = via(True)(Q, V, dQ, dV), via(False)(Q, V, dQ, dV)
    ref = jax.vmap(lambda q, v: L(q, v, t))(Q, V)
    np.testing.assert_allclose(exact[:, 0], ref, rtol=1e-14)
    scale = np.max(np.abs(np.asarray(exact)), axis=0)  # relative to each order's size over the batch
    np.testing.assert_array_less(np.max(np.abs(np.asarray(fast - exact)), axis=0), 1e-14 * scale)
