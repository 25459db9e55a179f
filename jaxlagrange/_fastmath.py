"""Fast float64 ``sin``/``cos`` in plain ``jnp``: range reduction by π/2 and the fdlibm kernel polynomials.

Why our own: XLA:CPU's float64 ``sin`` and ``cos`` cost about 10–17 ns each (they stay calls of the ``llvm.sin``/
``llvm.cos`` intrinsics, not inline polynomials like its ``exp``), and they dominate the engine's hot loop. The
functions here are straight-line elementwise ``jnp`` code that XLA fuses and vectorizes with the rest of the loop:
about 3 ns for a ``sincos`` pair on a 4·10⁶ array. A hand-written double-pendulum RK4 loop (batch 4096, a struct
of arrays) runs at 20–25 M steps/s with them against about 5 with ``jnp.sin``/``jnp.cos`` (11.9 against 2.3 on the
same machine under a load of 7; ``benchmarks/run.py``). They pay only where XLA vectorizes the loop: a fusion
that holds a ``concatenate`` (a ``jnp.stack`` inside the step) is emitted as scalar code, where the polynomials cost
more than the library call (the engine's loop with ``fast_math`` as it stands: 1.8 against 2.8 M steps/s).

The method (fdlibm's ``__ieee754_rem_pio2`` medium case and ``__kernel_sin``/``__kernel_cos``, Sun Microsystems 1993,
in the FreeBSD msun form), for ``a = |x|``:

- ``k = round(a · 2/π)`` and ``r = a − k π/2`` by Cody–Waite with π/2 split into three parts ``P1 + P2 + P2t``
  (π/2 to 1·10⁻³⁷). ``P1`` and ``P2`` carry 33 significant bits, so ``k·P1`` and ``k·P2`` are exact while
  ``k < 2²⁰``, and the rounding of ``(a − k P1) − k P2`` is recovered exactly, so that ``r`` is a double-double
  ``y₀ + y₁`` good to about ``k · 10⁻³⁷``. Near a multiple of π/2, where ``sin`` or ``cos`` is as small as
  6·10⁻¹⁹ (at x = 45.55…), that still leaves the result within 1 ulp of NumPy at the nearest doubles to every
  multiple (and their neighbours) with ``k < 2²⁰``, measured once; the tests repeat it up to ``FAST_RANGE``. A
  fourth part (fdlibm's third iteration) would cut that error to k · 10⁻⁴⁸, at 8 % more time in the loop.
- on ``|r| ≤ π/4``: ``sin r ≈ r + r³ (S1 + r² S2 + … + r¹⁰ S6)`` (degree 13) and
  ``cos r ≈ 1 − r²/2 + r⁴ (C1 + … + r¹⁰ C6)`` (degree 14), both with the tail ``y₁`` folded in;
- the quadrant ``k mod 4`` swaps and negates the pair, and ``sin x = sign(x) sin a``; below ``|x| = 2⁻²⁶``,
  ``sin x = x``, which keeps ``sin(−0) = −0`` and the subnormals that XLA:CPU's arithmetic flushes to zero.

The fast path claims ``|x| ≤ FAST_RANGE = 10⁶`` (``k ≤ 636 620 < 2²⁰``, so every product above stays exact), where it
is within 1 ulp of NumPy (``tests/test_fastmath.py`` measures 10⁷ random points and the nearest double to every
multiple of π/2 up to ``FAST_RANGE``).

Two variants, for two callers:

- ``sincos_raw``/``sin_raw``/``cos_raw`` give NaN for ``|x| > FAST_RANGE``, NaN and ±inf. They are for the
  integration loop: one ``any(isnan(state))`` per step over the whole batch tells that some element needs the exact
  path, and that step alone is redone with ``jnp.sin``/``jnp.cos`` under ``lax.cond``, so that the common case never
  computes both paths (a ``where`` under ``vmap`` would). ``with_fallback(fast_step, exact_step)`` is that check.
- ``sincos``/``sin``/``cos`` are drop-in replacements for ``jnp.sin``/``jnp.cos``: the fast path on
  ``|x| ≤ FAST_RANGE``, ``jnp.sin``/``jnp.cos`` elsewhere (NaN, ±inf and −0.0 behave as there). The exact path runs
  under a ``lax.cond`` on the whole argument array, so it costs nothing when no entry needs it. Under ``vmap`` of
  per-element code the condition is batched and both paths run: use the raw variant and a batch-level check there.

Both are ``jax.custom_jvp`` functions with ``d sin = cos dx``, ``d cos = −sin dx`` evaluated by the same pair, so
derivatives of every order are exact to rounding and a ``sin``/``cos`` pair of one argument is evaluated once.
float32 has its own path (``_fast_pair32``: the reduction in float64, FreeBSD's float kernels in float32, within 1 ulp
of the correctly rounded value), used when ``jax_enable_x64`` is on (without it float64 does not exist, and float32
goes to ``jnp.sin``/``jnp.cos``): XLA:CPU's float32 ``sin`` is a library call too, about half the cost of
float64's. Other dtypes go to ``jnp.sin``/``jnp.cos``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import lax

FAST_RANGE = 1e6
"""``|x|`` up to which the fast path is within 1 ulp (``k = round(|x| 2/π) < 2²⁰`` keeps the reduction exact)."""

# π/2 = P1 + P2 + P2t (fdlibm's pio2_1, pio2_2, pio2_2t); 2/π rounded
_INV_PIO2 = float.fromhex("0x1.45f306dc9c883p-1")
_P1 = float.fromhex("0x1.921fb54400000p+0")
_P2 = float.fromhex("0x1.0b4611a600000p-34")
_P2T = float.fromhex("0x1.3198a2e037073p-69")
_TINY = 2.0**-26  # below it sin x rounds to x; also keeps sin(−0) = −0 and subnormals, which XLA:CPU flushes

# fdlibm __kernel_sin: sin r = r + r³ (S1 + r² S2 + ... + r¹⁰ S6), |error| < 2^-58.78 on |r| ≤ π/4
_S1 = -1.66666666666666324348e-01
_S2 = 8.33333333332248946124e-03
_S3 = -1.98412698298579493134e-04
_S4 = 2.75573137070700676789e-06
_S5 = -2.50507602534068634195e-08
_S6 = 1.58969099521155010221e-10
# fdlibm __kernel_cos: cos r = 1 − r²/2 + r⁴ (C1 + r² C2 + ... + r¹⁰ C6), |error| < 2^-58 on |r| ≤ π/4
_C1 = 4.16666666666666019037e-02
_C2 = -1.38888888888741095749e-03
_C3 = 2.48015872894767294178e-05
_C4 = -2.75573143513906633035e-07
_C5 = 2.08757232129817482790e-09
_C6 = -1.13596475577881948265e-11


def _reduce(a):
    """``(k, y0, y1)`` with ``a − k π/2 = y0 + y1`` (double-double), ``k = round(a 2/π)``, for ``0 ≤ a < 2²⁰ π/2``."""
    k = jnp.round(a * _INV_PIO2)
    r1 = a - k * _P1  # exact: k·P1 is exact and within a factor 2 of a (Sterbenz)
    w = k * _P2  # exact
    r2 = r1 - w
    tail = k * _P2T - ((r1 - r2) - w)  # (r1 − r2) − w is the rounding of r2, exactly (Fast2Sum, |r1| ≥ |w|)
    y0 = r2 - tail
    y1 = (r2 - y0) - tail
    return k, y0, y1


def _kernels(y0, y1):
    """fdlibm's ``__kernel_sin(y0, y1)`` and ``__kernel_cos(y0, y1)`` on ``|y0 + y1| ≤ π/4`` (FreeBSD msun form)."""
    z = y0 * y0
    w = z * z
    rs = _S2 + z * (_S3 + z * _S4) + z * w * (_S5 + z * _S6)
    v = z * y0
    s = y0 - ((z * (0.5 * y1 - v * rs) - y1) - v * _S1)
    rc = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    one_hz = 1.0 - hz
    # the correction ((1 − (1 − hz)) − hz) restores the rounding of 1 − hz: < 1 ulp without a split of hz
    c = one_hz + (((1.0 - one_hz) - hz) + (z * rc - y0 * y1))
    return s, c


