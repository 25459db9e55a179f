"""``jl.neural``: neural-network Lagrangians in plain JAX, as pytrees that ``jl.fit``, optax and every ``jl``
function take.

Two models of an unknown ``L(q, q̇)`` with ``n`` coordinates:

- ``mlp_lagrangian``: a general MLP ``L = f_θ(φ(q), q̇)`` (Lagrangian Neural Networks, Cranmer et al. 2020). Its
  mass matrix ``M = ∂²L/∂q̇²`` is whatever the network makes it: a freshly initialised network is indefinite almost
  everywhere, so its accelerations need the least-squares solve of the LNN paper,
  ``q̈ = pinv(∇²_q̇ L)(∇_q L − ∇_q∇_q̇ L q̇)`` (``jl.accelerations(L, solver="pinv")``).
- ``structured_lagrangian``: ``L = ½ q̇ᵀ M(q) q̇ − V(q)`` with ``M(q) = C(q) C(q)ᵀ + εI``, ``C`` lower triangular
  from a network with a softplus diagonal (always symmetric positive definite, as in Deep Lagrangian Networks,
  Lutter et al. 2019), and ``V`` from a second network. Every solver works for it, the fast Cholesky default
  included.

``φ`` is an optional feature map of the coordinates (for angles, ``angle_features``: ``(cos q, sin q)``, so that
the model is periodic). Parameters are plain pytrees (lists and dicts of arrays) made by the ``init_*`` functions
from a ``jax.random`` key; the Lagrangians are registered dataclasses whose only data is the parameter pytree, so a
new parameter value never recompiles. No framework (flax, equinox) is needed: an MLP is three lines of ``jnp``.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "MLPLagrangian",
    "StructuredLagrangian",
    "angle_features",
    "init_mlp",
    "init_mlp_lagrangian",
    "init_structured",
    "mlp",
    "mlp_lagrangian",
    "structured_lagrangian",
]


def init_mlp(key: jax.Array, sizes: Sequence[int], *, dtype=None) -> list[dict[str, jax.Array]]:
    """Parameters of an MLP with layer widths ``sizes = (d_in, h_1, ..., d_out)``: a list of
    ``{"W": (d_out, d_in), "b": (d_out,)}``, with LeCun-normal weights ``W ~ N(0, 1/d_in)`` and zero biases.
    ``dtype`` defaults to JAX's default float (float32, or float64 under x64)."""
    sizes = tuple(sizes)
    if len(sizes) < 2 or not all(_positive_int(d) for d in sizes):
        raise ValueError(
            f"init_mlp: sizes must be (d_in, h_1, ..., d_out), at least two positive integers, got {sizes!r}"
        )
    dtype = jnp.result_type(float) if dtype is None else dtype
    keys = jax.random.split(key, len(sizes) - 1)
    return [
        {
            "W": jax.random.normal(k, (d_out, d_in), dtype) / jnp.sqrt(jnp.asarray(d_in, dtype)),
            "b": jnp.zeros((d_out,), dtype),
        }
        for k, d_in, d_out in zip(keys, sizes[:-1], sizes[1:])
    ]


def _positive_int(d) -> bool:
    return isinstance(d, (int, np.integer)) and not isinstance(d, bool) and d >= 1


def _check_sizes(name: str, n, hidden, n_features) -> int:
    """``n_features`` (``n`` by default) after checking ``n``, ``hidden`` and it: positive integers all."""
    if not _positive_int(n):
        raise ValueError(f"{name}: n (the number of coordinates) must be an integer >= 1, got {n!r}")
    hidden = tuple(hidden)
    if not all(_positive_int(h) for h in hidden):
        raise ValueError(f"{name}: hidden must be layer widths, integers >= 1, got {hidden!r}")
    n_features = n if n_features is None else n_features
    if not _positive_int(n_features):
        raise ValueError(f"{name}: n_features must be an integer >= 1, got {n_features!r}")
    return int(n_features)


