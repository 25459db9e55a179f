"""Splitting callables into data (array leaves) and structure (everything else).

A Lagrangian may be a pytree (``jax.tree_util.Partial``, a dataclass, an equinox Module, ``jl.System``). Its array
leaves, and Python floats, are *data*: they are passed to jitted code as arguments, so a new parameter value never
recompiles. Everything else (functions, ints, strings, the tree structure) is *static* and keys the compile cache.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np


def _is_data(leaf: Any) -> bool:
    # Python ints and bools stay static: they are often sizes or switches that shape the computation.
    return isinstance(leaf, (jax.Array, np.ndarray, np.generic, float, complex)) and not isinstance(leaf, bool)


def partition(tree: Any) -> tuple[list, tuple]:
    """Split ``tree`` into (data leaves, hashable static description)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    data = [leaf if _is_data(leaf) else None for leaf in leaves]
    static = tuple(None if _is_data(leaf) else leaf for leaf in leaves)
    return data, (treedef, static)


def combine(data: list, static: tuple) -> Any:
    treedef, static_leaves = static
    leaves = [d if s is None else s for d, s in zip(data, static_leaves)]
    return jax.tree_util.tree_unflatten(treedef, leaves)


def is_tracer(*xs: Any) -> bool:
    """True when any leaf of ``xs`` is an abstract tracer (value checks must then be skipped)."""
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(xs))


def is_batched(*xs: Any) -> bool:
    """True when a leaf of ``xs`` is a ``vmap`` tracer, or a ``jvp``/``linearize`` tracer whose primal is one:
    values that an outer ``vmap`` batches (a ``jvp`` tangent batched by ``jacfwd`` does not count)."""
    # JAX has no public way to ask; the private class is looked up defensively, and without it nothing counts
    # as batched (the callers then only lose speed, never correctness)
    try:
        from jax._src.interpreters.batching import BatchTracer
    except ImportError:  # pragma: no cover
        return False

    def batched(x) -> bool:
        while isinstance(x, jax.core.Tracer):
            if isinstance(x, BatchTracer):
                return True
            x = getattr(x, "primal", None)
        return False

    return any(batched(leaf) for leaf in jax.tree_util.tree_leaves(xs))


def is_reverse(*xs: Any) -> bool:
    """True when a leaf of ``xs`` is traced for reverse mode (``grad``, ``vjp``: a ``linearize`` tracer, or one
    whose primal is); ``jvp`` and ``jacfwd`` trace forward mode and do not count."""
    # as in is_batched: a private class, looked up defensively (without it, nothing counts as reverse)
    try:
        from jax._src.interpreters.ad import LinearizeTracer
    except ImportError:  # pragma: no cover
        return False

    def reverse(x) -> bool:
        while isinstance(x, jax.core.Tracer):
            if isinstance(x, LinearizeTracer):
                return True
            # a jvp tracer's primal, or the value a vmap tracer batches
            x = getattr(x, "primal", getattr(x, "val", None))
        return False

    return any(reverse(leaf) for leaf in jax.tree_util.tree_leaves(xs))
