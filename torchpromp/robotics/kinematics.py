"""Compatibility module (``torchpromp.kinematics`` points here): re-exports the public
names of :mod:`torchpromp.robotics.robot`, :mod:`~torchpromp.robotics.inverse` and
:mod:`~torchpromp.robotics.errors`. New code imports from :mod:`torchpromp.robotics`."""

from .errors import cartesian_error, mean_cartesian_error
from .inverse import inverse_kinematics, inverse_kinematics_trajectory
from .robot import ROBOT_NAMES, Robot, load_robot, robot_data_dirs

__all__ = ["ROBOT_NAMES", "Robot", "cartesian_error", "inverse_kinematics",
           "inverse_kinematics_trajectory", "load_robot", "mean_cartesian_error",
           "robot_data_dirs"]
