"""One backend per representation of the Euler–Lagrange terms ``M q̈ = f``.

Notation as in the seed: ``M = ∂²L/∂q̇∂q̇`` and ``f = ∂L/∂q − (∂²L/∂q̇∂q) q̇ − ∂²L/∂q̇∂t + Q``; with holonomic
constraints ``C(q, t) = 0`` (and velocity constraints ``D``), ``M q̈ = f + Aᵀλ`` and ``A q̈ + b = 0``.

- ``entries``: scalar entries of the scalarized ``L``, one fused loop over the batch (``_entries``);
- ``arrays``: autodiff of ``L`` on ``(n,)`` arrays;
- ``tree``: a Lagrangian that carries its own terms (a ``jl.multibody`` tree's Newton–Euler/CRBA pass) and, for
  large trees, its own forward dynamics (the articulated-body algorithm).

Every backend answers the same interface (``base.Backend``); ``_route`` picks one per problem and ``Problem``
carries it, so the shared code (``_dynamics``, ``_constraints``, the integrators) never asks which one it runs on.
Adding a backend is one module here and one row in ``_route``'s table.
"""

from .base import Backend as Backend
