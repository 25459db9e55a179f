"""jaxlagrange: differentiable Lagrangian mechanics in JAX.

Write ``L(q, qdot, t)``; mass matrices, Euler–Lagrange accelerations, multipliers and constraint forces follow by
autodiff, and ``simulate`` integrates them with fixed-step, jitted, batched, differentiable integrators.
"""

from ._conserved import cyclic_coordinates as cyclic_coordinates, noether_charge as noether_charge
from ._constraints import constraint_forces as constraint_forces, multipliers as multipliers
from ._dynamics import (
    accelerations as accelerations,
    energy as energy,
    euler_lagrange_residual as euler_lagrange_residual,
    mass_matrix as mass_matrix,
    momenta as momenta,
)
from ._fit import FitResult as FitResult, default_optimizer as default_optimizer, fit as fit
from ._integrators import AbstractIntegrator as AbstractIntegrator, RK4 as RK4, Variational as Variational
from ._io import load_trajectory as load_trajectory, save_trajectory as save_trajectory
from ._lyapunov import flow_jacobian as flow_jacobian, lyapunov_exponent as lyapunov_exponent
from ._plot import animate as animate, plot_trajectory as plot_trajectory
from ._project import project as project
from ._simulate import Trajectory as Trajectory, simulate as simulate
from ._sweep import sweep as sweep
from ._system import System as System
from ._transforms import compose as compose, point_transform as point_transform

__version__ = "0.1.0"
