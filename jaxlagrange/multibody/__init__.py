"""Robots and mechanisms: rigid bodies and joints in a tree, whose Lagrangian ``L = T − V`` comes from forward
kinematics, so every engine function (``simulate``, ``fit``, ``sweep``, ``linearize``, ``normal_modes``) applies.

- ``Link``, ``Joint``, ``assemble``: a model in code; ``from_urdf``: a URDF file; ``from_mjcf``: an MJCF file,
  through MuJoCo's compiler (the ``[robots]`` extra), with ``state_from_mujoco``/``state_to_mujoco`` to compare
  states; all give a ``Robot`` (a ``jl.System``).
- ``inertial_parameters``, ``inertial_vector``, ``regressor``: the inertial parameters as data, and the linear map
  from them to the joint torques.
- ``log_cholesky_to_inertial`` and its inverse: a parameterization that keeps fitted inertias physical.
- ``close_loop``: holonomic loop-closure constraints between two links (four-bar linkages, parallel mechanisms).
- ``frame_placement``, ``frame_jacobian``, ``inverse_dynamics``: a link frame's pose and Jacobian in the world, and
  the rigid-body torques ``τ = M q̈ − f``; ``Robot.limits`` the joints' limits (data).
"""

from ._frames import frame_jacobian as frame_jacobian
from ._frames import frame_placement as frame_placement
from ._frames import inverse_dynamics as inverse_dynamics
from ._identification import identify_from_torques as identify_from_torques
from ._inertial import inertial_to_log_cholesky as inertial_to_log_cholesky
from ._inertial import inertial_vector as inertial_vector
from ._inertial import log_cholesky_to_inertial as log_cholesky_to_inertial
from ._inertial import regressor as regressor
from ._loops import close_loop as close_loop
from ._mjcf import from_mjcf as from_mjcf
from ._mjcf import state_from_mujoco as state_from_mujoco
from ._mjcf import state_to_mujoco as state_to_mujoco
from ._model import Joint as Joint
from ._model import Limits as Limits
from ._model import Link as Link
from ._model import PhysicalInertiaWarning as PhysicalInertiaWarning
from ._model import Robot as Robot
from ._model import assemble as assemble
from ._model import inertial_parameters as inertial_parameters
from ._urdf import bundled_urdf as bundled_urdf
from ._urdf import from_urdf as from_urdf
