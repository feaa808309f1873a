"""Which observations the timing likelihood reads: at most one per time bin.

The likelihood of eq. (18) treats the observed samples as independent given one candidate
timing ``(alpha, t0)``. A recording is not: its errors about the model are correlated over
time (within-demo speed changes, the detail the basis does not represent), so sampling the
same observed segment more densely adds no timing information, but it multiplies the
weight of those correlated errors. The estimate then drifts with the sampling rate (the
seventh audit, docs/notes/reliability.md: one segment at 30 samples gave ``alpha`` 0.82,
the truth; at 200, 0.72; at 3000, 0.54), and its likelihood temperature, chosen by the fit
on held-out demos sampled at :data:`CALIBRATION_SAMPLES_PER_DURATION` samples per mean demo
duration (:mod:`torchpromp.model.timing_calibration`), no longer says how far to trust it.

So the timing is scored on the observations thinned to that density: the time axis, from
the first observed time, is cut into bins of ``spacing`` seconds, and the first observation
of each DoF in each bin is kept (streams of several sensors, each seeing some DoFs, keep
every DoF). The default spacing is ``alpha_min * duration_ /
CALIBRATION_SAMPLES_PER_DURATION``, the calibration spacing of the fastest candidate speed
``alpha_min`` of the grid (0.5 by default: ``duration_ / 56``): whichever candidate is
true, the rows read are at least as dense over the movement's own duration as the held-out
demos the temperature was calibrated on. A stream at or below that density is read whole
(E10's 10 samples of the first quarter of a demo played at x0.75 are). The kept entries
depend only on the times before them, so the online estimator keeps the entries the batch
one keeps. Only the timing estimate and recognition read them; conditioning at the
estimated phases uses every observation (dense samples at known phases are no worse, docs/notes/quality.md).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .observations import noise_matrix

__all__ = ["BIN_EDGE_TOLERANCE", "CALIBRATION_SAMPLES_PER_DURATION", "MIN_SPACING", "resolve_spacing",
           "thinned_noise", "time_bin", "timing_entries"]

#: the density [samples per mean demo duration] at which the timing temperature is
#: calibrated: 15 samples evenly spaced over the first half of a held-out demo
#: (``timing_calibration.N_POINTS``, ``PREFIX``), 14 intervals in half a duration
CALIBRATION_SAMPLES_PER_DURATION = 28
#: the smallest bin width [s] accepted (below it, time / width overflows for ordinary
#: time stamps; ``None`` reads every sample)
MIN_SPACING = 1e-9
#: added to ``time / spacing`` before the floor: a time on a bin edge (0.3 s with bins of
#: 0.1 s, 2.9999999999999996 in floating point) opens its bin, online and in batch alike
BIN_EDGE_TOLERANCE = 1e-9


def resolve_spacing(spacing, duration: float, fastest: float = 1.0) -> float | None:
    """The bin width [s] of the timing observations.

    Args:
        spacing: ``"auto"`` (``fastest * duration / CALIBRATION_SAMPLES_PER_DURATION``),
            None (every observation, no thinning) or a number of seconds of at least
            :data:`MIN_SPACING` (a numpy or 0-d torch scalar too).
        duration: the mean demo duration ``duration_`` [s].
        fastest: the smallest candidate speed factor ``alpha`` of the grid.

    Returns:
        the width [s], or None.
    """
    if spacing is None:
        return None
    if isinstance(spacing, str):
        if spacing != "auto":
            raise ValueError(f"timing_spacing must be 'auto', None or a number of seconds "
                             f"> 0, got {spacing!r}")
        return float(fastest) * float(duration) / CALIBRATION_SAMPLES_PER_DURATION
    if isinstance(spacing, (np.generic, torch.Tensor)) and np.ndim(spacing) == 0:
        spacing = spacing.item()                    # numpy and 0-d torch scalars
    if isinstance(spacing, bool) or not isinstance(spacing, (int, float)):
        raise TypeError(f"timing_spacing must be 'auto', None or a number of seconds > 0, "
                        f"got {spacing!r}")
    try:
        width = float(spacing)
    except (OverflowError, TypeError, ValueError):
        raise ValueError(f"timing_spacing must be a finite number of seconds > 0, got "
                         f"{spacing!r}") from None
    if not (math.isfinite(width) and width > 0):
        raise ValueError(f"timing_spacing must be a finite number of seconds > 0, got "
                         f"{spacing!r}")
    if width < MIN_SPACING:
        raise ValueError(f"timing_spacing={width!r} s is below {MIN_SPACING:g} s; pass None "
                         "to read every observation")
    return width


def time_bin(t_rel: float, spacing: float | None) -> int | None:
    """The bin of a time ``t_rel`` [s] after the first observed one (None: no bins).

    Args:
        t_rel: seconds since the first observed time (>= 0 for a stream in time order).
        spacing: the bin width [s], or None.
    """
    if spacing is None:
        return None
    return math.floor(t_rel / spacing + BIN_EDGE_TOLERANCE)


def timing_entries(times: torch.Tensor, values: torch.Tensor, spacing: float | None):
    """The entries the timing likelihood reads: the first observation of each DoF in each
    time bin.

    Args:
        times: ``(n,)`` time stamps [s] (any order), relative to the first observed time.
        values: ``(n, P)`` observations (NaN = missing).
        spacing: the bin width [s], or None (every observed entry).

    Returns:
        ``(rows (m,), keep (m, P))``: the rows with a kept entry, in time order (ties: the
        earlier row), and which of their entries are kept (observed ones only).
    """
    observed = ~torch.isnan(values)
    order = torch.sort(times, stable=True).indices
    seen = observed[order]                                            # (n, P) in time order
    if spacing is None:
        keep = seen
    else:
        bins = torch.floor(times[order].to(torch.float64) / spacing + BIN_EDGE_TOLERANCE)
        keep = torch.zeros_like(seen)
        for j in range(values.shape[-1]):
            idx = torch.nonzero(seen[:, j]).squeeze(-1)
            if idx.numel():
                b = bins[idx]
                first = torch.ones_like(b, dtype=torch.bool)
                first[1:] = b[1:] != b[:-1]
                keep[idx[first], j] = True
    any_kept = keep.any(-1)
    return order[any_kept], keep[any_kept]


def thinned_noise(noise, rows: torch.Tensor, n: int, P: int, default: torch.Tensor):
    """The noise argument for the kept rows: a whole-sequence ``(..., n*P, n*P)`` matrix is
    reduced to the kept rows' entries; every other form applies per time step and is
    returned as given.

    Args:
        noise: None, a scalar, ``(P,)``, ``(P, P)`` or ``(..., n*P, n*P)`` (time-major), as
            :func:`~torchpromp.core.observations.noise_matrix` (checked there).
        rows: ``(m,)`` the kept rows.
        n: the number of rows the noise was given for.
        P: DoFs per row.
        default: ``(P,)`` default variances (the check's dtype and device).

    Returns:
        the noise for the m kept rows.
    """
    matrix, whole = noise_matrix(noise, P, n, default, "values noise")
    if not whole:
        return noise
    entries = (rows.to(matrix.device)[:, None] * P
               + torch.arange(P, device=matrix.device)).reshape(-1)
    return matrix[..., entries, :][..., entries]
