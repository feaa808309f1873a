"""Robots from URDF, batched forward/inverse kinematics via pytorch-kinematics, eq. (23).

``pytorch_kinematics`` is imported lazily, on the first robot loaded.
"""

from .kinematics import (
    Robot,
    cartesian_error,
    inverse_kinematics,
    inverse_kinematics_trajectory,
    load_robot,
    mean_cartesian_error,
    robot_data_dirs,
)

__all__ = ["Robot", "cartesian_error", "inverse_kinematics", "inverse_kinematics_trajectory",
           "load_robot", "mean_cartesian_error", "robot_data_dirs"]
