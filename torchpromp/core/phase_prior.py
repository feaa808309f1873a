"""The timing prior of phase estimation and recognition with the timing marginalized.

See :mod:`torchpromp.core.phase` (module notes, "Prior" and "Recognition"): over the speed
factor ``alpha`` (a duration scale), ``p(log alpha) = (1 - eps) N(log alpha; 0, s^2) + eps
U(log alpha)`` with ``s`` the spread of the training demos' log durations and a broad floor
``eps``; over the start time, ``p(t0) = (1 - eps) N(t0; t_first, (s T_mean)^2) + eps
U(t0)`` around the first observation; ``p(k | y*) ∝ w_k sum_c p(c) p(y* | k, c)`` over the
candidates c (eq. 16, 18).
"""

from __future__ import annotations

import math

import torch

from .conditioning import mixture_probs

__all__ = ["MIN_SPEED_LOG_STD", "SPEED_PRIOR_FLOOR", "check_speed_prior", "check_temperature",
           "duration_log_std", "marginal_recognition", "offset_log_prior", "speed_log_prior"]

#: weight of the broad (log-uniform over the grid) part of the speed prior
SPEED_PRIOR_FLOOR = 0.05
#: smallest spread (std of log alpha) of the learned speed prior: the default grid's
#: spacing (~5 %), so that demos of equal durations still give a prior a grid cell wide
MIN_SPEED_LOG_STD = 0.05


def duration_log_std(durations) -> float:
    """The spread of the learned speed prior: the std of the log demo durations.

    Args:
        durations: ``(M,)`` demo durations [s] (> 0).

    Returns:
        ``max(std(log durations), MIN_SPEED_LOG_STD)``; ``MIN_SPEED_LOG_STD`` for fewer
        than two demos.
    """
    d = torch.as_tensor(durations, dtype=torch.float64).reshape(-1)
    if d.numel() < 2:
        return MIN_SPEED_LOG_STD
    if not bool((d > 0).all()) or not bool(torch.isfinite(d).all()):
        raise ValueError(f"durations must be finite and > 0, got {d.tolist()}")
    return max(float(torch.log(d).std()), MIN_SPEED_LOG_STD)


def check_speed_prior(log_std, floor) -> None:
    """Check the speed prior's arguments (:func:`speed_log_prior`); ``ValueError`` if bad.

    Args:
        log_std: None (flat prior) or the spread ``s > 0``.
        floor: the weight ``eps`` of the broad part, in [0, 1].
    """
    if log_std is not None and (isinstance(log_std, bool) or not isinstance(
            log_std, (int, float)) or not 0 < log_std < math.inf):
        raise ValueError(f"speed_prior_std must be None, 'auto' or a number > 0, got "
                         f"{log_std!r}")
    if isinstance(floor, bool) or not isinstance(floor, (int, float)) or \
            not 0 <= floor <= 1:
        raise ValueError(f"speed_prior_floor must be a number in [0, 1], got {floor!r}")


def speed_log_prior(speed_factors: torch.Tensor, log_std: float | None,
                    floor: float = SPEED_PRIOR_FLOOR, support=None) -> torch.Tensor:
    """Log density of the speed prior ``(1 - eps) N(log a; 0, s^2) + eps U(log a)`` at the
    candidates (module notes).

    Args:
        speed_factors: ``(A,)`` candidate alphas (> 0).
        log_std: the spread ``s`` (std of log alpha), or None for the flat prior.
        floor: ``eps``, the weight of the log-uniform part over ``support``.
        support: ``(lo, hi)`` speed range of the uniform part; default the grid's range
            (a one-point or degenerate range gives the uniform part unit density).

    Returns:
        ``(A,)`` log densities in ``log alpha`` (not normalized over the grid; zeros for
        the flat prior).
    """
    check_speed_prior(log_std, floor)
    la = torch.log(speed_factors)
    if log_std is None:
        return torch.zeros_like(la)
    lo, hi = (float(speed_factors.min()), float(speed_factors.max())) if support is None \
        else (float(support[0]), float(support[1]))
    return _gauss_with_floor(la, 0.0, float(log_std), floor,
                             math.log(hi) - math.log(lo))