def _check_input(name: str, first_layer, size: int, what: str) -> None:
    """A network's first layer takes inputs of its own width: a model built for other ``n`` is refused by name
    (the shapes are static, so this holds under ``jit`` too) rather than as a raw ``dot_general`` error."""
    d_in = first_layer["W"].shape[-1]
    if d_in != size:
        raise ValueError(
            f"{name}: the network takes inputs of size {d_in}, but {what} has size {size}: were the parameters "
            "made for another number of coordinates n (or another feature map)?"
        )


def mlp(params: list[dict[str, jax.Array]], x: jax.Array, activation: Callable = jax.nn.softplus) -> jax.Array:
    """``(d_in,) -> (d_out,)``: ``W_k σ(… σ(W_1 x + b_1) …) + b_k``, linear last layer."""
    for layer in params[:-1]:
        x = activation(layer["W"] @ x + layer["b"])
    return params[-1]["W"] @ x + params[-1]["b"]


def angle_features(q: jax.Array) -> jax.Array:
    """``(n,) -> (2n,)``: ``(cos q, sin q)``, a periodic input for coordinates that are angles."""
    return jnp.concatenate([jnp.cos(q), jnp.sin(q)])


def _features(features: Callable | None, q: jax.Array) -> jax.Array:
    return q if features is None else features(q)


@functools.partial(jax.tree_util.register_dataclass, data_fields=["params"], meta_fields=["activation", "features"])
@dataclasses.dataclass(frozen=True)
class MLPLagrangian:
    """``L(q, q̇, t) = f_θ(φ(q), q̇)``, a scalar MLP of the features of ``q`` and of ``q̇`` (``t`` is not used).

    params: from ``init_mlp_lagrangian``; activation: a smooth activation (``L`` is differentiated twice, so not
    ReLU); features: ``φ`` or ``None`` for ``φ(q) = q``.
    """

    params: Any
    activation: Callable = jax.nn.softplus
    features: Callable | None = None

    def __call__(self, q: jax.Array, qdot: jax.Array, t=0.0) -> jax.Array:
        x = jnp.concatenate([_features(self.features, q), qdot])
        _check_input("mlp_lagrangian", self.params[0], x.shape[0], f"(φ(q), q̇) for q of shape {jnp.shape(q)}")
        return mlp(self.params, x, self.activation)[0]


@functools.partial(
    jax.tree_util.register_dataclass, data_fields=["params"], meta_fields=["eps", "activation", "features"]
)
@dataclasses.dataclass(frozen=True)
class StructuredLagrangian:
    """``L(q, q̇, t) = ½ q̇ᵀ M(q) q̇ − V(q)``, ``M(q) = C(q) C(q)ᵀ + εI`` (``t`` is not used).

    ``C(q)`` is lower triangular, its ``n(n+1)/2`` entries from ``mlp(params["mass"], φ(q))`` (row by row), with
    ``softplus`` on the diagonal: ``M`` is symmetric positive definite for every ``q`` and every parameter value,
    with eigenvalues ``≥ ε``. ``V(q) = mlp(params["potential"], φ(q))``.
    """

    params: Any
    eps: float = 1e-3
    activation: Callable = jax.nn.softplus
    features: Callable | None = None

    def cholesky_factor(self, q: jax.Array) -> jax.Array:
        """``(n,) -> (n, n)``, the lower-triangular ``C(q)``."""
        n = q.shape[-1]
        phi = _features(self.features, q)
        _check_input("structured_lagrangian", self.params["mass"][0], phi.shape[0], f"φ(q) for q of shape {q.shape}")
        width = self.params["mass"][-1]["W"].shape[0]
        if width != n * (n + 1) // 2:
            raise ValueError(
                f"structured_lagrangian: the mass network gives {width} entries of C(q), but q of shape {q.shape} "
                f"needs n(n+1)/2 = {n * (n + 1) // 2}: were the parameters made for another n?"
            )
        entries = mlp(self.params["mass"], phi, self.activation)
        rows, cols = jnp.tril_indices(n)
        entries = jnp.where(rows == cols, jax.nn.softplus(entries), entries)
        return jnp.zeros((n, n), entries.dtype).at[rows, cols].set(entries)

    def mass_matrix(self, q: jax.Array) -> jax.Array:
        """``(n,) -> (n, n)``, ``M(q) = C Cᵀ + εI``."""
        C = self.cholesky_factor(q)
        return C @ C.T + self.eps * jnp.eye(q.shape[-1], dtype=C.dtype)

    def potential(self, q: jax.Array) -> jax.Array:
        """``(n,) -> ()``, ``V(q)``."""
        return mlp(self.params["potential"], _features(self.features, q), self.activation)[0]

    def __call__(self, q: jax.Array, qdot: jax.Array, t=0.0) -> jax.Array:
        # ½ q̇ᵀ(CCᵀ + εI)q̇ = ½(|Cᵀq̇|² + ε|q̇|²): no (n, n) product needed
        u = self.cholesky_factor(q).T @ qdot
        return 0.5 * (u @ u + self.eps * (qdot @ qdot)) - self.potential(q)


