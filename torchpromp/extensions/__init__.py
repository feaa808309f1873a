"""Extensions of Sect. 5 of Maeda et al. (2017) built on a fitted Interaction ProMP.

* :mod:`.viapoints` -- via-point conditioning of the robot's part (Sect. 5.2, Fig. 18c);
* :mod:`.pi2` -- PI^2 trajectory optimization over the robot's ProMP weights with a
  circular-obstacle cost (Sect. 5.2, Fig. 18d-f, 19);
* :mod:`.inverse_dynamics` -- the Interaction ProMP as a local inverse-dynamics model:
  torques from desired joint states, rolled out as feed-forward (Sect. 5.3, Fig. 20).
"""

from .inverse_dynamics import (
    FeedforwardResult,
    desired_state_indices,
    feedforward_tracking,
    predict_torques,
    track,
    tracking_error,
)
from .pi2 import CircularObstacleCost, PI2Result, path_weights, pi2_optimize
from .viapoints import condition_on_viapoints

__all__ = [
    "CircularObstacleCost",
    "FeedforwardResult",
    "PI2Result",
    "condition_on_viapoints",
    "desired_state_indices",
    "feedforward_tracking",
    "path_weights",
    "pi2_optimize",
    "predict_torques",
    "track",
    "tracking_error",
]