def _gauss_with_floor(x: torch.Tensor, centre: float, spread: float, floor: float,
                      width: float) -> torch.Tensor:
    """``log((1 - floor) N(x; centre, spread^2) + floor / width)`` (a uniform part of unit
    density when ``width`` is 0): the form of both timing priors."""
    log_u = -math.log(width) if width > 0 else 0.0
    log_g = -0.5 * ((x - centre) / spread).pow(2) - math.log(spread * math.sqrt(2 * math.pi))
    parts = []
    if floor < 1:
        parts.append(math.log1p(-floor) + log_g)
    if floor > 0:
        parts.append(torch.full_like(x, math.log(floor) + log_u))
    out = torch.stack(parts).logsumexp(0)
    if x.numel() and not bool(torch.isfinite(out).any()):
        raise ValueError(f"the timing prior is 0 on every candidate of the grid (spread "
                         f"{spread:.3g} with speed_prior_floor={floor:g}): give a larger "
                         f"speed_prior_std or a floor > 0")
    return out


def offset_log_prior(offsets: torch.Tensor, t_first: float, scale: float | None,
                     floor: float = SPEED_PRIOR_FLOOR, support=None) -> torch.Tensor:
    """Log density of the start-time prior ``(1 - eps) N(t0; t_first, scale^2) + eps
    U(t0)`` at the candidate offsets (module notes).

    The first observation is the most probable start (a recording that begins with the
    movement, as the demos' own phase 0 does); ``scale = s T_mean`` is the size of the
    demos' own timing variation, and the floor keeps starts well after the first
    observation (a human who waits, then moves) reachable when the data say so.

    Args:
        offsets: ``(O,)`` candidate start times [s].
        t_first: time of the first observation [s].
        scale: the spread [s], or None for the flat prior.
        floor: ``eps``, the weight of the uniform part over ``support``.
        support: ``(lo, hi)`` [s] of the uniform part; default the grid's range (a
            one-point range gives the uniform part unit density).

    Returns:
        ``(O,)`` log densities (not normalized over the grid; zeros for the flat prior).
    """
    if scale is None:
        return torch.zeros_like(offsets)
    if not 0 < scale < math.inf:
        raise ValueError(f"offset prior: the spread must be a number > 0, got {scale!r}")
    check_speed_prior(1.0, floor)
    lo, hi = (float(offsets.min()), float(offsets.max())) if support is None \
        else (float(support[0]), float(support[1]))
    return _gauss_with_floor(offsets, float(t_first), float(scale), floor, max(hi - lo, 0.0))


def marginal_recognition(component_log_likelihood: torch.Tensor, log_weights: torch.Tensor,
                         log_prior: torch.Tensor):
    """``p(k | y*)`` with the timing integrated out over a grid (eq. 16, 18).

    Args:
        component_log_likelihood: ``(A, O, K)`` ``log p(y* | k, alpha, t0)``.
        log_weights: ``(K,)`` log mixture weights.
        log_prior: ``(A,)`` log prior of the speed candidates (any normalization); flat
            over the offsets (the start-time prior is the timing estimate's only: see
            :mod:`torchpromp.core.phase`, "Prior").

    Returns:
        ``(log_marginal (K,), probs (K,))``: ``log sum_c p(c) p(y* | k, c)`` with the
        prior normalized over the grid, and ``p(k | y*)``.
    """
    A, O, K = component_log_likelihood.shape
    lp = log_prior - torch.logsumexp(log_prior, 0) - math.log(O)
    ll = torch.nan_to_num(component_log_likelihood, nan=-math.inf)
    lk = torch.logsumexp((ll + lp[:, None, None]).reshape(A * O, K), 0)
    if not bool(torch.isfinite(lk).any()):
        raise ValueError("phase estimation: no candidate has a finite likelihood (check the "
                         "observations and the noise)")
    return lk, mixture_probs(log_weights, lk)


def check_temperature(temperature) -> float:
    """A checked likelihood temperature ``tau`` of the timing posterior
    ``p(c | y*, C) ∝ p(c) p(y* | C, c)^tau`` (:mod:`torchpromp.core.phase`, "Temperature").

    Args:
        temperature: a positive finite number (1: the likelihood of eq. 18 as it is).

    Returns:
        ``float(temperature)``.

    Raises:
        ValueError: not a positive finite number.
    """
    if isinstance(temperature, bool) or not isinstance(temperature, (int, float)) or not (
            math.isfinite(temperature) and temperature > 0):
        raise ValueError(f"temperature: expected a positive finite number (1 = the plain "
                         f"likelihood), got {temperature!r}")
    return float(temperature)
