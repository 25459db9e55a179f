"""What a trial trace finds out about a user's program, remembered by the structure it was traced for.

A trial trace (``jax.eval_shape``, ``jax.make_jaxpr``: nothing runs) answers questions such as "do these forces
take an input?" or "how large is ``L``'s program?". It costs 5–15 ms, most of an eager ``simulate`` call on a
small system, and the answer is the same for every call with the same structure: so answers are kept under the
key the compiled programs are cached under (``structure_key``), in a bounded table (cleared when full).

This module sits below ``_problem`` and the backends: it knows nothing of either.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from ._pytree import partition

_FACTS: dict = {}
_FACTS_MAX = 1024


def structure_key(tree, *arrays):
    """A hashable key for ``tree`` and the shapes and dtypes of ``arrays``: ``tree``'s static part (its treedef,
    functions and ints, as ``_pytree.partition`` gives it: what the jit caches key on) with its data leaves'
    shapes and dtypes. Two trees with the same key trace to the same program: a closure over a different Python
    value is a different function object, hence a different key. ``None`` where something static is unhashable."""
    data, static = partition(tree)
    avals = tuple(None if x is None else (jnp.shape(x), jnp.result_type(x)) for x in data)
    key = (static, avals, tuple(None if a is None else (jnp.shape(a), jnp.result_type(a)) for a in arrays))
    try:
        hash(key)
    except TypeError:
        return None
    return key


def remembered(kind: str, key, compute):
    """``compute()``, remembered under ``(kind, key)`` (``key`` from ``structure_key``; ``None``: not remembered)."""
    if key is None:
        return compute()
    key = (kind, key)
    if key not in _FACTS:
        if len(_FACTS) >= _FACTS_MAX:
            _FACTS.clear()
        _FACTS[key] = compute()
    return _FACTS[key]


def _traces(f, *args) -> bool:
    """Whether ``f`` accepts these arguments: a ``TypeError`` is a call with the wrong arguments; any other error
    comes from inside ``f`` (a placeholder input of the wrong size, say), after the call itself was accepted."""
    try:
        jax.eval_shape(f, *args)
    except TypeError:
        return False
    except Exception:  # noqa: BLE001 (see the docstring: the signature matched)
        return True
    return True


def takes_input(Q: Callable, q, qdot, t, u) -> bool:
    """Whether forces ``Q`` take an input, ``Q(q, q̇, t, u)``, rather than ``Q(q, q̇, t)``: a remembered trial trace
    with the shapes of one state and one input row ``u`` (``None``: a placeholder ``(1,)``). The signature asked
    for (with ``u`` or without) is tried first; when neither traces, the answer is the one asked for."""
    return remembered("takes_input", structure_key(Q, q, qdot, u), lambda: _trial_signature(Q, q, qdot, t, u))


def _trial_signature(Q: Callable, q, qdot, t, u) -> bool:
    shape = lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x))  # noqa: E731
    q, qdot = shape(q), shape(qdot)
    t = jax.ShapeDtypeStruct((), q.dtype)
    u_like = jax.ShapeDtypeStruct((1,), q.dtype) if u is None else shape(u)
    want = u is not None
    tries = ((q, qdot, t, u_like), (q, qdot, t)) if want else ((q, qdot, t), (q, qdot, t, u_like))
    if _traces(Q, *tries[0]):
        return want
    if _traces(Q, *tries[1]):
        return not want
    return want
