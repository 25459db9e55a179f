"""Rewrite a function of small arrays as a function of their scalar entries.

``scalarize(f, *args)`` traces ``f`` to a jaxpr once and returns ``g`` that evaluates that jaxpr on nested lists of
scalars: every array of the program becomes a NumPy object array of 0-d JAX values, and ``dot_general``,
``reduce_sum``, ``cumsum``, slicing, broadcasting and the elementwise primitives act entry by entry.

Why: the engine differentiates ``L`` one scalar coordinate at a time (``jvp`` in ``q̇_j`` alone). On the original
array program every such ``jvp`` carries a dense tangent whose other entries are zeros that XLA cannot drop
(``0 · x`` is not ``0`` for ``x = inf``), and small ``dot``/``cumsum`` ops on batched arrays break XLA:CPU fusion.
On scalars, JAX's symbolic zeros skip every term that does not depend on the differentiated coordinate, and the
whole derivative is straight-line elementwise code that XLA fuses into one loop over the batch.

Primitives without an entrywise rule here (``scan``, ``custom_jvp_call``, ``gather``, …) are evaluated as they are,
on arrays stacked from the entries, so ``g`` always computes what ``f`` computes.

With ``fast_math=True`` the float64 ``sin`` and ``cos`` of traced entries are evaluated by ``_fastmath.sincos_raw``
(plain polynomial code that XLA vectorizes, where its own float64 ``sin``/``cos`` are scalar library calls), and a
``sin`` and a ``cos`` of one entry share one ``sincos_raw``. Those give NaN for ``|x| > _fastmath.FAST_RANGE``, so
the caller must check its results and redo them with ``fast_math=False`` where they are not finite.
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Callable

import jax
import jax.extend.core as jcore
import jax.numpy as jnp
import numpy as np
from jax import lax

from ._fastmath import sincos_raw

# fmt: off
_ELEMENTWISE = frozenset((
    "abs", "acos", "acosh", "add", "add_any", "and", "asin", "asinh", "atan", "atan2", "atanh", "cbrt", "ceil",
    "clamp", "conj", "convert_element_type", "copy", "copy_p", "cos", "cosh", "digamma", "div", "eq", "erf",
    "erf_inv", "erfc", "exp", "exp2", "expm1", "floor", "ge", "gt", "imag", "integer_pow", "is_finite", "le",
    "lgamma", "log", "log1p", "logistic", "lt", "max", "min", "mul", "ne", "neg", "nextafter", "not", "or", "pow",
    "real", "reduce_precision", "rem", "round", "rsqrt", "select_n", "sign", "sin", "sinh", "sqrt", "square", "sub",
    "tan", "tanh", "xor",
))
# fmt: on
_CALLS = frozenset({"jit", "pjit", "closed_call", "core_call"})
_FAST_PAIR = {"sin": 0, "cos": 1}  # the primitives fast_math evaluates, as the index into sincos_raw's pair


def _obj(shape) -> np.ndarray:
    return np.empty(shape, dtype=object)


def _split(x) -> np.ndarray:
    """An array (JAX, NumPy or Python scalar) as an object array of its 0-d entries."""
    shape = np.shape(x)
    out = _obj(shape)
    if not isinstance(x, jax.core.Tracer):
        x = np.asarray(x)  # concrete values stay constants, so XLA folds them
    for idx in np.ndindex(*shape):
        out[idx] = x[idx]
    return out


def _from_nested(e, shape) -> np.ndarray:
    """Nested lists of scalars (or one scalar for shape ``()``) as an object array of ``shape``."""
    out = _obj(shape)
    for idx in np.ndindex(*shape):
        x = e
        for i in idx:
            x = x[i]
        out[idx] = x
    return out


def _join(a: np.ndarray, aval) -> jax.Array:
    """An object array of entries back as one JAX array of ``aval``'s shape and dtype."""
    if a.shape == ():
        return jnp.asarray(a[()], dtype=aval.dtype)
    flat = [jnp.asarray(e, dtype=aval.dtype) for e in a.reshape(-1)]
    return jnp.stack(flat).reshape(a.shape)


def _map(fn, *arrays) -> np.ndarray:
    arrays = np.broadcast_arrays(*arrays)
    out = _obj(arrays[0].shape)
    for idx in np.ndindex(*out.shape):
        out[idx] = fn(*(a[idx] for a in arrays))
    return out


