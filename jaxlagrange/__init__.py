"""jaxlagrange: differentiable Lagrangian mechanics in JAX.

Write ``L(q, qdot, t)``; mass matrices, Euler–Lagrange accelerations, multipliers and constraint forces follow by
autodiff, and ``simulate`` integrates them with fixed-step, jitted, batched, differentiable integrators.
"""

from importlib import metadata as _metadata

from . import _neural as neural  # noqa: F401 (the public namespace jl.neural)
from . import multibody as multibody  # noqa: F401 (the public namespace jl.multibody)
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
from ._poincare import PoincareSection as PoincareSection
from ._poincare import poincare_section as poincare_section
from ._plot import animate as animate
from ._plot import plot_fit as plot_fit
from ._plot import plot_trajectory as plot_trajectory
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

__version__ = _metadata.version("jaxlagrange")
