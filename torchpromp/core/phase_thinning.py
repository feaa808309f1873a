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
the first observed time, is cut into bins of ``spacing`` seconds, and the first observed
row of each bin is kept. The default spacing is ``alpha_min * duration_ /
CALIBRATION_SAMPLES_PER_DURATION``, the calibration spacing of the fastest candidate speed
``alpha_min`` of the grid (0.5 by default: ``duration_ / 56``): whichever candidate is
true, the rows read are at least as dense over the movement's own duration as the held-out
demos the temperature was calibrated on. A stream at or below that density is read whole
(E10's 10 samples of the first quarter of a demo played at x0.75 are). The kept rows depend only on the
times before them, so the online estimator keeps the same rows as the batch one. Only the
timing estimate and recognition read the thinned rows; conditioning at the estimated phases
uses every observation (dense samples at known phases are no worse, docs/notes/quality.md).
"""

from __future__ import annotations

import math

import torch

from .observations import noise_matrix

__all__ = ["CALIBRATION_SAMPLES_PER_DURATION", "resolve_spacing", "thinned_noise", "time_bin",
           "timing_rows"]

#: the density [samples per mean demo duration] at which the timing temperature is
#: calibrated: 15 samples evenly spaced over the first half of a held-out demo
#: (``timing_calibration.N_POINTS``, ``PREFIX``), 14 intervals in half a duration
CALIBRATION_SAMPLES_PER_DURATION = 28


def resolve_spacing(spacing, duration: float, fastest: float = 1.0) -> float | None:
    """The bin width [s] of the timing observations.

    Args:
        spacing: ``"auto"`` (``fastest * duration / CALIBRATION_SAMPLES_PER_DURATION``),
            None (every observation, no thinning) or a number of seconds > 0.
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
    if isinstance(spacing, bool) or not isinstance(spacing, (int, float)):
        raise TypeError(f"timing_spacing must be 'auto', None or a number of seconds > 0, "
                        f"got {spacing!r}")
    if not (math.isfinite(spacing) and spacing > 0):
        raise ValueError(f"timing_spacing must be a finite number of seconds > 0, got "
                         f"{spacing!r}")
    return float(spacing)


def time_bin(t_rel: float, spacing: float | None) -> int | None:
    """The bin of a time ``t_rel`` [s] after the first observed one (None: no bins).

    Args:
        t_rel: seconds since the first observed time (>= 0 for a stream in time order).
        spacing: the bin width [s], or None.
    """
    if spacing is None:
        return None
    return math.floor(t_rel / spacing + 1e-9)


def timing_rows(times: torch.Tensor, values: torch.Tensor, spacing: float | None) -> torch.Tensor:
    """The rows the timing likelihood reads: the first observed row of each time bin.

    Args:
        times: ``(n,)`` time stamps [s] (any order), relative to the first observed time.
        values: ``(n, P)`` observations; a row with every entry NaN is not observed.
        spacing: the bin width [s], or None (every observed row).

    Returns:
        ``(m,)`` the kept row indices, in time order (ties: the earlier row).
    """
    observed = ~torch.isnan(values).all(-1) if values.ndim == 2 else ~torch.isnan(values)
    idx = torch.nonzero(observed).squeeze(-1)
    idx = idx[torch.sort(times[idx], stable=True).indices]
    if spacing is None or idx.numel() < 2:
        return idx
    bins = torch.floor(times[idx].to(torch.float64) / spacing + 1e-9)
    first = torch.ones_like(bins, dtype=torch.bool)
    first[1:] = bins[1:] != bins[:-1]
    return idx[first]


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
    matrix, whole = noise_matrix(noise, P, n, default)
    if not whole:
        return noise
    entries = (rows.to(matrix.device)[:, None] * P
               + torch.arange(P, device=matrix.device)).reshape(-1)
    return matrix[..., entries, :][..., entries]