def _reduce(x: np.ndarray, axes, op) -> np.ndarray:
    axes = tuple(axes)
    keep = [d for d in range(x.ndim) if d not in axes]
    xt = np.transpose(x, keep + list(axes))
    xt = xt.reshape(xt.shape[: len(keep)] + (-1,))
    out = _obj(xt.shape[:-1])
    for idx in np.ndindex(*out.shape):
        out[idx] = functools.reduce(op, list(xt[idx]))
    return out


def _cumulative(x: np.ndarray, axis: int, reverse: bool, op) -> np.ndarray:
    xm = np.moveaxis(x, axis, -1)
    out = _obj(xm.shape)
    for idx in np.ndindex(*xm.shape[:-1]):
        row = list(xm[idx])
        if reverse:
            row = row[::-1]
        acc = list(row)
        for k in range(1, len(acc)):
            acc[k] = op(acc[k - 1], row[k])
        for k, a in enumerate(acc[::-1] if reverse else acc):
            out[idx + (k,)] = a
    return np.moveaxis(out, -1, axis)


def _dot_general(lhs, rhs, dimension_numbers, **_):
    (lc, rc), (lb, rb) = dimension_numbers
    lf = [d for d in range(lhs.ndim) if d not in lc and d not in lb]
    rf = [d for d in range(rhs.ndim) if d not in rc and d not in rb]
    lt = np.transpose(lhs, list(lb) + lf + list(lc))
    rt = np.transpose(rhs, list(rb) + rf + list(rc))
    nb, nlf, nrf = len(lb), len(lf), len(rf)
    bshape, lfs, rfs = lt.shape[:nb], lt.shape[nb : nb + nlf], rt.shape[nb : nb + nrf]
    lt = lt.reshape(bshape + lfs + (-1,))
    rt = rt.reshape(bshape + rfs + (-1,))
    out = _obj(bshape + lfs + rfs)
    for b in np.ndindex(*bshape):
        for i in np.ndindex(*lfs):
            for j in np.ndindex(*rfs):
                terms = [x * y for x, y in zip(lt[b + i], rt[b + j])]
                out[b + i + j] = functools.reduce(operator.add, terms)
    return out


def _broadcast_in_dim(x, shape, broadcast_dimensions, **_):
    expanded = [1] * len(shape)
    for src, dst in enumerate(broadcast_dimensions):
        expanded[dst] = x.shape[src]
    return np.array(np.broadcast_to(x.reshape(expanded), shape))


def _pad(x, value, padding_config):
    shape = tuple(lo + hi + n + max(n - 1, 0) * interior for n, (lo, hi, interior) in zip(x.shape, padding_config))
    out = _obj(shape)
    for idx in np.ndindex(*shape):
        out[idx] = value[()]
    for idx in np.ndindex(*x.shape):
        o = tuple(lo + i * (interior + 1) for i, (lo, _, interior) in zip(idx, padding_config))
        if all(0 <= k < n for k, n in zip(o, shape)):
            out[o] = x[idx]
    return out


def _concrete_ints(xs):
    vals = []
    for x in xs:
        v = x[()]
        if isinstance(v, jax.core.Tracer):
            return None
        vals.append(int(v))
    return vals


def _structural(name, invals, params):
    """Entrywise rules for the structural primitives; ``None`` where there is none."""
    x = invals[0] if invals else None
    if name == "slice":
        strides = params["strides"] or (1,) * x.ndim
        return [x[tuple(slice(a, b, s) for a, b, s in zip(params["start_indices"], params["limit_indices"], strides))]]
    if name == "squeeze":
        return [np.squeeze(x, axis=tuple(params["dimensions"]))]
    if name == "reshape" and params.get("dimensions") is None:
        return [x.reshape(params["new_sizes"])]
    if name == "broadcast_in_dim":
        return [_broadcast_in_dim(x, params["shape"], params["broadcast_dimensions"])]
    if name == "concatenate":
        return [np.concatenate(invals, axis=params["dimension"])]
    if name == "stack":
        return [np.stack(invals, axis=params["axis"])]
    if name == "transpose":
        return [np.transpose(x, params["permutation"])]
    if name == "rev":
        return [np.flip(x, axis=tuple(params["dimensions"]))]
    if name == "pad":
        return [_pad(x, invals[1], params["padding_config"])]
    if name == "split":
        cuts = np.cumsum(params["sizes"])[:-1]
        return list(np.split(x, cuts, axis=params["axis"]))
    if name == "dot_general":
        return [_dot_general(invals[0], invals[1], params["dimension_numbers"])]
    if name in ("reduce_sum", "reduce_max", "reduce_min", "reduce_prod"):
        op = {"reduce_sum": operator.add, "reduce_max": lax.max, "reduce_min": lax.min, "reduce_prod": operator.mul}
        return [_reduce(x, params["axes"], op[name])]
    if name in ("cumsum", "cumprod", "cummax", "cummin"):
        op = {"cumsum": operator.add, "cumprod": operator.mul, "cummax": lax.max, "cummin": lax.min}[name]
        return [_cumulative(x, params["axis"], params["reverse"], op)]
    if name == "dynamic_slice":
        start = _concrete_ints(invals[1:])
        if start is None:
            return None
        start = [min(max(s, 0), n - k) for s, n, k in zip(start, x.shape, params["slice_sizes"])]
        return [x[tuple(slice(s, s + k) for s, k in zip(start, params["slice_sizes"]))]]
    return None


