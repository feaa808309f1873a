"""Error measures of predicted trajectories: joint-space RMS and the Cartesian end-effector
error of eq. (23) (Maeda et al. 2017) through a robot's forward kinematics."""

from __future__ import annotations

import math

import torch

from torchpromp.robotics import cartesian_error

__all__ = ["cartesian_metrics", "joint_rms", "mean_std", "rms"]


def rms(pred, truth, dim=None) -> torch.Tensor:
    """Root-mean-square error ``sqrt(mean((pred - truth)^2))``; NaN entries are ignored.

    Args:
        pred: predictions, e.g. ``(..., T, Q)``.
        truth: ground truth, broadcastable against ``pred``.
        dim: dim(s) to average over (default: all, giving a scalar).

    Returns:
        the RMS (float64): a scalar, or the broadcast shape without ``dim``.
    """
    pred = torch.as_tensor(pred, dtype=torch.float64)
    truth = torch.as_tensor(truth, dtype=torch.float64)
    sq = (pred - truth).pow(2)
    ok = ~torch.isnan(sq)
    sq = torch.where(ok, sq, torch.zeros((), dtype=sq.dtype))
    if dim is None:
        return (sq.sum() / ok.sum().clamp_min(1)).sqrt()
    return (sq.sum(dim) / ok.sum(dim).clamp_min(1)).sqrt()


def joint_rms(preds, truths) -> torch.Tensor:
    """Per-demo RMS over time and DoFs.

    Args:
        preds: M predicted trajectories ``(T_i, Q)``.
        truths: M true trajectories ``(T_i, Q)``.

    Returns:
        ``(M,)`` float64.
    """
    return torch.stack([rms(p, t) for p, t in zip(preds, truths)])


def cartesian_metrics(robot, preds, truths) -> dict:
    """End-effector errors of predicted joint trajectories (eq. 23) via forward kinematics.

    Args:
        robot: a :class:`torchpromp.robotics.Robot` or any callable ``(..., n) -> (..., 3)``
            with a ``dtype`` attribute.
        preds: M predicted joint trajectories ``(T_i, n)`` [rad].
        truths: M true joint trajectories ``(T_i, n)`` [rad].

    Returns:
        dict of ``(M,)`` tensors [m]: ``mean`` (eq. 23 averaged over time), ``rms``
        (``sqrt(mean_t e_t^2)``), ``final`` (at the last sample).
    """
    lens = [p.shape[0] for p in preds]
    q = torch.cat([torch.cat(preds), torch.cat(truths)]).to(robot.dtype)
    x = robot(q)
    n = sum(lens)
    e = cartesian_error(x[:n], x[n:]).split(lens)
    return {"mean": torch.stack([v.mean() for v in e]),
            "rms": torch.stack([v.pow(2).mean().sqrt() for v in e]),
            "final": torch.stack([v[-1] for v in e])}


def mean_std(x) -> tuple[float, float]:
    """Mean and (population) standard deviation of the non-NaN entries.

    Args:
        x: values of any shape (tensor, array or list).

    Returns:
        ``(mean, std)`` floats; ``(nan, nan)`` when every entry is NaN.
    """
    x = torch.as_tensor(x, dtype=torch.float64).reshape(-1)
    x = x[~torch.isnan(x)]
    if x.numel() == 0:
        return math.nan, math.nan
    return float(x.mean()), float(x.std(unbiased=False))
