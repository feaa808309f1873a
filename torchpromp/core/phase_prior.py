"""The timing prior of phase estimation and recognition with the timing marginalized.

See :mod:`torchpromp.core.phase` (module notes, "Prior" and "Recognition"): over the speed
factor ``alpha`` (a duration scale), given component k, ``p(log alpha | k) = (1 - eps)
N(log alpha; c_k, s_k^2) + eps U(log alpha)`` with ``c_k`` the typical log duration of k's
training demos, ``s_k`` their spread (pooled within the components) and a broad floor
``eps``; over the start time, ``p(t0) = (1 - eps) N(t0; t_first, (s T_mean)^2) + eps
U(t0)`` around the first observation; ``p(k | y*) ∝ w_k sum_c p(c | k) p(y* | k, c)`` over the
candidates c (eq. 16, 18).
"""

from __future__ import annotations

import math

import torch

from .conditioning import mixture_probs

__all__ = ["MIN_SPEED_LOG_STD", "SPEED_PRIOR_FLOOR", "check_speed_prior", "check_temperature",
           "component_speed_log_prior", "duration_log_stats", "duration_log_std",
           "marginal_recognition", "offset_log_prior", "recognition_terms", "speed_log_prior",
           "speed_log_priors"]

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


def duration_log_stats(durations, resp: torch.Tensor):
    """Each component's speed prior from its demos' durations (module notes, "Prior").

    The log durations ``x_i`` of the M demos, with the fit's responsibilities ``r_ik``:
    component k's centre is its weighted mean ``m_k`` minus the mean of all ``x_i`` (so
    that one component has centre 0, the shared prior), the spread is pooled within the
    components, ``s^2 = sum_ik r_ik (x_i - m_k)^2 / (M - K)`` (tasks of different typical
    durations do not widen it), and component k's prior spread is the predictive
    ``s sqrt(1 + 1 / n_k)`` of a new demo's log duration (``n_k = sum_i r_ik``: the centre
    is estimated from ``n_k`` demos).

    Args:
        durations: ``(M,)`` demo durations [s] (> 0).
        resp: ``(M, K)`` responsibilities (rows sum to 1).

    Returns:
        ``(centres (K,), spreads (K,), s)``: float64 tensors of ``log alpha`` and the pooled
        spread ``s`` (at least :data:`MIN_SPEED_LOG_STD`; for ``M <= K`` the spread of all
        the durations, :func:`duration_log_std`). A component without demos (``n_k = 0``)
        gets centre 0 and spread ``s``.
    """
    d = torch.as_tensor(durations, dtype=torch.float64).reshape(-1)
    r = torch.as_tensor(resp).detach().to(dtype=torch.float64, device="cpu")
    if r.ndim != 2 or r.shape[0] != d.numel():
        raise ValueError(f"duration_log_stats: expected ({d.numel()}, K) responsibilities, "
                         f"got {tuple(r.shape)}")
    M, K = r.shape
    s = duration_log_std(d)                                 # checks the durations
    x = torch.log(d)
    nk = r.sum(0)
    has = nk > 1e-12
    m = torch.where(has, (r * x[:, None]).sum(0) / nk.clamp_min(1e-300), x.mean())
    if M > K:
        s = max(math.sqrt(float((r * (x[:, None] - m).pow(2)).sum()) / (M - K)),
                MIN_SPEED_LOG_STD)
    spreads = torch.where(has, s * torch.sqrt(1 + 1 / nk.clamp_min(1e-300)),
                          torch.full_like(nk, s))
    return m - x.mean(), spreads, s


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
                    floor: float = SPEED_PRIOR_FLOOR, support=None,
                    centre: float = 0.0) -> torch.Tensor:
    """Log density of the speed prior ``(1 - eps) N(log a; c, s^2) + eps U(log a)`` at the
    candidates (module notes).

    Args:
        speed_factors: ``(A,)`` candidate alphas (> 0).
        log_std: the spread ``s`` (std of log alpha), or None for the flat prior.
        floor: ``eps``, the weight of the log-uniform part over ``support``.
        support: ``(lo, hi)`` speed range of the uniform part; default the grid's range
            (a one-point or degenerate range gives the uniform part unit density).
        centre: ``c``, the most probable ``log alpha`` (0: the mean demo duration).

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
    return _gauss_with_floor(la, float(centre), float(log_std), floor,
                             math.log(hi) - math.log(lo))


def component_speed_log_prior(speed_factors: torch.Tensor, centres, spreads,
                              floor: float = SPEED_PRIOR_FLOOR, support=None) -> torch.Tensor:
    """Each component's speed prior (:func:`speed_log_prior` with its own centre and
    spread, :func:`duration_log_stats`) at the candidates.

    Args:
        speed_factors: ``(A,)`` candidate alphas (> 0).
        centres: ``(K,)`` centres ``c_k`` of ``log alpha``.
        spreads: ``(K,)`` spreads ``s_k`` (> 0).
        floor: ``eps``.
        support: ``(lo, hi)`` of the uniform parts (default the grid's range).

    Returns:
        ``(A, K)`` log densities (not normalized over the grid).
    """
    c, s = [float(v) for v in centres], [float(v) for v in spreads]
    if len(c) != len(s) or not c:
        raise ValueError(f"speed prior: {len(c)} centres and {len(s)} spreads; expected one "
                         "of each per component")
    return torch.stack([speed_log_prior(speed_factors, sk, floor, support, ck)
                        for ck, sk in zip(c, s)], -1)


def speed_log_priors(speed_factors: torch.Tensor, log_std: float | None,
                     floor: float = SPEED_PRIOR_FLOOR, support=None,
                     speeds=None) -> torch.Tensor:
    """The speed prior of phase estimation at the candidates: each component's
    (:func:`component_speed_log_prior`) where ``speeds`` are known and the prior is not
    flat, else the one prior shared by all (:func:`speed_log_prior`, centred at 0).

    Args:
        speed_factors: ``(A,)`` candidate alphas (> 0).
        log_std: the shared spread ``s``, or None for the flat prior.
        floor: ``eps``.
        support: ``(lo, hi)`` of the uniform parts (default the grid's range).
        speeds: ``(centres (K,), spreads (K,))`` or None.

    Returns:
        ``(A, K)`` or ``(A,)`` log densities (not normalized over the grid).
    """
    if speeds is None or log_std is None:
        return speed_log_prior(speed_factors, log_std, floor, support)
    return component_speed_log_prior(speed_factors, *speeds, floor, support)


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
        log_prior: ``(A,)`` log prior of the speed candidates, or ``(A, K)`` one per
            component (any normalization: each is normalized over the grid); flat over the
            offsets (the start-time prior is the timing estimate's only: see
            :mod:`torchpromp.core.phase`, "Prior").

    Returns:
        ``(log_marginal (K,), probs (K,))``: ``log sum_c p(c | k) p(y* | k, c)`` with the
        prior normalized over the grid, and ``p(k | y*)``.
    """
    A, O, K = component_log_likelihood.shape
    lk = torch.logsumexp(recognition_terms(component_log_likelihood, log_prior)
                         .reshape(A * O, K), 0)
    if not bool(torch.isfinite(lk).any()):
        raise ValueError("phase estimation: no candidate has a finite likelihood (check the "
                         "observations and the noise)")
    return lk, mixture_probs(log_weights, lk)


def recognition_terms(component_log_likelihood: torch.Tensor,
                      log_prior: torch.Tensor) -> torch.Tensor:
    """``(A, O, K)`` ``log p(c | k) + log p(y* | k, c)`` of every candidate ``c = (alpha,
    t0)`` and component: the terms that :func:`marginal_recognition` sums (the speed prior
    normalized over the grid, flat over the offsets; NaN read as -inf).

    Args:
        component_log_likelihood: ``(A, O, K)`` ``log p(y* | k, alpha, t0)``.
        log_prior: ``(A,)`` or ``(A, K)`` log prior of the speed candidates.
    """
    O = component_log_likelihood.shape[1]
    lp = log_prior - torch.logsumexp(log_prior, 0) - math.log(O)
    lp = lp[:, None, None] if lp.ndim == 1 else lp[:, None, :]
    return torch.nan_to_num(component_log_likelihood, nan=-math.inf) + lp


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
