"""Synthetic demonstrations of the scenarios of Maeda et al. (2017), Sects. 4 and 5.

Each scenario is ``tp.sim.NAME(seed=0, **options) -> Demonstrations`` with the human's
DoFs observed and ground-truth ``labels``:

* :func:`reaching` (Sect. 4.2, Fig. 6) -- human and KUKA LWR 4+ reach the same point on a
  table; :func:`reaching_targets` gives the 9 training / 11 test positions;
* :func:`handover` (Fig. 8) -- the robot brings a bottle to the human's hand;
* :func:`toolbox` (Sect. 4.3, Figs. 9-10) -- plate handover / screw handover / holding the
  screwdriver, 15 + 20 + 13 = 48 demos (also shipped as ``data/toolbox.npz``);
* :func:`pole` (Sect. 4.5, Fig. 14) -- reaching left or right around a pole, 28 demos;
* :func:`letter_a` (Sect. 5.2, Fig. 18) -- 2-D drawings of an "a"; :func:`letter_a_obstacle`;
* :func:`planar_arm` (Sect. 5.3, Fig. 20) -- joint positions and ideal torques of a 3-link
  planar arm in gravity; :class:`PlanarArm` simulates it;
* :func:`time_scale` (Sect. 5.1) -- replay demos faster or slower.

Realistic scenarios (:mod:`torchpromp.sim.realistic`, ``REALISTIC_SCENARIOS``), with few
demos, time warps, weak coupling, noise and dropped samples, and train / test splits:
:func:`two_agent`, :func:`handover_realistic`, :func:`weak_coupling`.

Units: metres, radians, seconds, newton-metres. See :mod:`torchpromp.sim.scenarios`.
"""

from .human import min_jerk, min_jerk_profile
from .planar_arm import PLANAR_START, PLANAR_TARGETS, PlanarArm, planar_arm
from .realistic import REALISTIC_SCENARIOS, handover_realistic, two_agent, weak_coupling
from .robot import HOME, ROBOT_DOFS
from .scenarios import (
    HUMAN_DOFS,
    HUMAN_REST,
    TABLE_Z,
    TOOLBOX_TASKS,
    handover,
    letter_a,
    letter_a_obstacle,
    pole,
    pole_geometry,
    reaching,
    reaching_targets,
    time_scale,
    toolbox,
)

__all__ = [
    "HOME",
    "HUMAN_DOFS",
    "HUMAN_REST",
    "PLANAR_START",
    "PLANAR_TARGETS",
    "REALISTIC_SCENARIOS",
    "ROBOT_DOFS",
    "TABLE_Z",
    "TOOLBOX_TASKS",
    "PlanarArm",
    "handover",
    "handover_realistic",
    "letter_a",
    "letter_a_obstacle",
    "min_jerk",
    "min_jerk_profile",
    "planar_arm",
    "pole",
    "pole_geometry",
    "reaching",
    "reaching_targets",
    "time_scale",
    "toolbox",
    "two_agent",
    "weak_coupling",
]
