"""The candidate grids of phase estimation and the phase of an observation under a candidate.

A candidate is a speed factor ``alpha`` (a duration scale) and a start time ``t0``; the
phase of an observation at time ``t`` under it is ``clip((t - t0) / (alpha * T_mean), 0,
1)`` (:func:`candidate_phases`, :mod:`.phase` for the estimate on the grid).
"""

from __future__ import annotations

import math

import torch

from .observation_inputs import check_has_values

__all__ = ["LIVE_GRID", "OFFSET_RANGE", "REFINE_POINTS", "SPEED_RANGE", "candidate_phases", "check_grid",
           "default_offsets", "default_speed_factors", "refine_grid"]

#: default speed factors: geometric grid over [0.5, 2] (steps of ~5 %)
SPEED_RANGE = (0.5, 2.0, 29)
#: default offsets: ``t_first + T_mean * linspace(-0.5, 0.5, 51)`` (steps of 0.02 T_mean): a
#: stream that joined the movement late (up to half of it) or began before it (a human who
#: waits, then moves); the start-time prior (:mod:`.phase_prior`) keeps the first
#: observation the most probable start
OFFSET_RANGE = (-0.5, 0.5, 51)
#: points per axis of the refinement grid
REFINE_POINTS = 11
#: the live default of :class:`~torchpromp.PhaseEstimatingOnlineConditioner`: 15 speeds over
#: the same [0.5, 2] (steps of ~10 %) x 17 offsets (steps of 0.0625 T_mean), 5.8x fewer
#: candidates; on 11 held-out streams of 3 scenarios the robot's error moved by 0.5 % on
#: average against the full grid (docs/notes/phase_estimation.md, "The live grid"): the
#: timing posterior is wider than the finer steps, and a live loop has no time to refine
LIVE_GRID = (15, 17)


def check_grid(grid, name: str, positive: bool, dtype=torch.float64, device=None):
    """A candidate grid as a sorted 1-D tensor of distinct finite values.

    Args:
        grid: sequence or tensor of candidate values.
        name: its name in error messages (``"speed_factors"``, ``"offsets"``).
        positive: require every value > 0 (speed factors).
        dtype: dtype of the result.
        device: device of the result.

    Returns:
        ``(G,)`` sorted, duplicates removed.
    """
    if isinstance(grid, (str, bytes)):
        raise TypeError(f"{name} must be a sequence of numbers, got {grid!r}")
    check_has_values(grid, name)
    try:
        if torch.as_tensor(grid).dtype == torch.bool:
            raise TypeError(f"{name} must be numbers, not booleans, got {grid!r}")
        g = torch.as_tensor(grid, dtype=dtype, device=device)
    except (TypeError, ValueError) as exc:
        if "booleans" in str(exc):
            raise
        raise TypeError(f"{name} must be a sequence of numbers, got {grid!r}") from exc
    if g.ndim == 0:
        g = g[None]
    if g.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {tuple(g.shape)}")
    if g.numel() == 0:
        raise ValueError(f"{name} is empty: give at least one candidate")
    if not bool(torch.isfinite(g).all()):
        raise ValueError(f"{name} must be finite, got {g.tolist()}")
    if positive and bool((g <= 0).any()):
        raise ValueError(f"{name} must be > 0 (a speed factor scales the duration), got "
                         f"{g.tolist()}")
    return torch.unique(g, sorted=True)


def default_speed_factors(dtype=torch.float64, device=None, n: int | None = None
                          ) -> torch.Tensor:
    """The default speed grid: ``SPEED_RANGE`` points geometric over [0.5, 2].

    Args:
        dtype: dtype of the result.
        device: device of the result (default the CPU).
        n: the number of points (default 29; the live grid's 15, ``LIVE_GRID``); 1 gives
            the demos' own speed, 1.0.

    Returns:
        ``(n,)`` speed factors.

    Raises:
        ValueError: ``n`` is not a positive integer.
    """
    lo, hi, count = SPEED_RANGE
    n = count if n is None else _count("n", n)
    if n == 1:
        return torch.ones(1, dtype=dtype, device=device)
    return torch.logspace(math.log10(lo), math.log10(hi), n, dtype=dtype, device=device)


def _count(name: str, n) -> int:
    """A grid's number of points: a positive integer (bools refused)."""
    if isinstance(n, bool) or not isinstance(n, int) and not (
            hasattr(n, "__index__") and not isinstance(n, float)):
        raise ValueError(f"{name} must be a positive integer, got {n!r}")
    if int(n) < 1:
        raise ValueError(f"{name} must be a positive integer, got {n!r}")
    return int(n)


def default_offsets(t_first: float, duration: float, dtype=torch.float64,
                    device=None, n: int | None = None) -> torch.Tensor:
    """The default offset grid ``t_first + duration * linspace(-0.5, 0.5, n)``: ``(n,)``.

    Args:
        t_first: time of the first observation [s].
        duration: ``T_mean`` [s].
        dtype: dtype of the result.
        device: device of the result.
        n: the number of offsets (default 51: steps of 0.02 ``T_mean``); the point nearest
            ``t_first`` is moved onto it, so the grid always holds "the movement starts
            with the first observation".
    """
    lo, hi, count = OFFSET_RANGE
    n = count if n is None else _count("n", n)
    rel = torch.linspace(lo, hi, n, dtype=dtype, device=device) if n > 1 else \
        torch.zeros(1, dtype=dtype, device=device)
    # of two points equally near t_first the later one moves (an even n keeps the most
    # negative offset: a stream that joined the movement late)
    rel[n - 1 - int(rel.abs().flip(0).argmin())] = 0.0
    return t_first + duration * rel


def candidate_phases(times: torch.Tensor, speed_factors: torch.Tensor,
                     offsets: torch.Tensor, duration: float) -> torch.Tensor:
    """Phases ``clip((t - t0) / (alpha * T_mean), 0, 1)`` of every observation per candidate.

    Args:
        times: ``(n,)`` observation times [s].
        speed_factors: ``(A,)`` candidate alphas (> 0).
        offsets: ``(O,)`` candidate start times t0 [s].
        duration: ``T_mean`` [s].

    Returns:
        ``(A, O, n)``.
    """
    span = speed_factors[:, None, None] * float(duration)
    return ((times - offsets[:, None]) / span).clamp(0.0, 1.0)


def refine_grid(grid: torch.Tensor, index: int, n_points: int = REFINE_POINTS) -> torch.Tensor:
    """A finer grid between the neighbours of ``grid[index]``. At an edge of the grid, it
    spans the edge and its neighbour.

    Args:
        grid: ``(G,)`` sorted coarse grid.
        index: the index of the coarse best point.
        n_points: points of the finer grid (default ``REFINE_POINTS``).

    Returns:
        ``(n_points,)`` (or ``(1,)``, a copy, for a one-point grid).
    """
    G = grid.shape[0]
    if G == 1:
        return grid.clone()
    lo, hi = grid[max(index - 1, 0)], grid[min(index + 1, G - 1)]
    return torch.linspace(float(lo), float(hi), int(n_points), dtype=grid.dtype,
                          device=grid.device)
