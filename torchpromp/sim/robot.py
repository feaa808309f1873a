"""Robot side of the synthetic scenarios: KUKA LWR 4+ joint trajectories.

A robot demonstration (the stand-in for kinesthetic teaching in the paper) is built from a
few Cartesian way-points of the flange: each way-point is solved by damped-least-squares
position IK (:func:`torchpromp.kinematics.inverse_kinematics`), batched over all demos of
a scenario and warm-started from the previous way-point's solution (the first from the
home posture), and the joint way-points are then joined by a minimum-jerk movement in
joint space (:func:`torchpromp.sim.human.min_jerk`, the same via-point quintic used for
the human). The flange therefore passes *exactly* through every way-point (the last one is
where the robot's demo ends) and moves smoothly, but between way-points it follows a joint-
space, not a Cartesian straight, path. Every trajectory is checked against the joint
limits.

Joint DoF names: ``robot_q1 .. robot_q7`` (rad), base to flange.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from .human import min_jerk

__all__ = [
    "HOME",
    "ROBOT_DOFS",
    "assert_within_limits",
    "flange_positions",
    "get_robot",
    "joint_trajectory",
    "solve_waypoints",
]

#: Names of the robot DoFs in every LWR scenario.
ROBOT_DOFS = [f"robot_q{i}" for i in range(1, 8)]

#: Home posture [rad] (elbow up, flange at about (0.39, 0.00, 0.59) m in the base frame).
HOME = (0.0, 0.1, 0.0, 1.8, 0.0, -0.9, 0.0)

_IK_TOL = 1e-6       # IK convergence tolerance [m]
_IK_ACCEPT = 1e-4    # largest residual accepted before raising [m]


@functools.lru_cache(maxsize=1)
def get_robot():
    """The KUKA LWR 4+ model (``torchpromp.kinematics.load_robot("kuka_lwr4")``), cached."""
    from ..robotics import load_robot

    return load_robot("kuka_lwr4")


def flange_positions(q) -> np.ndarray:
    """Forward kinematics: joint angles ``(..., 7)`` [rad] -> flange positions ``(..., 3)`` [m]."""
    robot = get_robot()
    with torch.no_grad():
        return robot(torch.as_tensor(np.asarray(q), dtype=torch.float64)).numpy()


def solve_waypoints(waypoints, q_start=HOME) -> np.ndarray:
    """Joint solutions of Cartesian flange way-points, batched over demos.

    Args:
        waypoints: ``(B, K, 3)`` flange positions [m] in the base frame, visited in order.
        q_start: ``(7,)`` or ``(B, 7)`` posture [rad] the first IK starts from (the demo's
            start posture); way-point ``k`` starts from the solution of ``k - 1``.

    Returns:
        ``(B, K, 7)`` joint angles [rad] within the joint limits.

    Raises:
        RuntimeError: a way-point could not be reached to within 0.1 mm.
    """
    from ..robotics import inverse_kinematics

    robot = get_robot()
    wp = torch.as_tensor(np.asarray(waypoints, dtype=np.float64))
    B, K, _ = wp.shape
    q = torch.as_tensor(np.asarray(q_start, dtype=np.float64)).expand(B, 7).clone()
    out = []
    for k in range(K):
        q, err = inverse_kinematics(robot, wp[:, k], q0=q, max_iter=300, tol=_IK_TOL)
        bad = err > _IK_ACCEPT
        if bool(bad.any()):
            i = int(bad.nonzero()[0])
            raise RuntimeError(
                f"IK failed for demo {i}, way-point {k} {wp[i, k].tolist()}: residual "
                f"{float(err[i]):.2e} m (unreachable or stuck at a joint limit)")
        lim = robot.joint_limits
        at_limit = ((q - lim[:, 0]).abs() < 1e-6) | ((lim[:, 1] - q).abs() < 1e-6)
        if bool(at_limit.any()):
            i, j = (int(v) for v in at_limit.nonzero()[0])
            raise RuntimeError(
                f"IK for demo {i}, way-point {k} {wp[i, k].tolist()} ended at the limit of "
                f"robot_q{j + 1}; choose way-points with joint-limit margin")
        out.append(q)
    return torch.stack(out, dim=1).numpy()


def assert_within_limits(q, what: str = "robot trajectory") -> None:
    """Raise ``AssertionError`` if any ``q (..., 7)`` [rad] leaves the LWR's joint limits."""
    lim = get_robot().joint_limits.numpy()
    q = np.asarray(q)
    low, high = q < lim[:, 0], q > lim[:, 1]
    if low.any() or high.any():
        idx = np.argwhere(low | high)[0]
        j = int(idx[-1])
        raise AssertionError(
            f"{what}: joint robot_q{j + 1} = {q[tuple(idx)]:.3f} rad outside the limits "
            f"[{lim[j, 0]:.3f}, {lim[j, 1]:.3f}]")


def joint_trajectory(q_way, knots, t, stops=None) -> np.ndarray:
    """Minimum-jerk joint movement through joint way-points.

    Args:
        q_way: ``(K, 7)`` joint way-points [rad] (the first is the start posture).
        knots: ``(K,)`` times [s] the way-points are reached.
        t: ``(T,)`` sample times [s].
        stops: interior way-point indices where the robot comes to rest (grasping).

    Returns:
        ``(T, 7)`` joint angles [rad], asserted within the joint limits.
    """
    q = min_jerk(q_way, knots, t, stops=stops)
    assert_within_limits(q)
    return q
