"""jaxlagrange: differentiable Lagrangian mechanics in JAX.

Write ``L(q, qdot, t)``; mass matrices, Euler–Lagrange accelerations, multipliers and constraint forces follow by
autodiff, and ``simulate`` integrates them with fixed-step, jitted, batched, differentiable integrators.
"""

# The package imports lazily (PEP 562): ``import jaxlagrange`` loads no module of its own and no jax, and each public
# name imports its module on first use. The command line needs that: ``jaxlagrange.cli`` lives inside the package, so
# an eager __init__ imported jax (about 1.5 s) before the command could set its SIGINT/SIGTERM handlers, and a Ctrl-C
# in that time was swallowed. A lazy __init__ closes the gap for the console script and ``python -m jaxlagrange``
# alike, where moving the CLI out of the package would claim a second top-level name.
#
# The names are written twice: in the map below (what runs) and in the TYPE_CHECKING imports (what static tools,
# type checkers and the reference site's griffe read). tests/test_lazy_init.py checks that the two and __all__ agree.

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from . import _neural as neural  # noqa: F401 (the namespace jl.neural: see __all__)
    from . import multibody as multibody
    from . import systems as systems
    from ._analysis import Equilibria as Equilibria
    from ._analysis import Linearization as Linearization
    from ._analysis import equilibria as equilibria
    from ._analysis import linearize as linearize
    from ._analysis import normal_modes as normal_modes
    from ._conserved import cyclic_coordinates as cyclic_coordinates
    from ._conserved import noether_charge as noether_charge
    from ._dynamics import energy as energy
    from ._dynamics import euler_lagrange_residual as euler_lagrange_residual
    from ._dynamics import mass_matrix as mass_matrix
    from ._dynamics import momenta as momenta
    from ._events import Event as Event
    from ._events import EventRecord as EventRecord
    from ._fit import FitResult as FitResult
    from ._fit import default_optimizer as default_optimizer
    from ._fit import fit as fit
    from ._fit_result import IdentifiabilityWarning as IdentifiabilityWarning
    from ._forces import rayleigh as rayleigh
    from ._hamiltonian import hamilton_equations as hamilton_equations
    from ._hamiltonian import hamiltonian as hamiltonian
    from ._hamiltonian import poisson_bracket as poisson_bracket
    from ._hamiltonian import velocities as velocities
    from ._integrators import RK4 as RK4
    from ._integrators import AbstractIntegrator as AbstractIntegrator
    from ._integrators import Variational as Variational
    from ._interop import vector_field as vector_field
    from ._io import load_trajectory as load_trajectory
    from ._io import save_trajectory as save_trajectory
    from ._lyapunov import flow_jacobian as flow_jacobian
    from ._lyapunov import lyapunov_exponent as lyapunov_exponent
    from ._motion import accelerations as accelerations
    from ._motion import constraint_forces as constraint_forces
    from ._motion import multipliers as multipliers
    from ._periodic import PeriodicOrbit as PeriodicOrbit
    from ._periodic import periodic_orbit as periodic_orbit
    from ._plot import animate as animate
    from ._plot import plot_fit as plot_fit
    from ._plot import plot_trajectory as plot_trajectory
    from ._poincare import PoincareSection as PoincareSection
    from ._poincare import poincare_section as poincare_section
    from ._progress import AbstractProgressMeter as AbstractProgressMeter
    from ._progress import NoProgressMeter as NoProgressMeter
    from ._progress import TqdmProgressMeter as TqdmProgressMeter
    from ._project import project as project
    from ._simulate import simulate as simulate
    from ._state_space import state_space as state_space
    from ._sweep import sweep as sweep
    from ._system import System as System
    from ._trajectory import SimulationError as SimulationError
    from ._trajectory import Trajectory as Trajectory
    from ._trajectory import raise_if_failed as raise_if_failed
    from ._transforms import compose as compose
    from ._transforms import point_transform as point_transform

# public name -> the module (relative to this package) that is the namespace itself
_SUBMODULES = {
    "neural": "._neural",
    "multibody": ".multibody",
    "systems": ".systems",
}
# public name -> the module that defines it, under the same name
_NAMES = {
    "Equilibria": "._analysis",
    "Linearization": "._analysis",
    "equilibria": "._analysis",
    "linearize": "._analysis",
    "normal_modes": "._analysis",
    "cyclic_coordinates": "._conserved",
    "noether_charge": "._conserved",
    "energy": "._dynamics",
    "euler_lagrange_residual": "._dynamics",
    "mass_matrix": "._dynamics",
    "momenta": "._dynamics",
    "FitResult": "._fit",
    "default_optimizer": "._fit",
    "fit": "._fit",
    "IdentifiabilityWarning": "._fit_result",
    "rayleigh": "._forces",
    "hamilton_equations": "._hamiltonian",
    "hamiltonian": "._hamiltonian",
    "poisson_bracket": "._hamiltonian",
    "velocities": "._hamiltonian",
    "RK4": "._integrators",
    "AbstractIntegrator": "._integrators",
    "Variational": "._integrators",
    "vector_field": "._interop",
    "load_trajectory": "._io",
    "save_trajectory": "._io",
    "flow_jacobian": "._lyapunov",
    "lyapunov_exponent": "._lyapunov",
    "accelerations": "._motion",
    "constraint_forces": "._motion",
    "multipliers": "._motion",
    "Event": "._events",
    "EventRecord": "._events",
    "PeriodicOrbit": "._periodic",
    "periodic_orbit": "._periodic",
    "PoincareSection": "._poincare",
    "poincare_section": "._poincare",
    "animate": "._plot",
    "plot_fit": "._plot",
    "plot_trajectory": "._plot",
    "AbstractProgressMeter": "._progress",
    "NoProgressMeter": "._progress",
    "TqdmProgressMeter": "._progress",
    "project": "._project",
    "simulate": "._simulate",
    "state_space": "._state_space",
    "sweep": "._sweep",
    "System": "._system",
    "SimulationError": "._trajectory",
    "Trajectory": "._trajectory",
    "raise_if_failed": "._trajectory",
    "compose": "._transforms",
    "point_transform": "._transforms",
}

__all__ = sorted([*_SUBMODULES, *_NAMES])


def __getattr__(name: str):
    if name in _SUBMODULES:
        value = importlib.import_module(_SUBMODULES[name], __name__)
    elif name in _NAMES:
        value = getattr(importlib.import_module(_NAMES[name], __name__), name)
    elif name == "__version__":
        from importlib import metadata

        value = metadata.version("jaxlagrange")
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value  # once: later lookups are plain attribute reads
    return value


def __dir__() -> list[str]:
    # the public names and the module's own dunders: not the helpers of this file (TYPE_CHECKING, annotations,
    # importlib) nor the private modules that importing a name has attached
    return sorted({*__all__, "__version__", *(k for k in globals() if k.startswith("__") and k.endswith("__"))})
