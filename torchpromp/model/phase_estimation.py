"""Phase (speed) estimation for a fitted model, and conditioning at the estimated phases.

The paper's own limitation (Sect. 5.1): conditioning assumes the observed human moves at
the demos' speed. :func:`estimate_phase` estimates the speed factor ``alpha`` and the start
time ``t0`` of the observations from their time stamps by maximizing the marginal
likelihood of eq. (18) over a deterministic grid, with a speed prior learned from the
demos' durations (``model.duration_log_std_``) and a broad floor (see
:mod:`torchpromp.core.phase`); :func:`condition_with_phase` then conditions (eq. 5, 16) at
the phases ``z = clip((t - t0) / (alpha * model.duration_), 0, 1)`` of the most probable
component's timing, with ``p(k | y*)`` marginalized over the timing. The total duration of
the observed movement is never needed.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import torch

from ..core.observation_inputs import as_tensor
from ..core.phase import (
    DEFAULT_MAX_BYTES,
    SPEED_PRIOR_FLOOR,
    PhaseEstimate,
    check_grid,
    check_speed_prior,
    check_temperature,
    default_offsets,
    default_speed_factors,
    duration_log_stats,
    estimate_on_grid,
    first_observed_time,
)
from ..core.phase_grid import OFFSET_RANGE
from ..core.phase_thinning import resolve_spacing, timing_entries
from ..data.validation import check_integer
from .phase_warnings import warn_about_estimate
from .posterior import Posterior

__all__ = [
    "PhaseEstimate",
    "as_times",
    "check_model",
    "condition_with_phase",
    "estimate_phase",
    "learn_speed_prior",
    "phase_grids",
    "posterior_at_estimate",
    "real_scalar",
    "resolve_component_speeds",
    "resolve_speed_prior",
    "resolve_temperature",
    "timing_parameters",
]

logger = logging.getLogger(__name__)


def as_times(times, dtype=torch.float64, device=None) -> torch.Tensor:
    """Observation times as a checked 1-D tensor ``(n,)`` [s]: finite, at least one.

    Args:
        times: sequence or tensor of n time stamps.
        dtype: dtype of the result.
        device: device of the result.
    """
    t = as_tensor(times, dtype, device, "times")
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


def real_scalar(value):
    """A numpy scalar or 0-d tensor (not a bool) as a Python number; anything else as given
    (the checks of the timing arguments then name what is wrong).

    Args:
        value: a timing argument (``speed_prior_std``, ``speed_prior_floor``,
            ``temperature``).
    """
    if isinstance(value, (np.generic, torch.Tensor)) and np.ndim(value) == 0 and \
            not isinstance(value, (np.bool_, bool)) and \
            not (isinstance(value, torch.Tensor) and value.dtype == torch.bool):
        return value.item()
    return value


def check_model(model, what: str) -> None:
    """A ``TypeError`` unless ``model`` is an :class:`~torchpromp.InteractionProMP`.

    Args:
        model: the argument.
        what: the caller's name for the message.
    """
    if not callable(getattr(model, "layout", None)) or not hasattr(model, "weights_"):
        raise TypeError(f"{what}: model must be a fitted torchpromp.InteractionProMP, got "
                        f"{type(model).__name__}")


#: the most default offsets ``n_offsets`` may ask for
MAX_OFFSETS = 10_000


def phase_grids(model, t_first: float, speed_factors=None, offsets=None,
                n_offsets: int | None = None, t_ref: float = 0.0):
    """The checked candidate grids of a model.

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.
        t_first: time of the first observation [s] (default offsets are relative to it),
            on the clock of ``t_ref``.
        speed_factors: candidate alphas, or None for the default geometric grid over
            [0.5, 2] (29 points).
        offsets: candidate start times [s], or None for
            ``t_first + duration_ * linspace(-0.5, 0.5, n_offsets)``.
        n_offsets: the number of default offsets (None: 51); only without ``offsets``.
        t_ref: the given ``offsets`` are returned relative to this time [s] (subtracted in
            float64 before the model's dtype: epoch time stamps keep their precision).

    Returns:
        ``(speed_factors (A,), offsets (O,))`` sorted tensors.
    """
    dt, dev = model.dtype, model.device
    dur = float(model.layout().duration)
    a = default_speed_factors(dt, dev) if speed_factors is None else \
        check_grid(speed_factors, "speed_factors", True, dt, dev)
    if n_offsets is not None:
        if offsets is not None:
            raise ValueError("give offsets (start times [s]) or n_offsets (how many default "
                             "offsets around the first observation), not both")
        n_offsets = check_integer("n_offsets", n_offsets, 1)
        if n_offsets > MAX_OFFSETS:
            raise ValueError(f"n_offsets={n_offsets}: at most {MAX_OFFSETS} start times (the "
                             f"default grid has {OFFSET_RANGE[2]})")
    o = default_offsets(float(t_first), dur, dt, dev, n_offsets) if offsets is None else \
        (check_grid(offsets, "offsets", False, torch.float64, dev) - float(t_ref)).to(dt)
    return a, o


def resolve_speed_prior(model, speed_prior_std="auto", speed_prior_floor=SPEED_PRIOR_FLOOR):
    """The spread of a model's speed prior.

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.
        speed_prior_std: ``"auto"``: the model's ``duration_log_std_`` (std of the log
            durations of its training demos), or the flat prior when the model does not
            know it (files of older versions; models fitted by other routes); None: flat;
            a number ``s > 0``: that spread.
        speed_prior_floor: the weight of the prior's broad part, in [0, 1] (checked).

    Returns:
        ``s`` (float) or None (flat prior).
    """
    if isinstance(speed_prior_std, str):
        if speed_prior_std != "auto":
            raise ValueError(f"speed_prior_std must be None, 'auto' or a number > 0, got "
                             f"{speed_prior_std!r}")
        speed_prior_std = getattr(model, "duration_log_std_", None)
        if speed_prior_std is None:
            logger.info("phase estimation: the model does not know its demos' duration "
                        "spread (duration_log_std_); flat speed prior")
    check_speed_prior(speed_prior_std, speed_prior_floor)
    return None if speed_prior_std is None else float(speed_prior_std)


def learn_speed_prior(model, durations, resp) -> None:
    """Set a fitted model's speed prior from its training demos' durations: each
    component's ``speed_log_means_`` and ``speed_log_stds_`` (lists of K floats) and the
    pooled ``duration_log_std_`` (:func:`~torchpromp.core.phase_prior.duration_log_stats`).

    Args:
        model: the :class:`~torchpromp.InteractionProMP` just fitted.
        durations: ``(M,)`` its training demos' durations [s].
        resp: ``(M, K)`` their responsibilities under the fit.
    """
    centres, spreads, pooled = duration_log_stats(durations, resp)
    model.speed_log_means_, model.speed_log_stds_ = centres.tolist(), spreads.tolist()
    model.duration_log_std_ = pooled


def resolve_component_speeds(model, speed_prior_std="auto"):
    """Each component's speed prior: ``(centres, spreads)`` of ``log alpha``, or None.

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.
        speed_prior_std: as :func:`resolve_speed_prior`: ``"auto"``: the model's
            ``speed_log_means_`` and ``speed_log_stds_`` (learned by the fit from each
            component's demo durations, :func:`~torchpromp.core.phase_prior.
            duration_log_stats`); a number: that spread around each centre; None (flat):
            None.

    Returns:
        ``(centres (K,), spreads (K,))`` lists of floats, or None when the speed prior is
        flat or the model does not know its components' durations (files of older versions,
        models fitted by other routes: the shared prior of :func:`resolve_speed_prior`).
    """
    centres = getattr(model, "speed_log_means_", None)
    if speed_prior_std is None or centres is None:
        return None
    K = model.n_components
    if len(centres) != K or not all(math.isfinite(float(c)) for c in centres):
        raise ValueError(f"model.speed_log_means_ must hold {K} finite numbers (one per "
                         f"component), got {list(centres)}")
    if isinstance(speed_prior_std, str):
        spreads = getattr(model, "speed_log_stds_", None)
        if spreads is not None and (len(spreads) != K or not all(
                0 < float(x) < math.inf for x in spreads)):
            raise ValueError(f"model.speed_log_stds_ must hold {K} numbers > 0 (one per "
                             f"component), got {list(spreads)}")
        return None if spreads is None else (list(centres), list(spreads))
    return list(centres), [float(speed_prior_std)] * len(centres)


def resolve_temperature(model, temperature="auto") -> float:
    """The likelihood temperature ``tau`` of a model's timing posterior.

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.
        temperature: ``"auto"``: the model's ``timing_temperature_`` (chosen by the fit on
            held-out demos, :mod:`torchpromp.model.timing_calibration`; 1 for models that
            did not choose one); or a positive number (1: the plain likelihood of eq. 18).

    Returns:
        ``tau`` (float).
    """
    if isinstance(temperature, str):
        if temperature != "auto":
            raise ValueError(f"temperature must be 'auto' or a number > 0, got "
                             f"{temperature!r}")
        temperature = float(getattr(model, "timing_temperature_", 1.0))
    return check_temperature(temperature)


def timing_parameters(model) -> tuple:
    """The component covariances and default noise whose likelihood (eq. 18) the timing
    candidates are scored with (:func:`estimate_phase`, the online estimator).

    The model's own, with its diagonal regularizer ``reg_`` and its noise ``obs_noise_``
    rescaled by ``timing_reg_scale_`` and ``timing_noise_scale_``: ``covariances_ +
    (timing_reg_scale_ - 1) diag(reg_)``, exactly the covariances of the regularization
    that the ``"auto"`` selection chose for the *density of the observed DoFs* (held-out
    log-density of the observed entries, :mod:`torchpromp.model.selection`) instead of for
    the prediction of the inferred ones. A ridge that helps that prediction lets every
    smooth observed trajectory fit at slower readings, and the likelihood then favours them
    (its log-determinant shrinks with the phases it covers): see the README, "Phase (speed)
    estimation". Both scales are 1 for numeric ``reg_covar`` and ``obs_noise``, the
    low-rank types, the analytic shrinkage and model files of older versions.

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.

    Returns:
        ``(covariances (K, D*N, D*N), noise (D,))``.
    """
    cov, noise = model.covariances_, model.obs_noise_
    reg_scale = float(getattr(model, "timing_reg_scale_", 1.0))
    noise_scale = float(getattr(model, "timing_noise_scale_", 1.0))
    if reg_scale != 1.0:
        cov = cov + torch.diag_embed((reg_scale - 1.0) * model.reg_)
    return cov, noise * noise_scale


def estimate_phase(model, times, values, dofs=None, noise=None, speed_factors=None,
                   offsets=None, refine: bool = True, max_bytes: int = DEFAULT_MAX_BYTES,
                   speed_prior_std="auto", speed_prior_floor: float = SPEED_PRIOR_FLOOR,
                   temperature="auto", n_offsets: int | None = None,
                   timing_spacing="auto") -> PhaseEstimate:
    """Estimate the speed factor and time offset of observations (eq. 18 over a grid).

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.
        times: ``(n,)`` time stamps [s] of the observations (any origin; the total
            duration of the observed movement need not be known).
        values: ``(n, P)`` observed positions of the DoFs ``dofs``; NaN = missing.
        dofs: the P observed DoFs (names or indices); default ``model.observed``.
        noise: observation noise variance: None (the model's ``obs_noise_``), a scalar, ``(P,)``
            per DoF, ``(P, P)`` per time step or ``(n*P, n*P)`` (time-major) for the whole
            sequence (as in :meth:`~torchpromp.InteractionProMP.condition`).
        speed_factors: candidate alphas (> 0), duration scales relative to the mean demo
            duration ``model.duration_`` (1.25 = 25 % slower); default geometric over
            [0.5, 2], 29 points.
        offsets: candidate start times t0 [s]; default ``t_1 + duration_ *
            linspace(-0.5, 0.5, 51)``, ``t_1`` the time of the first row with an observed
            entry (:func:`~torchpromp.core.phase.first_observed_time`).
        refine: refine on an 11 x 11 grid between the neighbours of the coarse best.
        max_bytes: memory budget of one chunk of candidates.
        speed_prior_std: the spread of component k's speed prior ``(1 - eps) N(log
            alpha; c_k, s_k^2) + eps U(log alpha)``: ``"auto"`` (default) each task's own
            centre and spread learned from its demos' durations (``speed_log_means_``,
            ``speed_log_stds_``), None the flat prior, or a number > 0 that sets every
            ``s_k`` (see :func:`resolve_speed_prior`, :mod:`torchpromp.core.phase`). The
            start time has the prior ``(1 - eps) N(t0; t_1, (s duration_)^2) + eps U(t0)``
            (``t_1`` as for ``offsets``; None: flat too).
        speed_prior_floor: ``eps``, the weight of the broad parts (default 0.05).
        temperature: ``tau`` of the timing posterior ``p(c) p(y* | C, c)^tau``:
            ``"auto"`` (default) the model's ``timing_temperature_``, chosen by the fit on
            held-out demos; 1 the plain likelihood (see :func:`resolve_temperature`).
            Recognition always uses the plain likelihood.
        n_offsets: the number of default offsets (51), as
            :class:`~torchpromp.PhaseEstimatingOnlineConditioner` takes it (ignored with
            ``offsets``).
        timing_spacing: the timing likelihood reads at most one observation of each DoF
            per bin of this many seconds from the first observed time (the first in the
            bin): ``"auto"`` (default) ``min(speed_factors) * duration_ / 28``, the
            density at which the fit calibrated ``temperature``, for the fastest candidate
            (:mod:`torchpromp.core.phase_thinning`: denser samples of the same movement
            carry no more timing information, and scored whole they drift the estimate);
            None: every observation. The phases of the estimate are those of every
            observation.

    Returns:
        :class:`~torchpromp.core.phase.PhaseEstimate` (the most probable component C and
        ``p(k | y*)`` marginalized over the timing; C's MAP timing, posterior mean and std
        of alpha and t0, the likelihood grid, and the phases of the observations).
    """
    check_model(model, "estimate_phase")
    speed_prior_std, speed_prior_floor, temperature = (
        real_scalar(x) for x in (speed_prior_std, speed_prior_floor, temperature))
    if not isinstance(refine, bool):
        raise TypeError(f"estimate_phase: refine must be True or False, got {refine!r}")
    check_integer("max_bytes", max_bytes, 1)
    s = resolve_speed_prior(model, speed_prior_std, speed_prior_floor)
    speeds = resolve_component_speeds(model, speed_prior_std)
    tau = resolve_temperature(model, temperature)
    lay = model.layout()
    t64 = as_times(times, torch.float64, model.device).detach()   # a grid search: no graph
    dof_list = lay.resolve(dofs, lay.observed)
    v = as_tensor(values, model.dtype, model.device, "values").detach()
    if v.ndim == 1 and len(dof_list) == 1:
        v = v[:, None]
    if v.shape != (t64.shape[0], len(dof_list)):
        raise ValueError(f"values: expected shape ({t64.shape[0]}, {len(dof_list)}) for "
                         f"{t64.shape[0]} times and DoFs {[lay.dof_names[d] for d in dof_list]},"
                         f" got {tuple(v.shape)}")
    # on the clock of the first observed time (in float64): epoch time stamps keep their
    # precision in a float32 model, and occluded rows before it set no grid
    model.warn_far_outside(v, dof_list)
    t_ref = first_observed_time(t64, v)
    t = (t64 - t_ref).to(model.dtype)
    a, o = phase_grids(model, 0.0, speed_factors, offsets, n_offsets, t_ref)
    spacing = resolve_spacing(timing_spacing, float(lay.duration), float(a.min()))
    read = timing_entries(t64 - t_ref, v, spacing)
    n_read, n_seen = int(read[1].sum()), int((~torch.isnan(v)).sum())
    if n_read == n_seen:
        read = None                      # every observed entry is read (the former path)
    else:
        logger.debug("phase estimate: the timing likelihood reads %d of %d observed "
                     "entries (of each DoF one per %.4g s)", n_read, n_seen, spacing)
    cov, default_noise = timing_parameters(model)
    est = estimate_on_grid(lay.basis, torch.log(model.weights_), model.means_, cov, t, v,
                           dof_list, lay.dof_names, default_noise[dof_list], lay.duration,
                           a, o, noise, refine, max_bytes, s, speed_prior_floor, tau,
                           *(speeds or (None, None)), read=read)
    logger.debug("phase estimate: component %d, alpha %.4g +- %.2g, t0 %.4g +- %.2g "
                 "(%d x %d grid, temperature %.3g)", est.component, est.alpha, est.alpha_std,
                 est.t0, est.t0_std, a.shape[0], o.shape[0], tau)
    warn_about_estimate(est, t, v, a, o, float(lay.duration), t_ref)
    return est.shifted(t_ref)


def condition_with_phase(model, times, values, dofs=None, noise=None,
                         **grid_kwargs) -> Posterior:
    """Condition at the estimated phases of time-stamped observations (eq. 5, 16-18).

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.
        times: ``(n,)`` time stamps [s].
        values: ``(n, P)`` observed positions; NaN = missing.
        dofs: the P observed DoFs; default ``model.observed``.
        noise: observation noise variance: None (the model's ``obs_noise_``), a scalar, ``(P,)``
            per DoF, ``(P, P)`` per time step or ``(n*P, n*P)`` (time-major) for the whole
            sequence (as in :meth:`~torchpromp.InteractionProMP.condition`).
        **grid_kwargs: ``speed_factors``, ``offsets``, ``refine``, ``max_bytes``,
            ``speed_prior_std``, ``speed_prior_floor``, ``temperature``, ``n_offsets``,
            ``timing_spacing`` of :func:`estimate_phase`.

    Returns:
        the :class:`~torchpromp.Posterior` of ``model.condition(est.phases, values)`` at
        the timing of the most probable component C, whose ``log_likelihood``, ``probs``
        and ``component`` are replaced by the timing-marginalized ones
        (``est.component_log_marginal``, ``est.component_probs``, C); the estimate is
        attached as ``post.phase_estimate``. Every component is conditioned at C's timing,
        so ``trajectory(mode="map")`` is C at its own timing.
    """
    est = estimate_phase(model, times, values, dofs, noise, **grid_kwargs)
    return posterior_at_estimate(model, est, values, dofs, noise)


def posterior_at_estimate(model, est: PhaseEstimate, values, dofs=None, noise=None) -> Posterior:
    """Condition at an estimate's phases, with its timing-marginalized recognition.

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.
        est: the :class:`~torchpromp.core.phase.PhaseEstimate` of these observations.
        values: ``(n, P)`` observed positions; NaN = missing.
        dofs: the P observed DoFs; default ``model.observed``.
        noise: observation noise variance: None (the model's ``obs_noise_``), a scalar, ``(P,)``
            per DoF, ``(P, P)`` per time step or ``(n*P, n*P)`` (time-major) for the whole
            sequence (as in :meth:`~torchpromp.InteractionProMP.condition`).

    Returns:
        :class:`~torchpromp.Posterior` (see :func:`condition_with_phase`).
    """
    post = model.condition(est.phases, values, dofs=dofs, noise=noise)
    post.log_likelihood = est.component_log_marginal
    post.probs = est.component_probs
    post.component = torch.tensor(est.component, device=post.probs.device)
    post.phase_estimate = est
    return post
