"""The likelihood temperature of phase estimation, chosen on held-out demos.

Phase estimation (:mod:`torchpromp.core.phase`) scores speed/start candidates ``c = (alpha,
t0)`` with the likelihood of eq. (18), which treats the observed samples as independent
given one speed factor. Real movements also change speed *within* a demo; the samples then
carry far less timing information than eq. (18) says, and its posterior is confidently
wrong. A power likelihood ``p(c | y*, C) ∝ p(c) p(y* | C, c)^tau`` (Holmes & Walker 2017)
with ``tau`` chosen from data corrects its width.

:func:`calibrate_temperature` chooses ``tau`` from :data:`TEMPERATURE_GRID` like the rest of
the ``"auto"`` regularization, by a held-out proper score: the demos are split into
:data:`FOLDS` folds; each fold's model (the same configuration and selected values, fitted
on the other folds) observes every held-out demo on its first :data:`PREFIX` (as an online
user would, :data:`N_POINTS` samples), and the score is the log posterior probability of the
demo's *true* timing (``alpha* = T_j / duration_``, ``t0* = t_j[0]``), under the tempered
likelihood with a flat prior, on a local grid of :data:`SPEED_STEPS` x :data:`OFFSET_STEPS`
candidates around the truth (component C of the truth's best explanation). The flat prior
calibrates the likelihood alone: the speed prior is learned from the same demos, and a
``tau`` chosen with it would lean on a prior that is wrong exactly where estimation is
needed (a human faster or slower than every demo, E10).

For a well-specified likelihood the score is best near ``tau = 1``; on the toolbox of E10
(uniform speed changes) it chose 0.5, on ``tp.sim.two_agent`` (smooth random time warps)
0.01-0.02 (docs/notes/phase_estimation.md). At most :data:`MAX_QUERIES` held-out demos
are scored (its cost: on ``two_agent`` a third of the fit, 0.8 of 2.4 s).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import torch

from ..core.exceptions import (
    ComponentCollapseError,
    ConvergenceWarning,
    DegenerateComponentWarning,
)
from ..core.phase import candidate_phases, grid_log_likelihood
from ..core.phase_thinning import CALIBRATION_SAMPLES_PER_DURATION
from .phase_estimation import timing_parameters
from .selection import demo_ranking

__all__ = ["FOLDS", "FOLD_FIT_LIMIT", "MAX_QUERIES", "N_POINTS", "OFFSET_STEPS", "PREFIX", "SPEED_STEPS",
           "TEMPERATURE_GRID", "TemperatureChoice", "calibrate_temperature", "held_out_score",
           "timing_score"]

#: candidate temperatures (1: the plain likelihood), in 1-2-5 steps
TEMPERATURE_GRID = (1.0, 0.5, 0.2, 0.1, 0.05, 0.02, 0.01)
#: folds of the held-out demos
FOLDS = 4
#: observed initial fraction of a held-out demo's duration
PREFIX = 0.5
#: observed samples per held-out demo (evenly spaced in its prefix): 15, the density that
#: phase estimation thins its observations to (``core.phase_thinning``)
N_POINTS = round(PREFIX * CALIBRATION_SAMPLES_PER_DURATION) + 1
#: at most this many held-out demos are scored
MAX_QUERIES = 16
#: the local grid around the true timing: steps of ``log alpha`` ...
SPEED_STEPS = tuple(0.15 * k for k in range(-2, 3))
#: ... and of ``t0``, in units of ``duration_``
OFFSET_STEPS = tuple(0.04 * k for k in range(-2, 3))
#: above this many demos the fit itself scores the queried demos (each is at most
#: ``1 / FOLD_FIT_LIMIT`` of it), instead of ``FOLDS`` refits without them
FOLD_FIT_LIMIT = 200


@dataclass
class TemperatureChoice:
    """Output of :func:`calibrate_temperature`.

    Attributes:
        temperature: the chosen ``tau``.
        scores: ``{tau: mean held-out log score}`` (nats per scored demo).
        n_queries: the number of held-out demos scored.
    """

    temperature: float
    scores: dict = field(default_factory=dict)
    n_queries: int = 0


def timing_score(local_log_likelihood: torch.Tensor, center: int, temperatures) -> torch.Tensor:
    """Log posterior probability of the true timing under tempered likelihoods, flat prior.

    Args:
        local_log_likelihood: ``(G,)`` ``log p(y* | C, c)`` on the local grid.
        center: the index of the true timing in it.
        temperatures: the T candidate ``tau``.

    Returns:
        ``(T,)`` ``tau l[center] - log sum_c exp(tau l[c])``.
    """
    tau = torch.as_tensor(temperatures, dtype=local_log_likelihood.dtype,
                          device=local_log_likelihood.device)[:, None]
    ll = torch.nan_to_num(local_log_likelihood, nan=-math.inf)[None]
    return tau[:, 0] * ll[0, center] - torch.logsumexp(tau * ll, -1)


def calibrate_temperature(model, demos, grid=TEMPERATURE_GRID, W=None) -> TemperatureChoice:
    """Choose the likelihood temperature of phase estimation on held-out demos.

    Args:
        model: an :class:`~torchpromp.InteractionProMP` just fitted to ``demos`` (its
            configuration and :meth:`selected_values` are reused by the fold fits).
        demos: its M training :class:`~torchpromp.data.demonstrations.Demonstrations`.
        grid: candidate temperatures.
        W: optional ``(M, D*N)`` the demos' weights (``model.project(demos)``, which the fit
            has already computed).

    Returns:
        :class:`TemperatureChoice`; ``temperature = 1`` when no held-out demo can be scored
        (fewer than ``n_components + 1`` demos, failed fold fits). Ties: the larger ``tau``.
        With more than :data:`FOLD_FIT_LIMIT` demos the model itself scores the
        :data:`MAX_QUERIES` demos (the cost stays bounded at scale; each demo then weighs
        less than 0.5 % in the fit).
    """
    taus = [float(t) for t in grid]
    M, K = len(demos), model.n_components
    gen = torch.Generator().manual_seed(0 if model.random_state is None
                                        else int(model.random_state))
    # which demos are scored, and in which fold, depends neither on their order nor on the
    # units of a DoF (the selection's ranking; weights standardized by their variance)
    W = model.project(demos) if W is None else W
    order = demo_ranking(W, gen, W.var(0) if M > 1 else None)
    pick = torch.linspace(0, M - 1, min(M, MAX_QUERIES), dtype=torch.float64).round().long()
    queried = order[pick.unique()].tolist()
    scores = []
    params = {**model.get_params(), "timing_temperature": 1.0}

    def score(mdl, held):                      # the held-out scores of one fitted model
        timing = timing_parameters(mdl)
        for j in held:
            s = held_out_score(mdl, demos.times[j], demos.trajectories[j], taus, timing)
            if s is not None:
                scores.append(s.cpu())

    if M > FOLD_FIT_LIMIT:
        score(model, queried)
    for f in range(FOLDS if M <= FOLD_FIT_LIMIT else 0):
        held = queried[f::FOLDS]
        train = [i for i in range(M) if i not in held]
        if not held or len(train) <= K:
            continue
        fold = type(model)(**params, dtype=model.dtype).to(model.device)
        fold.preset_selection(model.selected_values(), model.timing_scales()[:2])
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                warnings.simplefilter("ignore", DegenerateComponentWarning)
                fold.fit(demos[train])
        except (ComponentCollapseError, torch.linalg.LinAlgError, ValueError):
            continue
        score(fold, held)
    if not scores:
        return TemperatureChoice(1.0, {}, 0)
    n = len(scores)
    mean = (sum(scores, torch.zeros(len(taus), dtype=torch.float64)) / n).tolist()
    top = max(mean)
    best = max((i for i in range(len(taus)) if mean[i] >= top - 1e-9 * max(1.0, abs(top))),
               key=lambda i: taus[i])
    return TemperatureChoice(taus[best], dict(zip(taus, mean)), n)


def held_out_score(model, times: torch.Tensor, trajectory: torch.Tensor, taus, timing=None):
    """:func:`timing_score` of one held-out demo (its first :data:`PREFIX` observed).

    Args:
        model: the fold's fitted model.
        times: ``(T,)`` the demo's time stamps [s].
        trajectory: ``(T, D)`` its positions (NaN = missing).
        taus: the candidate temperatures.
        timing: optional ``timing_parameters(model)`` (shared by a fold's demos).

    Returns:
        ``(len(taus),)`` or None (too few samples, no finite likelihood).
    """
    lay = model.layout()
    t = times.to(model.dtype)
    T = float(t[-1] - t[0])
    seen = torch.nonzero(t - t[0] <= PREFIX * T).flatten()
    if T <= 0 or seen.numel() < 2:
        return None
    idx = seen[torch.linspace(0, seen.numel() - 1, min(N_POINTS, seen.numel()),
                              dtype=torch.float64).round().long()].unique()
    obs = list(model.observed)
    values = trajectory[idx][:, obs].to(model.dtype).to(model.device)
    if not bool(torch.isfinite(values).any()):
        return None
    tt = t[idx].to(model.device)
    cov, noise = timing_parameters(model) if timing is None else timing
    dur = float(lay.duration)
    alpha, t0 = T / dur, float(t[0])

    def log_lik(alphas, offsets, comps):
        a = torch.as_tensor(alphas, dtype=model.dtype, device=model.device)
        o = torch.as_tensor(offsets, dtype=model.dtype, device=model.device)
        z = candidate_phases(tt, a, o, dur)
        ll = grid_log_likelihood(lay.basis, model.means_[comps], cov[comps],
                                 z.reshape(-1, z.shape[-1]), values, obs, lay.dof_names,
                                 noise[obs])
        return ll

    try:
        at_truth = log_lik([alpha], [t0], list(range(model.n_components)))[0]
        C = int((at_truth + torch.log(model.weights_)).argmax())
        local = log_lik([alpha * math.exp(s) for s in SPEED_STEPS],
                        [t0 + s * dur for s in OFFSET_STEPS], [C])[:, 0]
    except (ValueError, torch.linalg.LinAlgError):    # e.g. a singular innovation
        return None
    center = SPEED_STEPS.index(0.0) * len(OFFSET_STEPS) + OFFSET_STEPS.index(0.0)
    if not bool(torch.isfinite(local[center])):
        return None
    return timing_score(local, center, taus)
