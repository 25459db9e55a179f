"""The catalog of mechanical systems, one module per family:

- ``free``: the Newtonian particle in Cartesian, cylindrical and spherical coordinates;
- ``central``: planets around a fixed sun, the helium atom (composed subsystems);
- ``pendulums``: plane, damped, double, sliding-support, driven-support and spherical pendulums, the N-link chain,
  all in generalized coordinates (angles);
- ``cartesian``: the constrained Cartesian twins of the pendulums, with Lagrange multipliers;
- ``em``: a charged particle in an electromagnetic field, with gauge transformations;
- ``nonholonomic``: velocity constraints (the knife edge on an incline, the rolling disk), beyond the seed;
- ``control``: systems whose forces take an input ``u`` (the cart-pole), for ``controls=`` and ``jl.state_space``.
- ``impacts``: systems with events (``jl.Event``): the bouncing ball, the double pendulum with a joint stop, the
  rimless wheel and the compass-gait walker.
- ``robots``: a 2R arm, a planar quadrotor and a cart-pole built from rigid bodies and joints (``jl.multibody``).

``catalog()`` maps each name to its factory; ``factory(**params)`` returns a ``jl.System`` with default initial
conditions. Physical parameters are data (a new value does not recompile a simulation).
"""

from __future__ import annotations

from collections.abc import Callable

from . import cartesian as cartesian
from . import central as central
from . import control as control
from . import em as em
from . import free as free
from . import impacts as impacts
from . import nonholonomic as nonholonomic
from . import pendulums as pendulums
from . import robots as robots
from .cartesian import double_pendulum_cartesian as double_pendulum_cartesian
from .cartesian import driven_pendulum_cartesian as driven_pendulum_cartesian
from .cartesian import plane_pendulum_cartesian as plane_pendulum_cartesian
from .cartesian import sliding_pendulum_cartesian as sliding_pendulum_cartesian
from .cartesian import spherical_pendulum_cartesian as spherical_pendulum_cartesian
from .central import helium as helium
from .central import planets as planets
from .control import cart_pole as cart_pole
from .em import charged_particle as charged_particle
from .em import gauge_transform as gauge_transform
from .free import free_particle as free_particle
from .free import free_particle_cylindrical as free_particle_cylindrical
from .free import free_particle_spherical as free_particle_spherical
from .impacts import bouncing_ball as bouncing_ball
from .impacts import compass_gait as compass_gait
from .impacts import double_pendulum_stop as double_pendulum_stop
from .impacts import rimless_wheel as rimless_wheel
from .nonholonomic import knife_edge as knife_edge
from .nonholonomic import rolling_disk as rolling_disk
from .pendulums import chain as chain
from .pendulums import damped_pendulum as damped_pendulum
from .pendulums import double_pendulum as double_pendulum
from .pendulums import driven_pendulum as driven_pendulum
from .pendulums import plane_pendulum as plane_pendulum
from .pendulums import sliding_pendulum as sliding_pendulum
from .pendulums import spherical_pendulum as spherical_pendulum
from .robots import cart_pole_multibody as cart_pole_multibody
from .robots import planar_arm as planar_arm
from .robots import planar_quadrotor as planar_quadrotor

_CATALOG: dict[str, Callable] = {
    "free_particle": free_particle,
    "free_particle_cylindrical": free_particle_cylindrical,
    "free_particle_spherical": free_particle_spherical,
    "planets": planets,
    "helium": helium,
    "plane_pendulum": plane_pendulum,
    "damped_pendulum": damped_pendulum,
    "double_pendulum": double_pendulum,
    "sliding_pendulum": sliding_pendulum,
    "driven_pendulum": driven_pendulum,
    "charged_particle": charged_particle,
    "spherical_pendulum": spherical_pendulum,
    "chain": chain,
    "plane_pendulum_cartesian": plane_pendulum_cartesian,
    "spherical_pendulum_cartesian": spherical_pendulum_cartesian,
    "double_pendulum_cartesian": double_pendulum_cartesian,
    "sliding_pendulum_cartesian": sliding_pendulum_cartesian,
    "driven_pendulum_cartesian": driven_pendulum_cartesian,
    "knife_edge": knife_edge,
    "rolling_disk": rolling_disk,
    "cart_pole": cart_pole,
    "planar_arm": planar_arm,
    "planar_quadrotor": planar_quadrotor,
    "cart_pole_multibody": cart_pole_multibody,
    "bouncing_ball": bouncing_ball,
    "double_pendulum_stop": double_pendulum_stop,
    "rimless_wheel": rimless_wheel,
    "compass_gait": compass_gait,
}


def catalog() -> dict[str, Callable]:
    """``{name: factory}`` for every system; ``factory(**params)`` returns a ``jl.System`` (a fresh dict each call)."""
    return dict(_CATALOG)


def make(name: str, **params):
    """``catalog()[name](**params)``, with a ``ValueError`` listing the names for an unknown one."""
    if name not in _CATALOG:
        raise ValueError(f"unknown system {name!r}: choose one of {sorted(_CATALOG)}")
    return _CATALOG[name](**params)
