"""Linear interpolation of sampled trajectories at other abscissae (phases or times).

The one interpolation of the library between the samples of a demo: the held-out scoring
of the regularization choice reads demos at common phases, the nearest-neighbour baseline
resamples its database on a phase grid, and gap filling replaces missing samples from
their measured neighbours.
"""

from __future__ import annotations

import torch

__all__ = ["interpolate"]


def interpolate(x: torch.Tensor, y: torch.Tensor, xq: torch.Tensor) -> torch.Tensor:
    """``y`` sampled at increasing ``x``, read at ``xq``: linear between the two samples
    around each query, held at the end values outside ``[x[0], x[-1]]``.

    Args:
        x: ``(T,)`` increasing abscissae (repeated values allowed: the later one is used).
        y: ``(T,)`` or ``(T, C)`` values (a NaN sample makes the queries next to it NaN).
        xq: ``(n,)`` query abscissae.

    Returns:
        ``(n,)`` or ``(n, C)``, like ``y``; a one-sample ``y`` is held everywhere.
    """
    if x.shape[0] == 1:
        return y[:1].expand(xq.shape[0], *y.shape[1:]).clone()
    j = torch.searchsorted(x, xq).clamp(1, x.shape[0] - 1)
    x0, x1 = x[j - 1], x[j]
    t = ((xq - x0) / (x1 - x0).clamp_min(torch.finfo(x.dtype).tiny)).clamp(0, 1)
    if y.ndim > 1:
        t = t.reshape(-1, *([1] * (y.ndim - 1)))
    return (1 - t) * y[j - 1] + t * y[j]
