"""Shared pieces of time alignment: input checks and linear interpolation at warps.

A *warp* ``w`` of a demo to a reference is, for each of the ``K = T_ref`` reference steps,
a (fractional) sample index into the demo; the aligned demo is the original linearly
interpolated at those indices, ``(T_ref, D)``. Alignment works on *sample indices* (like
the paper, which resamples both trajectories to K steps): demos are assumed uniformly
sampled. Resample non-uniform demos first.
"""

from __future__ import annotations

import numbers

import numpy as np
import torch

from ..core.observation_inputs import max_magnitude
from ..data.demonstrations import Demonstrations, resolve_dofs
from ..data.validation import as_float_tensor, check_bool

__all__ = ["HUGE", "as_trajectory", "check_magnitude", "cost_dofs", "dof_scale", "interp_batch",
           "prepare_trajectories", "warp_trajectory"]

#: larger values overflow float64 when squared (costs, standard deviations)
HUGE = max_magnitude(torch.float64)


def check_magnitude(t: torch.Tensor, what: str) -> None:
    """Raise ``ValueError`` naming the time step and DoF of an entry of ``t`` ``(T, D)``
    above :data:`HUGE` (its square overflows: costs and standard deviations would be inf)."""
    huge = t.abs() > HUGE
    if bool(huge.any()):
        step, dof = huge.nonzero()[0].tolist()
        raise ValueError(f"{what}: value {float(t[step, dof]):.3g} at time step {step}, DoF "
                         f"{dof} is too large: its square overflows float64. Give the values "
                         "in smaller units")


def as_trajectory(y, what: str) -> torch.Tensor:
    """A float64 CPU *copy* ``(T, D)`` of an array/tensor (the caller's data is never touched)."""
    t = as_float_tensor(y, what)
    if t.ndim == 1:
        t = t[:, None]
    if t.ndim != 2:
        raise ValueError(f"{what}: expected shape (T, D), got {tuple(t.shape)}")
    if t.shape[0] < 2:
        raise ValueError(f"{what}: has {t.shape[0]} sample(s); at least 2 needed")
    if not torch.isfinite(t).all():
        step, dof = (~torch.isfinite(t)).nonzero()[0].tolist()
        raise ValueError(f"{what}: contains non-finite values (first: {float(t[step, dof])} at "
                         f"time step {step}, DoF {dof})")
    return t


def prepare_trajectories(trajectories, reference) -> tuple[list[torch.Tensor], int,
                                                           list[str] | None]:
    """Checked float64 copies of the demos, the (non-negative) reference index, DoF names.

    Args:
        trajectories: M arrays/tensors ``(T_i, D)``, one ``(M, T, D)`` array, or a
            :class:`Demonstrations`.
        reference: index of the reference demo (negative indices allowed).
    """
    if isinstance(trajectories, Demonstrations):
        trajs = [y.clone() for y in trajectories.trajectories]
        names = trajectories.dof_names
        sources = getattr(trajectories, "sources", None)
    else:
        if isinstance(trajectories, (np.ndarray, torch.Tensor)) and trajectories.ndim == 3:
            trajectories = list(trajectories)
        if isinstance(trajectories, (np.ndarray, torch.Tensor)) and trajectories.ndim == 2 or (
                isinstance(trajectories, (list, tuple)) and trajectories and all(
                    isinstance(y, (list, tuple)) and y and all(
                        isinstance(v, numbers.Real) for v in y) for y in trajectories)):
            raise ValueError(
                "align: trajectories is one 2-D array (or a list of lists of numbers), which is "
                "ambiguous: [np.asarray(y)] for one demo (T, D), or [row[:, None] for row in "
                "np.asarray(y)] for M one-DoF demos; pass a list of (T_i, D) demos")
        trajs = [as_trajectory(y, f"demo {i}") for i, y in enumerate(trajectories)]
        names, sources = None, None

    def where(i: int) -> str:
        return f"demo {i} ({sources[i]})" if sources else f"demo {i}"

    M = len(trajs)
    if M == 0:
        raise ValueError("align: no demonstrations given")
    if isinstance(reference, bool) or not isinstance(reference, (int, np.integer)):
        raise TypeError("align: reference must be a demo index (int), got "
                        f"{type(reference).__name__}")
    if not -M <= int(reference) < M:
        raise ValueError(f"align: reference index {int(reference)} out of range for {M} demos")
    ref = int(reference) % M
    D = trajs[ref].shape[1]
    for i, y in enumerate(trajs):
        if y.shape[1] != D:
            raise ValueError(
                f"align: {where(i)} has {y.shape[1]} DoFs but the reference ({where(ref)}) has "
                f"{D}: all demonstrations must have the same DoFs")
        check_magnitude(y, f"align: {where(i)}")
    return trajs, ref, names


