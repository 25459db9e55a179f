"""jaxlagrange: differentiable Lagrangian mechanics in JAX.

Write ``L(q, qdot, t)``; mass matrices, Euler–Lagrange accelerations, multipliers and constraint forces follow by
autodiff, and ``simulate`` integrates them with fixed-step, jitted, batched, differentiable integrators.
"""

from ._conserved import cyclic_coordinates as cyclic_coordinates
from ._conserved import noether_charge as noether_charge
from ._constraints import constraint_forces as constraint_forces
from ._constraints import multipliers as multipliers
from ._dynamics import accelerations as accelerations
from ._dynamics import energy as energy
from ._dynamics import euler_lagrange_residual as euler_lagrange_residual
from ._dynamics import mass_matrix as mass_matrix
from ._dynamics import momenta as momenta
from ._fit import FitResult as FitResult
from ._fit import default_optimizer as default_optimizer
from ._fit import fit as fit
from ._integrators import RK4 as RK4
from ._integrators import AbstractIntegrator as AbstractIntegrator
from ._integrators import Variational as Variational
from ._io import load_trajectory as load_trajectory
from ._io import save_trajectory as save_trajectory
from ._lyapunov import flow_jacobian as flow_jacobian
from ._lyapunov import lyapunov_exponent as lyapunov_exponent
from ._plot import animate as animate
from ._plot import plot_trajectory as plot_trajectory
from ._project import project as project
from ._simulate import Trajectory as Trajectory
from ._simulate import simulate as simulate
from ._sweep import sweep as sweep
from ._system import System as System
from ._transforms import compose as compose
from ._transforms import point_transform as point_transform

__version__ = "0.1.0"