def _fast_trig(pairs: dict, index: int, x):
    """``sincos_raw(x)[index]``, with one ``sincos_raw`` per entry object in ``pairs`` (``id(x) -> (x, pair)``)."""
    if not isinstance(x, jax.core.Tracer):
        return (lax.sin, lax.cos)[index](x)  # a constant: exact, and XLA folds it
    hit = pairs.get(id(x))
    if hit is None:
        hit = pairs[id(x)] = (x, sincos_raw(x))  # holding x keeps its id from being reused during the evaluation
    return hit[1][index]


def _eval(jaxpr, consts, args, pairs=None):
    """Evaluate ``jaxpr`` on object arrays of entries; ``pairs`` (a dict) turns on ``fast_math`` for sin and cos."""
    env = {}

    def read(v):
        if isinstance(v, jcore.Literal):
            return _split(v.val)
        return env[v]

    for v, c in zip(jaxpr.constvars, consts):
        env[v] = _split(c)
    for v, a in zip(jaxpr.invars, args):
        env[v] = a
    for eqn in jaxpr.eqns:
        invals = [read(v) for v in eqn.invars]
        name = eqn.primitive.name
        outs = None
        if (
            pairs is not None
            and name in _FAST_PAIR
            and eqn.invars[0].aval.dtype in (np.float64, np.float32)
            and eqn.params.get("accuracy") is None
        ):
            outs = [_map(functools.partial(_fast_trig, pairs, _FAST_PAIR[name]), *invals)]
        elif name in _ELEMENTWISE:
            outs = [_map(functools.partial(eqn.primitive.bind, **eqn.params), *invals)]
        elif name in _CALLS and "jaxpr" in eqn.params:
            closed = eqn.params["jaxpr"]
            outs = _eval(closed.jaxpr, closed.consts, invals, pairs)
        else:
            outs = _structural(name, invals, eqn.params)
        if outs is None:
            # no entrywise rule: evaluate the primitive on arrays, as jax.core.eval_jaxpr does
            arrays = [_join(a, v.aval) for a, v in zip(invals, eqn.invars)]
            with eqn.ctx.manager:
                res = eqn.primitive.bind(*arrays, **eqn.primitive.get_bind_params(eqn.params))
            outs = [_split(r) for r in (res if eqn.primitive.multiple_results else [res])]
        for v, o in zip(eqn.outvars, outs):
            if not isinstance(v, jcore.DropVar):
                env[v] = o
    return [read(v) for v in jaxpr.outvars]


def scalarize(f: Callable, *args, fast_math: bool = False) -> Callable:
    """``g`` with ``g(*entries) == f(*args)`` entry by entry, traced at the shapes and dtypes of ``args``.

    Each argument of ``g`` is a nested list (or object array) of scalars with the shape of the matching argument
    of ``f``; ``g`` returns the outputs of ``f`` the same way (a list of object arrays, one per output leaf).
    Values that ``f`` closes over (parameters, even when they are tracers of an outer ``jit``) are taken as they
    were at tracing time.

    ``fast_math=True`` evaluates the float64 ``sin``/``cos`` of traced entries by ``_fastmath.sincos_raw``: within
    1 ulp, the same derivatives of every order, one polynomial pair for a ``sin`` and a ``cos`` of one entry, and
    NaN where ``|x| > _fastmath.FAST_RANGE`` (or ``x`` is NaN or ±inf), for the caller to redo without it.
    """
    closed = jax.make_jaxpr(f)(*args)

    shapes = [np.shape(a) for a in args]

    def g(*entries):
        return _eval(
            closed.jaxpr,
            closed.consts,
            [_from_nested(e, s) for e, s in zip(entries, shapes)],
            {} if fast_math else None,
        )

    return g
