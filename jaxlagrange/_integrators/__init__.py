"""The fixed-step integrators, one module per method, and their registry (the names ``simulate`` accepts)."""

from .base import AbstractIntegrator as AbstractIntegrator
from .rk4 import RK4 as RK4
from .variational import Variational as Variational

METHODS = {"rk4": RK4, "variational": Variational}


def get_integrator(method) -> AbstractIntegrator:
    """An integrator instance from a registry name or an instance."""
    if isinstance(method, AbstractIntegrator):
        return method
    if isinstance(method, str) and method in METHODS:
        return METHODS[method]()
    raise ValueError(f"unknown method {method!r}: use one of {sorted(METHODS)} or an integrator instance")
