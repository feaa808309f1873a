"""Phase (speed) estimation for a fitted model, and conditioning at the estimated phases.

The paper's own limitation (Sect. 5.1): conditioning assumes the observed human moves at
the demos' speed. :func:`estimate_phase` estimates the speed factor ``alpha`` and the start
time ``t0`` of the observations from their time stamps by maximizing the marginal
likelihood of eq. (18) over a deterministic grid (see :mod:`torchpromp.core.phase`);
:func:`condition_with_phase` then conditions (eq. 5, 16) at the phases
``z = clip((t - t0) / (alpha * model.duration_), 0, 1)``. The total duration of the
observed movement is never needed.
"""

from __future__ import annotations

import logging

import torch

from ..core.phase import (
    DEFAULT_MAX_BYTES,
    PhaseEstimate,
    check_grid,
    default_offsets,
    default_speed_factors,
    estimate_on_grid,
)
from .posterior import Posterior

__all__ = ["PhaseEstimate", "as_times", "condition_with_phase", "estimate_phase",
           "phase_grids"]

logger = logging.getLogger(__name__)


def as_times(times, dtype=torch.float64, device=None) -> torch.Tensor:
    """Observation times as a checked 1-D tensor ``(n,)`` [s]: finite, at least one.

    Args:
        times: sequence or tensor of n time stamps.
        dtype: dtype of the result.
        device: device of the result.
    """
    t = torch.as_tensor(times, dtype=dtype, device=device)
    if t.ndim == 0:
        t = t[None]
    if t.ndim != 1:
        raise ValueError(f"times: expected a 1-D sequence of time stamps (one query), got "
                         f"shape {tuple(t.shape)}")
    if t.numel() == 0:
        raise ValueError("times: no observations")
    if not bool(torch.isfinite(t).all()):
        raise ValueError("times: must be finite (mark missing values with NaN in values)")
    return t


def phase_grids(model, t_first: float, speed_factors=None, offsets=None):
    """The checked candidate grids of a model.

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.
        t_first: time of the first observation [s] (default offsets are relative to it).
        speed_factors: candidate alphas, or None for the default geometric grid over
            [0.5, 2] (29 points).
        offsets: candidate start times [s], or None for
            ``t_first + duration_ * linspace(-0.5, 0.1, 31)``.

    Returns:
        ``(speed_factors (A,), offsets (O,))`` sorted tensors.
    """
    dt, dev = model.dtype, model.device
    dur = float(model.layout().duration)
    a = default_speed_factors(dt, dev) if speed_factors is None else \
        check_grid(speed_factors, "speed_factors", True, dt, dev)
    o = default_offsets(float(t_first), dur, dt, dev) if offsets is None else \
        check_grid(offsets, "offsets", False, dt, dev)
    return a, o


def estimate_phase(model, times, values, dofs=None, noise=None, speed_factors=None,
                   offsets=None, refine: bool = True, max_bytes: int = DEFAULT_MAX_BYTES,
                   speed_prior_std: float | None = None) -> PhaseEstimate:
    """Estimate the speed factor and time offset of observations (eq. 18 over a grid).

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.
        times: ``(n,)`` time stamps [s] of the observations (any origin; the total
            duration of the observed movement need not be known).
        values: ``(n, P)`` observed positions of the DoFs ``dofs``; NaN = missing.
        dofs: the P observed DoFs (names or indices); default ``model.observed``.
        noise: observation noise as in :meth:`~torchpromp.InteractionProMP.condition`.
        speed_factors: candidate alphas (> 0), duration scales relative to the mean demo
            duration ``model.duration_`` (1.25 = 25 % slower); default geometric over
            [0.5, 2], 29 points.
        offsets: candidate start times t0 [s]; default ``times.min() + duration_ *
            linspace(-0.5, 0.1, 31)``.
        refine: refine on an 11 x 11 grid between the neighbours of the coarse best.
        max_bytes: memory budget of one chunk of candidates.
        speed_prior_std: None (flat prior over the grid) or ``s``: a log-normal prior
            ``log p(alpha) = -(log alpha)^2 / (2 s^2)`` (see :mod:`torchpromp.core.phase`).

    Returns:
        :class:`~torchpromp.core.phase.PhaseEstimate` (MAP, posterior mean and std of
        alpha and t0, the likelihood grid, and the phases of the observations).
    """
    lay = model.layout()
    t = as_times(times, model.dtype, model.device)
    dof_list = lay.resolve(dofs, lay.observed)
    v = torch.as_tensor(values, dtype=model.dtype, device=model.device)
    if v.ndim == 1 and len(dof_list) == 1:
        v = v[:, None]
    if v.shape != (t.shape[0], len(dof_list)):
        raise ValueError(f"values: expected shape ({t.shape[0]}, {len(dof_list)}) for "
                         f"{t.shape[0]} times and DoFs {[lay.dof_names[d] for d in dof_list]},"
                         f" got {tuple(v.shape)}")
    a, o = phase_grids(model, float(t.min()), speed_factors, offsets)
    est = estimate_on_grid(lay.basis, torch.log(model.weights_), model.means_,
                           model.covariances_, t, v, dof_list, lay.dof_names,
                           lay.obs_noise[dof_list], lay.duration, a, o, noise, refine,
                           max_bytes, speed_prior_std)
    logger.debug("phase estimate: alpha %.4g +- %.2g, t0 %.4g +- %.2g (%d x %d grid)",
                 est.alpha, est.alpha_std, est.t0, est.t0_std, a.shape[0], o.shape[0])
    return est


def condition_with_phase(model, times, values, dofs=None, noise=None,
                         **grid_kwargs) -> Posterior:
    """Condition at the estimated phases of time-stamped observations (eq. 5, 16-18).

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.
        times: ``(n,)`` time stamps [s].
        values: ``(n, P)`` observed positions; NaN = missing.
        dofs: the P observed DoFs; default ``model.observed``.
        noise: observation noise as in :meth:`~torchpromp.InteractionProMP.condition`.
        **grid_kwargs: ``speed_factors``, ``offsets``, ``refine``, ``max_bytes``,
            ``speed_prior_std`` of
            :func:`estimate_phase`.

    Returns:
        the :class:`~torchpromp.Posterior` of ``model.condition(est.phases, values)``, with
        the estimate attached as ``post.phase_estimate``.
    """
    est = estimate_phase(model, times, values, dofs, noise, **grid_kwargs)
    post = model.condition(est.phases, values, dofs=dofs, noise=noise)
    post.phase_estimate = est
    return post