def _quadrant(x, a, k, s, c, tiny):
    """``(sin x, cos x)`` from the kernels' ``s, c`` at ``r = a − k π/2``, ``a = |x|``: the quadrant ``k mod 4``
    swaps and negates the pair, ``sin x = sign(x) sin a``, and below ``tiny`` ``sin x = x``."""
    n = k.astype(jnp.int32)  # k mod 4 picks the quadrant; NaN/huge k convert to anything, s and c are NaN there
    odd = (n & 1) == 1
    sin_a = jnp.where(odd, c, s)
    cos_a = jnp.where(odd, s, c)
    sin_a = jnp.where((n & 2) == 2, -sin_a, sin_a)
    cos_a = jnp.where(((n + 1) & 2) == 2, -cos_a, cos_a)
    return jnp.where(a < tiny, x, jnp.copysign(jnp.ones((), x.dtype), x) * sin_a), cos_a


# jit: traced once per shape, so that the many calls of nested jvps (each rule calls the pair again) stage one
# call each instead of the whole polynomial; XLA inlines the calls, at no cost in the compiled loop
@jax.jit
def _fast_pair64(x):
    """The float64 fast path: ``(sin x, cos x)`` for ``|x| ≤ FAST_RANGE``; meaningless beyond, NaN for NaN, ±inf."""
    a = jnp.abs(x)
    k, y0, y1 = _reduce(a)
    s, c = _kernels(y0, y1)
    return _quadrant(x, a, k, s, c, _TINY)


