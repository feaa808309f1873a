"""Robots from URDF, batched forward/inverse kinematics via pytorch-kinematics, eq. (23).

Modules: :mod:`.robot` (the bundled arms, :class:`Robot`, :func:`load_robot`),
:mod:`.inverse` (position IK), :mod:`.errors` (the Cartesian error of eq. 23).
``pytorch_kinematics`` is imported lazily, on the first robot loaded.
"""

from .errors import cartesian_error, mean_cartesian_error
from .inverse import inverse_kinematics, inverse_kinematics_trajectory
from .robot import Robot, load_robot, robot_data_dirs

__all__ = ["Robot", "cartesian_error", "inverse_kinematics", "inverse_kinematics_trajectory",
           "load_robot", "mean_cartesian_error", "robot_data_dirs"]
