"""Error measures of predicted trajectories: joint-space RMS and the Cartesian end-effector
error of eq. (23) (Maeda et al. 2017) through a robot's forward kinematics."""

from __future__ import annotations

import math

import torch

from torchpromp.core.shapes import broadcast_shapes
from torchpromp.robotics import cartesian_error

__all__ = ["cartesian_metrics", "cartesian_metrics_sets", "joint_rms", "mean_std", "rms"]


def rms(pred, truth, dim=None) -> torch.Tensor:
    """Root-mean-square error ``sqrt(mean((pred - truth)^2))``; NaN entries are ignored.

    Args:
        pred: predictions, e.g. ``(..., T, Q)``.
        truth: ground truth, broadcastable against ``pred``.
        dim: dim(s) to average over (default: all, giving a scalar).

    Returns:
        the RMS (float64): a scalar, or the broadcast shape without ``dim``; NaN where
        every entry is NaN (there is no error to measure).

    Raises:
        ValueError: ``pred`` and ``truth`` do not broadcast.
    """
    pred = torch.as_tensor(pred, dtype=torch.float64)
    truth = torch.as_tensor(truth, dtype=torch.float64)
    try:
        broadcast_shapes(pred.shape, truth.shape)
    except RuntimeError:
        raise ValueError(f"rms: pred of shape {tuple(pred.shape)} and truth of shape "
                         f"{tuple(truth.shape)} do not broadcast") from None
    sq = (pred - truth).pow(2)
    ok = ~torch.isnan(sq)
    sq = torch.where(ok, sq, torch.zeros((), dtype=sq.dtype))
    nan = torch.tensor(math.nan, dtype=sq.dtype, device=sq.device)
    if dim is None:
        n = ok.sum()
        return torch.where(n > 0, sq.sum() / n.clamp_min(1), nan).sqrt()
    n = ok.sum(dim)
    return torch.where(n > 0, sq.sum(dim) / n.clamp_min(1), nan).sqrt()


def joint_rms(preds, truths) -> torch.Tensor:
    """Per-demo RMS over time and DoFs.

    Args:
        preds: M predicted trajectories ``(T_i, Q)``.
        truths: M true trajectories ``(T_i, Q)``.

    Returns:
        ``(M,)`` float64.

    Raises:
        ValueError: no demos, a different number of predictions and truths, or a demo
            whose prediction and truth do not broadcast (the message names the demo).
    """
    preds, truths = list(preds), list(truths)
    if len(preds) != len(truths):
        raise ValueError(f"joint_rms: {len(preds)} preds for {len(truths)} truths")
    if not preds:
        raise ValueError("joint_rms: no preds (and no truths) given")
    out = []
    for i, (p, t) in enumerate(zip(preds, truths)):
        try:
            out.append(rms(p, t))
        except ValueError as err:
            raise ValueError(f"joint_rms: demo {i}: {err}") from None
    return torch.stack(out)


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
    return cartesian_metrics_sets(robot, [preds], truths)[0]


def cartesian_metrics_sets(robot, pred_sets, truths) -> list:
    """:func:`cartesian_metrics` of several sets of predictions of the same truths, with one
    forward-kinematics call for all of them (eq. 23).

    Args:
        robot: as in :func:`cartesian_metrics`.
        pred_sets: S lists of M predicted joint trajectories ``(T_i, n)`` [rad], aligned
            with ``truths``; None marks a missing prediction.
        truths: M true joint trajectories ``(T_i, n)`` [rad].

    Returns:
        S dicts of ``(M,)`` tensors [m] (``mean``, ``rms``, ``final`` as in
        :func:`cartesian_metrics`), NaN where the prediction is missing.
    """
    truths = list(truths)
    M = len(truths)
    sets = [list(p) for p in pred_sets]
    for p in sets:
        if len(p) != M:
            raise ValueError(f"cartesian_metrics: {len(p)} predictions for {M} truths")
    given = [(s, i) for s, p in enumerate(sets) for i in range(M) if p[i] is not None]
    if not given:
        nan = torch.full((M,), math.nan, dtype=torch.float64)
        return [{k: nan.clone() for k in ("mean", "rms", "final")} for _ in sets]
    need = sorted({i for _, i in given})
    for s, i in given:
        if sets[s][i].shape[0] != truths[i].shape[0]:
            raise ValueError(f"cartesian_metrics: demo {i}: {sets[s][i].shape[0]} predicted "
                             f"samples for {truths[i].shape[0]} true samples")
    lens = [sets[s][i].shape[0] for s, i in given]
    q = torch.cat([torch.cat([sets[s][i] for s, i in given]),
                   torch.cat([truths[i] for i in need])]).to(robot.dtype)
    x = robot(q)
    n = sum(lens)
    xt = dict(zip(need, x[n:].split([truths[i].shape[0] for i in need])))
    e = cartesian_error(x[:n], torch.cat([xt[i] for _, i in given])).split(lens)
    out = [{k: torch.full((M,), math.nan, dtype=e[0].dtype, device=e[0].device)
            for k in ("mean", "rms", "final")} for _ in sets]
    for (s, i), v in zip(given, e):
        res = out[s]
        res["mean"][i], res["rms"][i], res["final"][i] = v.mean(), v.pow(2).mean().sqrt(), v[-1]
    return out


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