def cost_dofs(dofs, D: int, names) -> list[int]:
    """Column indices of the DoFs (indices or names; None = all) used in an alignment cost."""
    if dofs is None:
        return list(range(D))
    cols = resolve_dofs(dofs, names if names is not None else [f"dof{d}" for d in range(D)],
                        "align: dofs")
    if not cols:
        raise ValueError("align: dofs is empty: the alignment cost needs at least one DoF "
                         "(None = all DoFs)")
    return cols


def dof_scale(ref: torch.Tensor, normalize: bool) -> torch.Tensor:
    """``(D,)`` per-DoF weights 1/std of the reference, so DoFs in different units count alike."""
    if not check_bool("align: normalize", normalize):
        return torch.ones(ref.shape[1], dtype=torch.float64)
    std = ref.std(dim=0)
    return torch.where(std > 1e-12, 1.0 / std.clamp_min(1e-12), torch.ones_like(std))


def warp_trajectory(trajectory, warp) -> torch.Tensor:
    """Evaluate a trajectory at fractional sample indices by linear interpolation.

    Args:
        trajectory: ``(T, D)`` array or tensor.
        warp: ``(K,)`` finite fractional indices in ``[0, T-1]`` (clamped).

    Returns:
        ``(K, D)`` float64 tensor, ``trajectory[warp]`` interpolated linearly.

    Raises:
        ValueError: a warp that is not 1-D or holds NaN/inf.
    """
    y = as_trajectory(trajectory, "warp_trajectory: trajectory")
    w = as_float_tensor(warp, "warp_trajectory: warp")
    if w.ndim > 1:
        raise ValueError(f"warp_trajectory: warp must be (K,), got shape {tuple(w.shape)}")
    w = w.reshape(-1)
    if not bool(torch.isfinite(w).all()):
        k = int((~torch.isfinite(w)).nonzero()[0])
        raise ValueError(f"warp_trajectory: warp must be finite, got {float(w[k])} at reference "
                         f"step {k}")
    w = w.clamp(0, y.shape[0] - 1)
    i0 = w.floor().long().clamp(0, y.shape[0] - 2)
    frac = (w - i0)[:, None]
    return y[i0] + frac * (y[i0 + 1] - y[i0])


def interp_batch(Y: torch.Tensor, lengths: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Differentiable (in ``idx``) linear interpolation of padded demos at fractional indices.

    Args:
        Y: ``(B, Tmax, D)`` demos padded to a common length.
        lengths: ``(B,)`` true lengths ``T_b``; indices are clamped to ``[0, T_b - 1]``.
        idx: ``(B, K)`` fractional sample indices.

    Returns:
        ``(B, K, D)``.
    """
    idx = torch.minimum(idx.clamp_min(0.0), (lengths - 1).to(idx.dtype)[:, None])
    i0 = torch.minimum(idx.detach().floor().long(), (lengths - 2)[:, None]).clamp_min(0)
    frac = (idx - i0.to(idx.dtype))[..., None]
    D = Y.shape[2]
    y0 = torch.gather(Y, 1, i0[..., None].expand(-1, -1, D))
    y1 = torch.gather(Y, 1, (i0 + 1)[..., None].expand(-1, -1, D))
    return y0 + frac * (y1 - y0)