def init_mlp_lagrangian(
    key: jax.Array, n: int, hidden: Sequence[int] = (128, 128), *, n_features: int | None = None, dtype=None
) -> list[dict[str, jax.Array]]:
    """Parameters of ``mlp_lagrangian`` for ``n`` coordinates: an MLP ``(n_features + n) → hidden → 1``, where
    ``n_features`` is the size of ``φ(q)`` (``n`` without features, ``2n`` with ``angle_features``)."""
    n_features = _check_sizes("init_mlp_lagrangian", n, hidden, n_features)
    return init_mlp(key, (n_features + n, *hidden, 1), dtype=dtype)


def mlp_lagrangian(
    params: Any, *, activation: Callable = jax.nn.softplus, features: Callable | None = None
) -> MLPLagrangian:
    """The general neural Lagrangian ``L = f_θ(φ(q), q̇)`` of Cranmer et al. (2020); see ``MLPLagrangian``.

    Its ``∂²L/∂q̇²`` need not be positive definite (nor invertible): simulate and fit it with ``solver="pinv"``."""
    return MLPLagrangian(params, activation, features)


def init_structured(
    key: jax.Array, n: int, hidden: Sequence[int] = (64, 64), *, n_features: int | None = None, dtype=None
) -> dict[str, list[dict[str, jax.Array]]]:
    """Parameters of ``structured_lagrangian`` for ``n`` coordinates: ``{"mass": MLP n_features → hidden →
    n(n+1)/2, "potential": MLP n_features → hidden → 1}``, ``n_features`` as in ``init_mlp_lagrangian``.

    The mass network starts near ``C = I`` (``M ≈ (1 + ε) I``): its last layer is scaled by 0.1 and its diagonal
    biases are ``softplus⁻¹(1)``. A plain random start gives ``C`` entries near zero, so ``M ≈ εI`` and
    accelerations of order ``1/ε``, a loss many orders of magnitude off that Adam then spends its steps undoing.
    """
    n_features = _check_sizes("init_structured", n, hidden, n_features)
    k_mass, k_pot = jax.random.split(key)
    mass = init_mlp(k_mass, (n_features, *hidden, n * (n + 1) // 2), dtype=dtype)
    rows, cols = jnp.tril_indices(n)
    last = mass[-1]
    mass[-1] = {
        "W": 0.1 * last["W"],
        "b": jnp.where(rows == cols, jnp.log(jnp.expm1(1.0)), 0.0).astype(last["b"].dtype),
    }
    return {"mass": mass, "potential": init_mlp(k_pot, (n_features, *hidden, 1), dtype=dtype)}


def structured_lagrangian(
    params: Any, *, eps: float = 1e-3, activation: Callable = jax.nn.softplus, features: Callable | None = None
) -> StructuredLagrangian:
    """``L = ½ q̇ᵀ (C Cᵀ + εI) q̇ − V(q)`` with networks for ``C(q)`` and ``V(q)``; see ``StructuredLagrangian``.
    Always symmetric positive definite, so the default Cholesky solve applies."""
    return StructuredLagrangian(params, eps, activation, features)
