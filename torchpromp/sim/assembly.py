"""Building blocks of the KUKA LWR 4+ scenarios (:mod:`.scenarios`, :mod:`.obstacles`):
human movements through perturbed via points, robot joint motions from flange way-points,
and the sensor effects (mocap noise, dropouts) that turn them into
:class:`~torchpromp.Demonstrations`. Frames and units: see :mod:`.scenarios`.
"""

from __future__ import annotations

import numpy as np
import torch

from ..data.demonstrations import Demonstrations
from .human import dropout_mask, jitter_knots, min_jerk, mocap_noise, perturb, sample_times
from .robot import HOME, ROBOT_DOFS, joint_trajectory, solve_waypoints

__all__ = ["HUMAN_DOFS", "HUMAN_REST", "TABLE_Z", "TOOLBOX_TASKS", "assemble", "human_motion",
           "raised_point", "robot_motions"]

#: Names of the human DoFs (wrist or wand marker, metres, robot base frame).
HUMAN_DOFS = ["human_x", "human_y", "human_z"]
#: Height of the table top in the robot base frame [m].
TABLE_Z = 0.20
#: Nominal rest position of the human's right wrist [m].
HUMAN_REST = (1.00, 0.25, 0.15)
#: Toolbox task names, by label.
TOOLBOX_TASKS = ("plate handover", "screw handover", "hold screwdriver")


def human_motion(rng, points, fractions, duration, rate, sigma, stops=None,
                  timing=0.1):
    """One human movement: perturbed via points, jittered timing.

    Returns ``(t (T,), y (T, D) noise-free, knots (K,))``.
    """
    pts = perturb(rng, points, sigma)
    knots = jitter_knots(rng, fractions, duration, timing)
    t = sample_times(duration, rate)
    return t, min_jerk(pts, knots, t, stops=stops), knots


def robot_motions(waypoints, knots, times, q_start=HOME, stops=None):
    """Joint trajectories for B demos.

    Args:
        waypoints: ``(B, K, 3)`` flange way-points (after the start posture).
        knots: B arrays ``(K + 1,)``: the start time and the K way-point times [s].
        times: B sample-time arrays.
        q_start: ``(7,)`` or ``(B, 7)`` start posture(s).
    """
    qw = solve_waypoints(waypoints, q_start)
    B = qw.shape[0]
    qs = np.broadcast_to(np.asarray(q_start, dtype=np.float64), (B, 7))
    return [joint_trajectory(np.concatenate([qs[i:i + 1], qw[i]]), knots[i], times[i], stops)
            for i in range(B)]


def assemble(rng, humans, robots, times, labels, noise, dropout, robot_noise=0.0,
              order=None, targets=None, dof_names=None, observed=None):
    """Add sensor effects and build the Demonstrations (optionally reordered)."""
    M = len(humans)
    order = np.arange(M) if order is None else np.asarray(order)
    trajs, tms = [], []
    for i in order:
        h = mocap_noise(rng, humans[i], noise) if noise > 0 else humans[i]
        parts = [h]
        if robots is not None:
            r = robots[i]
            if robot_noise > 0:
                r = r + robot_noise * rng.standard_normal(r.shape)
            parts.append(r)
        y = np.concatenate(parts, axis=1)
        keep = dropout_mask(rng, y.shape[0], dropout)
        trajs.append(y[keep])
        tms.append(times[i][keep])
    demos = Demonstrations(
        trajs, tms,
        dof_names=dof_names if dof_names is not None else HUMAN_DOFS + ROBOT_DOFS,
        observed=observed if observed is not None else HUMAN_DOFS,
        labels=np.asarray(labels)[order])
    if targets is not None:
        demos.targets = torch.as_tensor(np.asarray(targets, dtype=np.float64)[order])
    return demos


def raised_point(a, b, height, frac=0.5):
    """A point between ``a`` and ``b`` (at fraction ``frac``), raised by ``height`` [m]."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return a + frac * (b - a) + np.array([0.0, 0.0, height])
