"""Helpers shared by the paper's experiments: cached data and robot, the output folder,
forward kinematics and JSON-friendly numbers.

Common protocol (fixed before looking at any result, never tuned to the paper's numbers):

* data seed 0 for training sets (test sets of E1: seed 1), model ``random_state=0``;
* model defaults of :class:`~torchpromp.InteractionProMP` (20 basis functions per DoF,
  ``reg_covar=1e-4`` and ``obs_noise=1e-3`` relative to each DoF's variance, ``n_init=5``
  k-means++ restarts for mixtures);
* "conditioning on the human trajectory" uses at most :data:`N_OBS` = 50 evenly spaced
  samples of it (for speed: conditioning costs grow with the square of the number of
  observed entries; 50 x 3 entries per demo over 20 basis functions per DoF);
* end-effector positions are the LWR 4+ flange from ``tp.kinematics.load_robot("kuka_lwr4")``;
  errors are Euclidean distances (eq. 23, :func:`torchpromp.robotics.cartesian_error`) in
  metres; joint errors in radians.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import torch

from torchpromp import sim
from torchpromp.data.demonstrations import Demonstrations
from torchpromp.pipeline.metrics import mean_std

__all__ = ["N_OBS", "fk", "floats", "kuka_lwr4", "mean_std", "output_dir", "toolbox",
           "with_targets"]

#: Most samples of a human trajectory conditioned on ("the full trajectory").
N_OBS = 50


@lru_cache(maxsize=8)
def toolbox(seed: int, n_demos: tuple) -> Demonstrations:
    """The simulated toolbox data set (cached; do not modify the result in place).

    Args:
        seed: data seed.
        n_demos: demos per task, e.g. ``(15, 20, 13)``.

    Returns:
        :class:`Demonstrations` with labels.
    """
    return sim.toolbox(seed=seed, n_demos=n_demos)


@lru_cache(maxsize=2)
def kuka_lwr4():
    """The KUKA LWR 4+ (cached): joints ``(..., 7)`` -> flange positions ``(..., 3)``."""
    from torchpromp.robotics import load_robot

    return load_robot("kuka_lwr4")


def fk(q) -> torch.Tensor:
    """Flange positions of joint configurations.

    Args:
        q: ``(..., 7)`` joint angles [rad].

    Returns:
        ``(..., 3)`` float64 positions [m].
    """
    return kuka_lwr4()(torch.as_tensor(q, dtype=torch.float64))


def output_dir(out_dir) -> Path:
    """The experiment's output folder (created).

    Args:
        out_dir: path.

    Returns:
        the folder as a :class:`~pathlib.Path`.
    """
    p = Path(out_dir)
    p.mkdir(parents=True, exist_ok=True)
    return p


def floats(x) -> list:
    """Flatten to a list of Python floats (for JSON).

    Args:
        x: tensor, array or nested list.

    Returns:
        list of floats.
    """
    return [float(v) for v in torch.as_tensor(x).reshape(-1).tolist()]


def with_targets(demos: Demonstrations, idx) -> Demonstrations:
    """``demos[idx]`` that keeps the simulator's ``targets`` attribute (if any).

    Args:
        demos: demonstrations, possibly with ``targets`` ``(M, 3)``.
        idx: list of demo indices.

    Returns:
        the subset.
    """
    sub = demos[idx]
    if hasattr(demos, "targets"):
        sub.targets = demos.targets[idx]
    return sub
