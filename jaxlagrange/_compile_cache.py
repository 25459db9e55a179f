"""Compiled programs of ``jl.fit`` kept across calls, keyed on what they compute, not on which Python objects
built them.

``jax.jit`` caches on the identity of the function it wraps, and ``jl.fit`` builds its residual functions as
closures over ``model`` on every call: without this cache, a second fit of the same model to new data would
compile its Jacobian again (7 s on the cart-pole, a minute on a robot arm), and so would a fit through a fresh
``lambda p: jl.System(...)`` that builds the same system.

The key is the traced program itself: the jaxpr of the function on the given arguments (every operation with its
static parameters, the shapes and dtypes of inputs, intermediates and outputs), the pytree structures of the
arguments and of the result, and the values of the constants the program captured (arrays a model closes over),
by a hash of their bytes. Two calls with equal keys run the same computation, so the compiled executable of the
first serves the second. Tracing is repeated on every call (it is cheap beside compiling); a model whose trace
differs (another structure, other static fields, another code path, other captured constants, other shapes)
compiles anew. A program that holds a Python callback names it by identity, so two different callbacks never
share an entry. The cache holds the last ``_SIZE`` programs.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict

import jax
import numpy as np

_SIZE = 32
_CACHE: OrderedDict = OrderedDict()


def _digest(c) -> tuple:
    a = np.asarray(c)
    return (a.shape, str(a.dtype), hashlib.sha1(np.ascontiguousarray(a).tobytes()).hexdigest())


def key(traced) -> tuple:
    """The cache key of a ``jax.jit(...).trace(...)`` result (module docstring)."""
    closed = traced.jaxpr
    return (
        str(closed.jaxpr),
        tuple(_digest(c) for c in closed.consts),
        str(traced.in_tree),
        str(jax.tree_util.tree_structure(traced.out_info)),
    )


def _signature(args) -> tuple:
    leaves, tree = jax.tree_util.tree_flatten(args)
    return tree, tuple((np.shape(x), str(getattr(x, "dtype", type(x))), getattr(x, "weak_type", None)) for x in leaves)


def compiled(fn, *args):
    """The compiled executable of ``jax.jit(fn)`` on arguments like ``args``, shared by every function that traces
    to the same program."""
    traced = jax.jit(fn).trace(*args)
    k = key(traced)
    exe = _CACHE.get(k)
    if exe is None:
        exe = traced.lower().compile()
        _CACHE[k] = exe
        if len(_CACHE) > _SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(k)
    return exe


def cached(fn):
    """``fn`` compiled through ``compiled``: traced at the first call (and again only for arguments of other
    shapes or dtypes), so that the calls of one fit's loop do not trace again."""
    last = {}

    def run(*args):
        sig = _signature(args)
        if last.get("sig") != sig:
            last["sig"], last["exe"] = sig, compiled(fn, *args)
        return last["exe"](*args)

    return run
