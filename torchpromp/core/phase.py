"""Phase (speed) estimation: the speed factor and time offset of an observed movement.

The paper conditions on observations at known phases and names the human's speed as its
limitation (Sect. 5.1, Fig. 17). Here the phase of an observation at time ``t`` (seconds)
is, for a candidate speed factor ``alpha`` (a *duration* scale: ``alpha = 1.25`` is a
movement lasting 1.25 times the mean demo duration, i.e. 25 % slower) and a candidate
start time ``t0``::

    z = (t - t0) / (alpha * T_mean)

where ``T_mean`` is the mean duration of the training demos (``model.duration_``). The
total duration of the observed movement is never needed, so this works online.

The estimate maximizes the marginal likelihood of eq. (18) summed over the components,
``p(y* | alpha, t0) = sum_k w_k N(y*; H(z) mu_k, H(z) Sigma_k H(z)^T + Sigma_y*)``, over a
deterministic grid of candidates ``(alpha, t0)``: all candidates and components are scored
as one batched computation (the candidates are a leading batch dimension of the basis rows;
chunked to a memory budget), in information form where the noise is independent across
entries (:mod:`~torchpromp.core.information_form`: one factorization of the ``P N x P N``
information matrix per candidate and component), else in the innovation form of
:func:`~torchpromp.core.conditioning.condition_gaussians`.
A second, finer grid around the best candidate refines it (optional).

**Phases outside [0, 1]** are clipped: an observation before ``t0`` is attributed phase 0
(the human has not started: at rest at the start pose), one after ``t0 + alpha T_mean``
phase 1 (finished: at rest at the final pose). Every candidate is thus scored on *all*
observations, which keeps the likelihoods of different candidates comparable (dropping
out-of-range observations would compare densities of different data).

**Prior** (the speed prior learned from the demos): the demos' own durations tell how
much the demonstrators' speed varies, and how long each task typically takes. Over
``log alpha`` the prior of component k is

    p(log alpha | k) = (1 - eps) N(log alpha; c_k, s_k^2) + eps U(log alpha; grid span)

with ``c_k`` the mean log duration of k's training demos relative to all demos' (weighted
by the fit's responsibilities; ``model.speed_log_means_``), ``s_k = s sqrt(1 + 1 / n_k)``
the predictive spread of a new demo of k (``model.speed_log_stds_``; ``s`` the spread of
the log durations pooled within the components, ``model.duration_log_std_``, at least
:data:`MIN_SPEED_LOG_STD`; ``n_k`` the component's demos) and a broad floor of weight
``eps`` (:data:`SPEED_PRIOR_FLOOR`, 5 %: one movement in twenty may have any speed of the
grid), so that true speed changes beyond the demos' range stay reachable when the data say
so (:func:`~torchpromp.core.phase_prior.duration_log_stats`). With one component it is
``N(0, s^2 (1 + 1/M))``, ``s`` the std of all M log durations. Tasks of different durations
then inform recognition: a movement observed at the pace of a short task is less likely to
be a long one. ``speed_prior_std`` given as a number sets every ``s_k``; models of older
versions (no ``speed_log_means_``) have the shared prior, centred at 0. Each prior is its
density at the grid points, normalized over the grid. It resolves the scale ambiguity of a partly observed movement: the start of one task played
slowly can look like the start of another at its own speed (E10 of the paper report: a
slow "hold" reach equals the start of a plate handover), and a flat prior leaves the choice
to the edges of the grid. Over the start time the prior is

    p(t0) = (1 - eps) N(t0; t_first, (s T_mean)^2) + eps U(t0; grid span)

around the first observation ``t_first``, with the same ``s`` and ``eps``
(:func:`~torchpromp.core.phase_prior.offset_log_prior`): early samples near rest are
explained about as well by a later start, and the likelihood of eq. (18) then slightly
favours the later one (the observations map onto fewer distinct phases); the prior keeps
the start at the first observation unless the samples say otherwise (a human who waits,
then moves: the floor). It enters the timing estimate given C, not recognition, which
integrates over the offsets with a flat prior: with the start-time prior, recognition on
``handover_realistic`` fell from 0.84 to 0.80 and from 0.62 to 0.50 (seeds 1, 2; first
50 % observed), where a task's best timing lies away from the first observation.
``speed_prior_std=None`` gives flat priors over both.

**Recognition marginalizes the timing**: ``p(k | y*) ∝ w_k sum_c p(c | k) p(y* | k, c)`` over
the grid candidates c (eq. 16 with the likelihood of eq. 18 integrated over the unknown
phase), not the likelihood at one best candidate (overconfident for whichever task found a
lucky timing). The reported timing is that of the most probable component C: the MAP
candidate of ``p(c) p(y* | C, c)``, where the model is then conditioned.

**Uncertainty**: :class:`PhaseEstimate` reports the MAP candidate and the posterior mean and
standard deviation of ``alpha`` and ``t0`` given component C. With refinement, the means
come from the fine grid and each std is the larger of the fine- and coarse-grid stds (the
fine grid spans only the neighbours of the coarse best, so it alone would truncate a broad
posterior; the coarse grid alone cannot resolve one narrower than its spacing); the
recognition ``p(k | y*)`` always integrates over the coarse grid, which covers the prior.

**Temperature**: the timing posterior given C may temper the likelihood,
``p(c | y*, C) ∝ p(c) p(y* | C, c)^tau`` (a power likelihood, Holmes & Walker 2017). With
``tau < 1`` its width matches what the data can tell when eq. (18) is too sharp (samples of a
movement whose speed varies *within* it are not independent given one speed factor).
Recognition keeps the plain likelihood; ``tau = 1`` is the posterior above.
"""