# FreeBSD msun's float kernels (k_sinf.c, k_cosf.c): sin r ≈ r + r³ (S1 + r² S2 + r⁴ S3 + r⁶ S4), cos r ≈ 1 − r²/2
# + r⁴ (C1 + r² C2 + r⁴ C3), |error| < 2⁻³⁷ on |r| ≤ π/4 (C0 = −0.4999999973 of k_cosf is taken as −½: 3·10⁻⁹ r²)
_S1F, _S2F = -0.166666666416265235595, 0.0083333293858894631756
_S3F, _S4F = -0.000198393348360966317347, 2.7183114939898219064e-06
_C1F, _C2F, _C3F = 0.0416666233237390631894, -0.00138867637746099294692, 2.43904487962774090654e-05
_TINY32 = 2.0**-12  # below it sin x rounds to x in float32


@jax.jit
def _fast_pair32(x):
    """The float32 fast path, for ``|x| ≤ FAST_RANGE``: the reduction in float64 (two parts of π/2 leave an error
    far below float32's), ``r`` carried into float32 as ``r₀ + r₁``, the float kernels in float32 with the tail
    ``r₁`` folded in as in the float64 kernels. Measured within 0.86 ulp of the exact value (so within 1 ulp of
    the correctly rounded float32, ``tests/test_fastmath.py``)."""
    f32 = jnp.float32
    a = jnp.abs(x)
    a64 = a.astype(jnp.float64)
    k = jnp.round(a64 * _INV_PIO2)
    r64 = (a64 - k * _P1) - k * (_P2 + _P2T)
    r0 = r64.astype(f32)
    r1 = (r64 - r0.astype(jnp.float64)).astype(f32)
    z = r0 * r0
    s = r0 + (r1 + r0 * z * (f32(_S1F) + z * (f32(_S2F) + z * (f32(_S3F) + z * f32(_S4F)))))
    hz = f32(0.5) * z
    w = f32(1.0) - hz
    c = w + (((f32(1.0) - w) - hz) + (z * z * (f32(_C1F) + z * (f32(_C2F) + z * f32(_C3F))) - r0 * r1))
    return _quadrant(x, a, k, s, c, _TINY32)


def has_fast_path(dtype) -> bool:
    """Whether ``sin``/``cos`` of this dtype take the polynomial path: float64, and float32 when x64 is on."""
    dtype = jnp.dtype(dtype)
    # float32's reduction runs in float64, so float64 must exist (jax_enable_x64, which this library only reads)
    return dtype == jnp.float64 or (dtype == jnp.float32 and jax.config.jax_enable_x64)


def _fast_pair(x):
    """The fast path of ``x``'s dtype (float64 or float32)."""
    return _fast_pair64(x) if x.dtype == jnp.float64 else _fast_pair32(x)


