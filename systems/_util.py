"""Helpers shared by the catalog modules: parameter checks and initial-state arrays."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def _is_concrete(x) -> bool:
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


def param(system: str, name: str, value, *, positive: bool = False, nonzero: bool = False):
    """A physical parameter as data: Python numbers become floats (ints would be static and recompile);
    arrays and tracers pass through, so a factory also works inside ``jit``/``grad`` (e.g. as a ``jl.fit`` model).

    Value checks run only on concrete values.
    """
    if isinstance(value, bool):
        # bad input is a ValueError throughout the project, type errors included
        raise ValueError(f"{system}: parameter {name} must be a number, got {value!r}")  # noqa: TRY004
    if isinstance(value, (int, float, np.integer, np.floating)):
        value = float(value)
    if _is_concrete(value):
        v = np.asarray(value)
        if v.shape != () or not np.issubdtype(v.dtype, np.number):
            raise ValueError(f"{system}: parameter {name} must be a real scalar, got {value!r}")
        if not np.isfinite(v):
            raise ValueError(f"{system}: parameter {name} must be finite, got {value!r}")
        if positive and not v > 0:
            raise ValueError(f"{system}: parameter {name} must be positive, got {value!r}")
        if nonzero and v == 0:
            raise ValueError(f"{system}: parameter {name} must be nonzero, got {value!r}")
    return value


def params_tuple(system: str, name: str, values, n: int | None = None, *, positive: bool = False) -> tuple:
    """A per-body parameter (one value per planet, per link) as a tuple of scalars, each one data."""
    if np.ndim(values) == 0 and not isinstance(values, (tuple, list)):
        if n is None:
            raise ValueError(f"{system}: parameter {name} must be a sequence, got {values!r}")
        values = (values,) * n
    values = tuple(values)
    if n is not None and len(values) != n:
        raise ValueError(f"{system}: parameter {name} must have {n} values, got {len(values)}")
    if not values:
        raise ValueError(f"{system}: parameter {name} must have at least one value")
    return tuple(param(system, f"{name}[{i}]", v, positive=positive) for i, v in enumerate(values))


def vec(*xs) -> jax.Array:
    """``(len(xs),)`` array in the default float dtype (float64 when x64 is on)."""
    dtype = jnp.result_type(float)
    return jnp.stack([jnp.asarray(x, dtype=dtype) for x in xs])


def state(system: str, name: str, value, n: int) -> jax.Array:
    """A user-given initial ``q0``/``qdot0`` of shape ``(n,)``."""
    arr = jnp.asarray(value, dtype=jnp.result_type(float))
    if arr.shape != (n,):
        raise ValueError(f"{system}: {name} must have shape ({n},), got {arr.shape}")
    return arr
