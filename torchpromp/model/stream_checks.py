"""The checks and warnings of the streaming phase estimator
(:class:`~torchpromp.model.online_phase.PhaseEstimatingOnlineConditioner`): its arguments
(a time stamp, ``prune_margin``), the size of its state, and whether a live loop keeps up.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import torch

from ..core.memory import physical_memory
from ..core.observation_inputs import check_has_values
from .phase_estimation import real_scalar

__all__ = [
    "LAG_WARN_SECONDS",
    "STATE_WARN_BYTES",
    "LagMonitor",
    "check_state_size",
    "checked_margin",
    "checked_time",
]

logger = logging.getLogger("torchpromp.model.online_phase")

#: a candidate state larger than this [bytes] is logged as a warning
STATE_WARN_BYTES = 2**30
#: a live loop this many seconds [s] behind the stream is logged as falling behind
LAG_WARN_SECONDS = 0.5


def checked_time(t) -> float:
    """The time stamp of ``update`` as a finite float, or an error naming it."""
    if isinstance(t, bool) or isinstance(t, torch.Tensor) and t.dtype == torch.bool:
        raise TypeError(f"update: time must be a number [s], got {t!r}")
    check_has_values(t, "update: time")
    if isinstance(t, (str, bytes, complex)) or t is None:
        raise TypeError(f"update: time must be a real number [s], got {t!r}")
    try:
        t = float(t.detach() if isinstance(t, torch.Tensor) else t)
    except (TypeError, ValueError, RuntimeError):
        raise TypeError(f"update: time must be one real number [s], got {t!r}") from None
    if not math.isfinite(t):
        raise ValueError(f"update: time must be finite, got {t}")
    return t


def checked_margin(margin) -> float | None:
    """``prune_margin`` as a positive float, or None; an error naming it."""
    if margin is None:
        return None
    if isinstance(margin, np.ndarray) and margin.ndim == 0:
        margin = margin[()]
    margin = real_scalar(margin)
    if isinstance(margin, bool) or not isinstance(margin, (int, float, np.integer,
                                                           np.floating)):
        raise TypeError(f"prune_margin must be a number of nats or None, got {margin!r}")
    try:
        value = float(margin)
    except OverflowError:
        value = math.inf
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"prune_margin must be a positive, finite number of nats or None "
                         f"(None: no pruning), got {margin!r}")
    return value


def check_state_size(A: int, O: int, K: int, PN: int, dtype: torch.dtype) -> None:
    """Refuse an ``(A * O, K, PN, PN)`` state larger than the machine's memory; warn above
    :data:`STATE_WARN_BYTES`, with the square grid that would fit.

    Args:
        A: speed candidates.
        O: offsets.
        K: components.
        PN: observed weights.
        dtype: the model's dtype.
    """
    size = torch.finfo(dtype).bits // 8
    nbytes = A * O * K * PN * PN * size
    side = max(1, math.isqrt(STATE_WARN_BYTES // (K * PN * PN * size)))
    if nbytes > physical_memory():
        raise ValueError(
            f"PhaseEstimatingOnlineConditioner: {A} x {O} candidates x {K} components of "
            f"{PN} observed weights would hold {nbytes / 2**30:.3g} GiB, more than this "
            f"machine's memory; pass coarser speed_factors / n_offsets ({side} x {side} "
            f"candidates fit in {STATE_WARN_BYTES / 2**30:.0f} GiB) or fewer dofs")
    if nbytes > STATE_WARN_BYTES:
        logger.warning(
            "PhaseEstimatingOnlineConditioner: %d x %d candidates x %d components of "
            "%d observed weights hold %.2f GiB, and every update rewrites them (its time "
            "grows with the state); pass coarser speed_factors / n_offsets (%d x %d "
            "candidates fit in %.0f GiB: speed_factors=np.geomspace(0.5, 2, %d), "
            "n_offsets=%d) or fewer dofs (README, 'Phase (speed) estimation')", A, O, K,
            PN, nbytes / 2**30, side, side, STATE_WARN_BYTES / 2**30, side, side)


class LagMonitor:
    """Whether a live loop that runs the updates one after the other keeps up: its queue
    grows by each update's time and drains with the stream's (never below empty, so a pause
    in the stream saves nothing up); logged once above :data:`LAG_WARN_SECONDS` (the first
    updates, before the posterior concentrates, are the slowest)."""

    def __init__(self):
        self.backlog, self.last_t, self.warned = 0.0, None, False

    def add(self, seconds: float, t: float, since_first: float, grid: tuple,
            n_active: int) -> None:
        """Count one update.

        Args:
            seconds: its compute time.
            t: its time stamp [s].
            since_first: ``t`` after the stream's first observation [s].
            grid: ``(speeds, offsets)`` of the candidate grid (for the message).
            n_active: candidate-component pairs still updated.
        """
        gap = 0.0 if self.last_t is None else t - self.last_t
        self.backlog = max(0.0, self.backlog - gap) + seconds
        self.last_t = t
        if self.warned or self.backlog <= LAG_WARN_SECONDS:
            return
        self.warned = True
        when = ("by its first update alone" if since_first <= 0 else
                f"{since_first:.3g} s after its first observation")
        fewer = grid[0] * grid[1] / 81
        coarse = (f"a coarser grid (speed_factors=np.geomspace(0.5, 2, 9), n_offsets=9: "
                  f"{fewer:.2g}x fewer candidates), " if fewer > 1.5 else "")
        logger.warning(
            "PhaseEstimatingOnlineConditioner: the timing updates of the %d x %d candidates "
            "(%d of them still updated) have a live loop %.3g s behind the stream %s. Pass "
            "%sonly the DoFs that move (dofs=[...]: the cost grows with their number "
            "squared), or call update() from a worker thread (it releases the GIL) (README, "
            "'Phase (speed) estimation')", *grid, n_active, self.backlog, when, coarse)