@jax.custom_jvp
def sincos_raw(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(sin x, cos x)`` by the fast path for float64 ``|x| ≤ FAST_RANGE``; NaN for larger ``|x|``, NaN and ±inf.

    ``x`` any shape; both outputs have its shape and dtype. float32 has its own kernels (with x64 on); other dtypes
    go to ``jnp.sin``/``jnp.cos``.
    Derivatives: ``d(sin x) = cos x dx``, ``d(cos x) = −sin x dx``, by this same function (all orders).
    """
    x = jnp.asarray(x)
    if not has_fast_path(x.dtype):
        return jnp.sin(x), jnp.cos(x)
    return _raw_pair(x)


@jax.jit
def _raw_pair(x):
    s, c = _fast_pair(x)
    inside = jnp.abs(x) <= FAST_RANGE  # False for NaN
    return jnp.where(inside, s, jnp.nan), jnp.where(inside, c, jnp.nan)


@jax.custom_jvp
def sincos(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(sin x, cos x)``: the fast path on ``|x| ≤ FAST_RANGE``, ``jnp.sin``/``jnp.cos`` elsewhere.

    ``x`` any shape; both outputs have its shape and dtype. Values agree with ``jnp.sin``/``jnp.cos`` to 1 ulp, and
    exactly for NaN, ±inf, ±0 and ``|x| > FAST_RANGE``. The exact path runs (under ``lax.cond``) only when some entry
    of ``x`` needs it. Derivatives: ``d(sin x) = cos x dx``, ``d(cos x) = −sin x dx``, by this same function.
    """
    x = jnp.asarray(x)
    if not has_fast_path(x.dtype):
        return jnp.sin(x), jnp.cos(x)
    s, c = _fast_pair(x)
    outside = ~(jnp.abs(x) <= FAST_RANGE)  # True for NaN too

    def exact(sc):
        s, c = sc
        return jnp.where(outside, jnp.sin(x), s), jnp.where(outside, jnp.cos(x), c)

    return lax.cond(jnp.any(outside), exact, lambda sc: sc, (s, c))


def _sincos_jvp(fn, primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = fn(x)
    return (s, c), (c * dx, -s * dx)


sincos_raw.defjvp(lambda p, t: _sincos_jvp(sincos_raw, p, t))
sincos.defjvp(lambda p, t: _sincos_jvp(sincos, p, t))


def sin(x: jax.Array) -> jax.Array:
    """``sin x`` as ``sincos(x)[0]``: fast on ``|x| ≤ FAST_RANGE``, ``jnp.sin`` elsewhere. ``x`` any shape."""
    return sincos(x)[0]


def cos(x: jax.Array) -> jax.Array:
    """``cos x`` as ``sincos(x)[1]``: fast on ``|x| ≤ FAST_RANGE``, ``jnp.cos`` elsewhere. ``x`` any shape."""
    return sincos(x)[1]


def sin_raw(x: jax.Array) -> jax.Array:
    """``sin x`` as ``sincos_raw(x)[0]``: NaN for ``|x| > FAST_RANGE``, NaN and ±inf. ``x`` any shape."""
    return sincos_raw(x)[0]


def cos_raw(x: jax.Array) -> jax.Array:
    """``cos x`` as ``sincos_raw(x)[1]``: NaN for ``|x| > FAST_RANGE``, NaN and ±inf. ``x`` any shape."""
    return sincos_raw(x)[1]


def with_fallback(fast: Callable, exact: Callable) -> Callable:
    """``step(*args)``: ``fast(*args)`` where all its floating-point outputs are finite, else ``exact(*args)``.

    For a step over the whole batch, with ``fast`` built on the raw variant (NaN beyond ``FAST_RANGE``) and
    ``exact`` on ``jnp.sin``/``jnp.cos``: the check is one reduction over the batch, and ``exact`` runs, under
    ``lax.cond``, only in the steps that need it. A NaN hidden by a comparison (``where(sin x > 0, …)``) is not
    seen. Under ``vmap`` of a per-element step the condition is batched and both run on every step.
    """

    def step(*args):
        out = fast(*args)
        leaves = [x for x in jax.tree_util.tree_leaves(out) if jnp.issubdtype(jnp.result_type(x), jnp.inexact)]
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves])) if leaves else True
        return lax.cond(finite, lambda: out, lambda: exact(*args))

    return step
