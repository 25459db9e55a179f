from .base import AbstractIntegrator as AbstractIntegrator
from .base import Problem as Problem
from .rk4 import RK4 as RK4
from .variational import Variational as Variational

METHODS = {"rk4": RK4, "variational": Variational}
