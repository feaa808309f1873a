"""The Cartesian error measure of the paper (Maeda et al. 2017, eq. 23).

Euclidean distance between end-effector positions, point-wise
(:func:`cartesian_error`) and averaged over time (:func:`mean_cartesian_error`).
Pure tensor functions; no robot model is needed.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..core.shapes import broadcast_shapes

__all__ = ["as_points", "cartesian_error", "mean_cartesian_error"]


def as_points(x, what: str = "points", dtype: torch.dtype | None = None,
              device: str | torch.device | None = None) -> torch.Tensor:
    """Cartesian points as a floating tensor, checked to have 3 coordinates.

    Args:
        x: points ``(..., 3)`` (array-like or tensor).
        what: the argument's name, used in the error message.
        dtype: cast to this dtype; default: keep a floating tensor's dtype, float64 else.
        device: move to this device; default: keep the input's.

    Returns:
        ``(..., 3)`` floating tensor.

    Raises:
        ValueError: the last dimension is not 3 (or ``x`` is a scalar).
    """
    if dtype is not None or device is not None:
        x = torch.as_tensor(x, dtype=dtype, device=device)
    elif not isinstance(x, torch.Tensor):
        x = torch.as_tensor(x)
    if not x.is_floating_point():
        x = x.to(torch.float64)
    if x.ndim == 0 or x.shape[-1] != 3:
        got = "a scalar" if x.ndim == 0 else f"{x.shape[-1]} (shape {tuple(x.shape)})"
        raise ValueError(
            f"{what}: expected 3 coordinates (x, y, z) in the last dimension, got {got}"
        )
    return x


def cartesian_error(p, p_ref) -> torch.Tensor:
    """Euclidean distance between end-effector positions (eq. 23 of Maeda et al. 2017,
    point-wise).

    Args:
        p: positions ``(..., 3)``.
        p_ref: reference positions ``(..., 3)``; broadcast against ``p``.

    Returns:
        ``||p - p_ref||`` ``(...,)`` (broadcast leading shape), in the units of the input.

    Raises:
        ValueError: a last dimension that is not 3, or shapes that do not broadcast.
    """
    p = as_points(p, "p")
    p_ref = as_points(p_ref, "p_ref")
    try:
        broadcast_shapes(p.shape, p_ref.shape)
    except RuntimeError:
        raise ValueError(f"p_ref of shape {tuple(p_ref.shape)} does not broadcast against p of "
                         f"shape {tuple(p.shape)} (one reference point per point, or one "
                         f"for all)") from None
    if p.dtype != p_ref.dtype:
        dt = torch.promote_types(p.dtype, p_ref.dtype)
        p, p_ref = p.to(dt), p_ref.to(dt)
    return torch.linalg.vector_norm(p - p_ref.to(p.device), dim=-1)


def mean_cartesian_error(p, p_ref, dim: int | Sequence[int] = -2) -> torch.Tensor:
    """Time-averaged Cartesian error (eq. 23 of Maeda et al. 2017).

    Args:
        p: positions, e.g. a trajectory ``(..., T, 3)``.
        p_ref: reference positions ``(..., T, 3)``, ``(3,)`` or any shape broadcastable
            against ``p``.
        dim: the axis (or axes) of the broadcast ``(..., T, 3)`` input to average over;
            default ``-2``, the time axis. The coordinate axis (``-1``) is not allowed.

    Returns:
        the mean of :func:`cartesian_error` over ``dim``; e.g. ``(...,)`` for ``(..., T, 3)``.
    """
    d = cartesian_error(p, p_ref)
    ndim_in = d.ndim + 1
    dims = [dim] if isinstance(dim, int) else list(dim)
    out_dims = []
    for k in dims:
        k = int(k)
        if not -ndim_in <= k < ndim_in:
            raise ValueError(f"mean_cartesian_error: dim {k} out of range for {ndim_in}-D input")
        k %= ndim_in
        if k == ndim_in - 1:
            raise ValueError("mean_cartesian_error: cannot average over the coordinate axis (-1)")
        out_dims.append(k)
    return d.mean(dim=tuple(out_dims))