from __future__ import annotations

import math

import torch

from .basis import RBFBasis
from .compression import MIN_STEPS_PER_BASIS, predicted_var_bound
from .conditioning import condition_gaussians
from .information_form import grid_information_log_likelihood
from .observations import build_observations, entry_variances
from .phase_estimate import PhaseEstimate
from .phase_grid import (
    candidate_phases,
    check_grid,
    default_offsets,
    default_speed_factors,
    refine_grid,
)
from .phase_prior import (
    MIN_SPEED_LOG_STD,
    SPEED_PRIOR_FLOOR,
    check_speed_prior,
    check_temperature,
    component_speed_log_prior,
    duration_log_stats,
    duration_log_std,
    marginal_recognition,
    offset_log_prior,
    speed_log_prior,
    speed_log_priors,
)
from .phase_thinning import thinned_noise

__all__ = [
    "DEFAULT_MAX_BYTES",
    "MIN_SPEED_LOG_STD",
    "SPEED_PRIOR_FLOOR",
    "PhaseEstimate",
    "candidate_phases",
    "check_grid",
    "check_speed_prior",
    "check_temperature",
    "component_speed_log_prior",
    "default_offsets",
    "default_speed_factors",
    "duration_log_stats",
    "duration_log_std",
    "estimate_from_grid",
    "estimate_on_grid",
    "first_observed_time",
    "grid_log_likelihood",
    "grid_posterior",
    "marginal_recognition",
    "offset_log_prior",
    "refine_grid",
    "speed_log_prior",
    "speed_log_priors",
    "start_time_prior",
]

#: memory budget of the largest intermediates of one chunk of candidates [bytes]
DEFAULT_MAX_BYTES = 1 << 26


def grid_log_likelihood(basis: RBFBasis, means: torch.Tensor, covariances: torch.Tensor,
                        phases: torch.Tensor, values: torch.Tensor, dof_list: list,
                        dof_names: list, default_noise: torch.Tensor, noise=None,
                        max_bytes: int = DEFAULT_MAX_BYTES) -> torch.Tensor:
    """``log p(y* | k, candidate)`` (eq. 18) for every candidate phase row, batched: in
    information form where the noise is independent across entries
    (:func:`~torchpromp.core.information_form.grid_information_log_likelihood`), else in
    the innovation form (compressed to N pseudo-observations per DoF for long sequences).

    Args:
        basis: the model's basis (eq. 1).
        means: ``(K, D*N)`` component weight means.
        covariances: ``(K, D*N, D*N)`` component weight covariances.
        phases: ``(C, n)`` phases of the n observations under each of C candidates.
        values: ``(n, P)`` observed positions of the DoFs ``dof_list`` (NaN = missing).
        dof_list: the P observed DoF indices.
        dof_names: the D DoF names (error messages).
        default_noise: ``(P,)`` default noise variances.
        noise: None (``default_noise``), a scalar, ``(P,)``, ``(P, P)`` or ``(n*P, n*P)``
            noise variance (see :func:`~torchpromp.core.observations.noise_matrix`).
        max_bytes: memory budget of one chunk of candidates.

    Returns:
        ``(C, K)``.
    """
    K, d = means.shape
    N = basis.n_basis
    D = d // N
    C, n = phases.shape
    P = len(dof_list)

    def chunk(m):
        # largest intermediates per candidate: H Sigma (K, m, P*N), S and its factor
        # (K, m, m), and the QR factorizations of a compressed sequence
        per = 8 * K * m * (P * N + 3 * m + N) + 8 * 3 * n * P * N + 1
        return max(1, min(C, int(max_bytes) // per))

    bound = predicted_var_bound(basis, covariances, dof_list)
    # more rows than basis functions: the innovation form would factor a P N x P N matrix
    # too (compressed), after two products with Sigma; with fewer rows its n P x n P
    # innovation is the smaller one (12 DoFs, 15 rows: 1.3 s against 2.9 s)
    if n > MIN_STEPS_PER_BASIS * N:
        # the checks of the values and the noise, on one candidate (the errors of below)
        build_observations(basis, phases[:1], dof_list, dof_names, values, noise,
                           default_noise, compress=bound)
        variances = entry_variances(noise, P, n, default_noise)
        vals = torch.as_tensor(values, dtype=means.dtype, device=means.device)
        if variances is not None and vals.numel() == n * P:
            ll = grid_information_log_likelihood(basis, means, covariances, phases,
                                                 vals.reshape(n, P), variances, dof_list,
                                                 bound, max_bytes)
            if ll is not None:
                return ll
    # long sequences are compressed to N pseudo-observations per DoF (exactly; eq. 18)
    full_step = chunk(n * P)
    step = chunk(N * P) if n > MIN_STEPS_PER_BASIS * N else full_step
    out, s = [], 0
    while s < C:
        obs = build_observations(basis, phases[s:s + step], dof_list, dof_names, values,
                                 noise, default_noise, compress=bound)
        if obs.log_constant is None and step > full_step:   # not compressed after all
            step = full_step
            continue
        cond = condition_gaussians(means, covariances, obs.phi, obs.dof_idx, obs.y,
                                   obs.mask, obs.noise, D, N)
        ll = cond.log_likelihood
        out.append(ll if obs.log_constant is None else ll + obs.log_constant.unsqueeze(-1))
        s += step
    return torch.cat(out, 0)


def grid_posterior(log_likelihood: torch.Tensor, speed_factors: torch.Tensor,
                   offsets: torch.Tensor, log_prior: torch.Tensor | None = None,
                   offset_prior: torch.Tensor | None = None):
    """Posterior over a grid of ``(alpha, t0)`` candidates (MAP, mean, std): the softmax
    of the eq. (18) log-likelihoods (tempered by the caller) plus the log prior.

    Args:
        log_likelihood: ``(A, O)`` ``log p(y* | alpha, t0)`` (of one component or of the
            mixture).
        speed_factors: ``(A,)``.
        offsets: ``(O,)``.
        log_prior: None (flat) or ``(A,)`` log prior of the speed candidates
            (:func:`speed_log_prior`).
        offset_prior: None (flat) or ``(O,)`` log prior of the offsets
            (:func:`~torchpromp.core.phase_prior.offset_log_prior`).

    Returns:
        ``((i, j) MAP indices, (alpha_mean, t0_mean), (alpha_std, t0_std))`` as Python numbers.
    """
    if not bool(torch.isfinite(log_likelihood).any()):
        raise ValueError("phase estimation: no candidate has a finite likelihood (check the "
                         "observations and the noise)")
    lm = torch.nan_to_num(log_likelihood, nan=-math.inf)
    if log_prior is not None:
        lm = lm + log_prior[:, None]
    if offset_prior is not None:
        lm = lm + offset_prior[None, :]
    flat = int(lm.argmax())
    i, j = divmod(flat, lm.shape[1])
    p = torch.softmax(lm.reshape(-1), 0).reshape(lm.shape)
    pa, po = p.sum(1), p.sum(0)
    (ma, sa), (mo, so) = _moments(pa, speed_factors), _moments(po, offsets)
    return (i, j), (ma, mo), (sa, so)


def _moments(p: torch.Tensor, grid: torch.Tensor) -> tuple:
    """``(mean, std)`` of a grid under the probabilities ``p``, in units of the grid's
    largest magnitude (no overflow on a grid of huge values)."""
    g = grid.to(torch.float64)
    scale = float(g.abs().max()) or 1.0
    u, w = g / scale, p.to(torch.float64)
    m = float((w * u).sum())
    return m * scale, float((w * (u - m).pow(2)).sum().clamp_min(0).sqrt()) * scale


def estimate_from_grid(component_log_likelihood: torch.Tensor, log_weights: torch.Tensor,
                       speed_factors: torch.Tensor, offsets: torch.Tensor,
                       times: torch.Tensor, duration: float,
                       log_prior: torch.Tensor, temperature: float = 1.0,
                       offset_prior: torch.Tensor | None = None) -> PhaseEstimate:
    """The :class:`PhaseEstimate` of a scored grid, without refinement (the batch
    estimator with ``refine=False`` and the online conditioner share it).

    Args:
        component_log_likelihood: ``(A, O, K)`` ``log p(y* | k, alpha, t0)``.
        log_weights: ``(K,)`` log mixture weights.
        speed_factors: ``(A,)``.
        offsets: ``(O,)``.
        times: ``(n,)`` observation times [s].
        duration: ``T_mean`` [s].
        log_prior: ``(A,)`` log prior of the speed candidates, or ``(A, K)`` one per
            component (:func:`~torchpromp.core.phase_prior.component_speed_log_prior`).
        temperature: ``tau`` of the timing posterior (recognition keeps ``tau = 1``).
        offset_prior: ``(O,)`` log prior of the offsets (:func:`offset_log_prior`); None:
            flat.

    Returns:
        :class:`PhaseEstimate` (recognition marginalized, timing of component C).
    """
    ll = component_log_likelihood
    A, K = ll.shape[0], ll.shape[-1]
    tau = check_temperature(temperature)
    lo = torch.zeros_like(offsets) if offset_prior is None else offset_prior
    lp = log_prior[:, None].expand(A, K) if log_prior.ndim == 1 else log_prior
    lk, probs = marginal_recognition(ll, log_weights, lp)            # flat over the offsets
    C = int(probs.argmax())
    (i, j), mean, std = grid_posterior(tau * ll[..., C], speed_factors, offsets, lp[:, C], lo)
    lm = torch.logsumexp(ll + log_weights, -1)
    z = candidate_phases(times, speed_factors[i:i + 1], offsets[j:j + 1], duration)[0, 0]
    best = (tau * torch.nan_to_num(ll, nan=-math.inf) + lp[:, None, :]
            + lo[None, :, None]).flatten(0, 1)
    ij = best.argmax(0)                                                    # (K,) per component
    norm = lp - torch.logsumexp(lp, 0)
    return PhaseEstimate(float(speed_factors[i]), float(offsets[j]), mean[0], mean[1], std[0],
                         std[1], speed_factors, offsets, lm, ll, z, float(duration), lm, C,
                         probs, lk, norm[:, C].clone(),
                         speed_factors[ij // offsets.shape[0]], offsets[ij % offsets.shape[0]],
                         tau, lo - torch.logsumexp(lo, 0), norm.contiguous())


def first_observed_time(times: torch.Tensor, values: torch.Tensor) -> float:
    """The first time at which some DoF is observed: the reference of the default offsets
    and of the start-time prior (rows whose values are all NaN, an occluded start, carry no
    information about the timing).

    Args:
        times: ``(n,)`` observation times [s].
        values: ``(n, P)`` observed values (NaN = missing).

    Returns:
        the smallest time of a row with some observed value (of all rows when none has).
    """
    seen = ~torch.isnan(values).all(-1)
    return float((times[seen] if bool(seen.any()) else times).min())


def start_time_prior(t_first: float, duration: float, speed_prior_std: float | None,
                     floor: float, coarse_offsets: torch.Tensor):
    """The start-time prior of one observed sequence as a function of candidate offsets:
    :func:`offset_log_prior` around the first observation with the spread ``s T_mean``
    and the coarse grid's range as the support of its floor (flat when ``s`` is None).

    Args:
        t_first: the first observed time [s], the centre (:func:`first_observed_time`).
        duration: ``T_mean`` [s].
        speed_prior_std: ``s`` (the speed prior's spread), or None (flat).
        floor: ``eps``.
        coarse_offsets: ``(O,)`` the coarse grid of offsets.

    Returns:
        a function ``offsets (O',) -> (O',)`` log densities.
    """
    t_first = float(t_first)
    scale = None if speed_prior_std is None else float(speed_prior_std) * float(duration)
    support = (float(coarse_offsets.min()), float(coarse_offsets.max()))
    return lambda o: offset_log_prior(o, t_first, scale, floor, support)


def estimate_on_grid(basis: RBFBasis, log_weights: torch.Tensor, means: torch.Tensor,
                     covariances: torch.Tensor, times: torch.Tensor, values: torch.Tensor,
                     dof_list: list, dof_names: list, default_noise: torch.Tensor,
                     duration: float, speed_factors: torch.Tensor, offsets: torch.Tensor,
                     noise=None, refine: bool = True, max_bytes: int = DEFAULT_MAX_BYTES,
                     speed_prior_std: float | None = None,
                     speed_prior_floor: float = SPEED_PRIOR_FLOOR,
                     temperature: float = 1.0, speed_centres=None,
                     speed_spreads=None, read=None) -> PhaseEstimate:
    """Estimate ``(alpha, t0)`` on a grid (eq. 18 with the speed prior), optionally refined.

    Args:
        basis: the model's basis.
        log_weights: ``(K,)`` log mixture weights.
        means: ``(K, D*N)``.
        covariances: ``(K, D*N, D*N)``.
        times: ``(n,)`` observation times [s].
        values: ``(n, P)`` observed positions (NaN = missing).
        dof_list: the P observed DoF indices.
        dof_names: the D DoF names.
        default_noise: ``(P,)`` default noise variances.
        duration: ``T_mean`` [s].
        speed_factors: ``(A,)`` checked grid (:func:`check_grid`).
        offsets: ``(O,)`` checked grid.
        noise: None (``default_noise``), a scalar, ``(P,)``, ``(P, P)`` or ``(n*P, n*P)``
            noise variance (see :func:`~torchpromp.core.observations.noise_matrix`).
        refine: evaluate a second, finer ``11 x 11`` grid between the neighbours of
            component C's coarse best.
        max_bytes: memory budget of one chunk of candidates.
        speed_prior_std: None (flat prior) or the spread ``s`` of the speed prior (and of
            the start-time prior, ``s T_mean``).
        speed_prior_floor: ``eps``, the weight of its broad part.
        temperature: ``tau`` of the timing posterior (module notes).
        speed_centres: ``(K,)`` each component's centre of ``log alpha``, with
            ``speed_spreads`` ``(K,)`` its spread (:func:`component_speed_log_prior`);
            None: one prior centred at 0 with ``speed_prior_std`` for every component.
        speed_spreads: see ``speed_centres``.
        read: ``(rows (m,), keep (m, P))``, the entries the likelihood reads
            (:func:`~torchpromp.core.phase_thinning.timing_entries`); None: all. The
            phases of the estimate are those of every row; a whole-sequence ``(n*P, n*P)``
            noise is given for the n rows and reduced to the kept ones.

    Returns:
        :class:`PhaseEstimate`.
    """
    check_speed_prior(speed_prior_std, speed_prior_floor)
    t_read, v_read = times, values
    if read is not None:
        rows, keep = read
        t_read, v_read = times[rows], values[rows].masked_fill(~keep, math.nan)
        noise = thinned_noise(noise, rows, times.shape[0], values.shape[-1], default_noise)
    tau = check_temperature(temperature)
    support = (float(speed_factors.min()), float(speed_factors.max()))

    def score(a, o):
        z = candidate_phases(t_read, a, o, duration)                     # (A, O, m)
        return grid_log_likelihood(basis, means, covariances, z.reshape(-1, z.shape[-1]),
                                   v_read, dof_list, dof_names, default_noise, noise,
                                   max_bytes).reshape(a.shape[0], o.shape[0], -1)

    speeds = None if speed_centres is None else (speed_centres, speed_spreads)
    prior = speed_log_priors(speed_factors, speed_prior_std, speed_prior_floor, support, speeds)
    start = start_time_prior(first_observed_time(times, values), duration, speed_prior_std,
                             speed_prior_floor, offsets)
    est = estimate_from_grid(score(speed_factors, offsets), log_weights, speed_factors,
                             offsets, times, duration, prior, tau, start(offsets))
    if not refine:
        return est
    C = est.component
    i = int((speed_factors == est.alpha).nonzero()[0, 0])
    j = int((offsets == est.t0).nonzero()[0, 0])
    a, o = refine_grid(speed_factors, i), refine_grid(offsets, j)
    ll = score(a, o)
    fine = speed_log_priors(a, speed_prior_std, speed_prior_floor, support, speeds)
    (i, j), mean, std = grid_posterior(tau * ll[..., C], a, o,
                                       fine[:, C] if fine.ndim == 2 else fine, start(o))
    z = candidate_phases(times, a[i:i + 1], o[j:j + 1], duration)[0, 0]
    ca, ct = est.component_alpha.clone(), est.component_t0.clone()
    ca[C], ct[C] = a[i], o[j]
    return PhaseEstimate(float(a[i]), float(o[j]), mean[0], mean[1],
                         max(est.alpha_std, std[0]), max(est.t0_std, std[1]), a, o,
                         torch.logsumexp(ll + log_weights, -1), ll, z, float(duration),
                         est.coarse_log_likelihood, C, est.component_probs,
                         est.component_log_marginal, est.log_prior, ca, ct, tau,
                         est.offset_log_prior, est.component_log_prior)
