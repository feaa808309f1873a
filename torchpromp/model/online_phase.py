"""Streaming recognition with phase (speed) estimation: observations arrive with *times*.

:class:`PhaseEstimatingOnlineConditioner` is the online form of
:func:`~torchpromp.model.phase_estimation.estimate_phase`: for every candidate
``(alpha, t0)`` of a fixed grid it keeps the Gaussian of the observed DoFs' weights per
component (the only weights observations see) and the running log-likelihood
``log p(y*_1..t | k, alpha, t0)``. An observation's phase under a candidate,
``clip((t - t0) / (alpha * T_mean), 0, 1)``, does not depend on later observations, so
each update is one exact recursive step of eq. (5) and (18) for all candidates and
components at once (one batched :func:`~torchpromp.core.conditioning.condition_gaussians`
call); after n updates the grid log-likelihoods equal the batch estimator's (without
refinement) on the same grid. The cost per update is constant in n: ``C * K`` rank-P
updates of ``(P*N, P*N)`` covariances, memory ``C * K * (P*N)^2`` numbers (the live grid
``core.phase_grid.LIVE_GRID``, 15 x 17, K = 3, P = 3, N = 20: 21 MB, ~0.008 s per update on
one thread; 12 DoFs, K = 4: 448 MB, ~0.1 s); a state above :data:`STATE_WARN_BYTES` is
logged with the grid that would fit. The first values are checked as ``condition`` checks
them (:meth:`~torchpromp.InteractionProMP.warn_far_outside`: units, quaternion signs).

Two things make a live stream cheaper than that, the estimate unchanged. A candidate whose
start time ``t0`` is still ahead has read every observation at phase 0, so all of them
share one Gaussian per component until their movement starts (exact). And the pairs that
fall more than ``prune_margin`` tempered nats below the best in recognition and in their
component's timing posterior stop being updated, each component keeping its best few
(:mod:`torchpromp.core.candidate_pruning`), as far as the fit's timing temperature lets the
posterior concentrate (toolbox: 3.9x less compute; ``two_agent``: nothing dropped).

Recognition ``p(k | y*)`` marginalizes the timing over the grid with the same speed prior as
the batch estimator (learned from the demos' durations, with a broad floor); the trajectory
prediction conditions the model at the most probable component's MAP phases of all
observations so far (:meth:`posterior`, cached until the next update). The candidates read
the entries the batch estimator reads (at most one per DoF and time bin,
:mod:`torchpromp.core.phase_thinning`), so a fast stream updates them about 56 times per
movement duration on the default grid and only stores the other samples.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time

import numpy as np
import torch

from ..core.candidate_pruning import DEFAULT_MARGIN, kept_candidates
from ..core.observation_inputs import as_tensor
from ..core.observations import build_observations, noise_matrix
from ..core.phase import (
    SPEED_PRIOR_FLOOR,
    PhaseEstimate,
    candidate_phases,
    check_grid,
    estimate_from_grid,
    speed_log_priors,
    start_time_prior,
)
from ..core.phase_grid import LIVE_GRID, default_speed_factors
from ..core.phase_thinning import resolve_spacing, time_bin
from .candidate_states import CandidateStates
from .online import UNIT_CHECKS
from .phase_estimation import (
    check_model,
    phase_grids,
    posterior_at_estimate,
    real_scalar,
    resolve_component_speeds,
    resolve_speed_prior,
    resolve_temperature,
    timing_parameters,
)
from .posterior import Posterior, TrajectoryDistribution
from .stream_checks import (
    LAG_WARN_SECONDS,
    STATE_WARN_BYTES,
    LagMonitor,
    check_state_size,
    checked_margin,
    checked_time,
)

__all__ = ["LAG_WARN_SECONDS", "STATE_WARN_BYTES", "PhaseEstimatingOnlineConditioner"]

logger = logging.getLogger(__name__)

class PhaseEstimatingOnlineConditioner:
    """Recursive conditioning of a fitted model on time-stamped observations.

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.
        dofs: the P observed DoFs (indices or names); default ``model.observed``.
        out_dofs: the Q predicted DoFs; default ``model.inferred``.
        phase_out: ``(T,)`` output phases of :meth:`mean` (default 100 in [0, 1]).
        noise: observation noise variance: scalar, ``(P,)`` or ``(P, P)``; default
            ``model.obs_noise_``.
        speed_factors: candidate alphas (> 0); default the live grid's 15 geometric over
            [0.5, 2] (``core.phase_grid.LIVE_GRID``; the batch estimator's has 29, and
            refines: a live loop has no time for either).
        offsets: candidate start times [s]; default, fixed at the first update,
            ``t_first + duration_ * linspace(-0.5, 0.5, n_offsets)``.
        speed_prior_std: the speed prior's spread, as
            :func:`~torchpromp.model.phase_estimation.estimate_phase` (default ``"auto"``;
            the start-time prior around the first observation has ``s duration_``).
        speed_prior_floor: the weight of their broad parts (default 0.05).
        temperature: the likelihood temperature of the timing posterior, as
            :func:`~torchpromp.model.phase_estimation.estimate_phase` (default ``"auto"``:
            the model's ``timing_temperature_``).
        n_offsets: the number of default offsets (17, the live grid's), for another grid
            when the start time is not known before the first observation (the live case).
        timing_spacing: as :func:`~torchpromp.model.phase_estimation.estimate_phase`:
            the candidates are updated with at most one observation of each DoF per bin
            of this many seconds from the first observed time (``"auto"``:
            ``min(speed_factors) * duration_ / 28``; None: every one); the others are
            kept for :meth:`posterior` and cost nothing more.
        prune_margin: candidate-component pairs more than this many tempered nats below
            the best in both recognition and their component's timing posterior stop
            being updated (:mod:`torchpromp.core.candidate_pruning`; their
            log-likelihood reads -inf; every component keeps its best few): as the human
            moves the posterior concentrates, and the updates get cheaper. ``"auto"``
            (default): 30 (the probabilities move by ~1e-9 at most) with the model's
            noise and the default ``timing_spacing``, else None (the temperature that
            scales the margin is calibrated for those); None updates every candidate
            (the batch estimator's grid exactly).

    Attributes (after each :meth:`update`):
        grid_log_likelihood: ``(A, O, K)`` ``log p(y* | k, alpha, t0)``.
        n_observations: observations so far.
        n_timing_observations: those the timing likelihood has read (some of their
            DoFs, at least).
        n_active: candidate-component pairs not dropped by ``prune_margin``.
        n_states: of them, those whose movement has started (the others share one
            Gaussian per component: all their observations are at phase 0).
    """

    def __init__(self, model, dofs=None, out_dofs=None, phase_out=None, noise=None,
                 speed_factors=None, offsets=None, speed_prior_std="auto",
                 speed_prior_floor: float = SPEED_PRIOR_FLOOR, temperature="auto",
                 n_offsets: int | None = None, timing_spacing="auto",
                 prune_margin="auto"):
        check_model(model, "PhaseEstimatingOnlineConditioner")
        speed_prior_std, speed_prior_floor, temperature = (
            real_scalar(x) for x in (speed_prior_std, speed_prior_floor, temperature))
        lay = model.layout()
        self.model, self.layout = model, lay
        self.dofs = lay.resolve(dofs, lay.observed)
        self.out_dofs = lay.resolve(out_dofs, lay.inferred or range(lay.n_dofs))
        if phase_out is None:
            phase_out = torch.linspace(0, 1, 100, dtype=torch.float64)
        _, _, self.phase_out = lay.output_basis(phase_out, self.out_dofs, False)
        if self.phase_out.ndim != 1:
            raise ValueError(f"phase_out: expected (T,), got {tuple(self.phase_out.shape)}")
        P = len(self.dofs)
        self._default_noise = timing_parameters(model)[1][self.dofs]
        noise_matrix(noise, P, 1, self._default_noise)            # checks it (scalar, (P,), (P, P))
        self.noise = noise
        if speed_factors is None:                        # the live grid (core.phase_grid)
            speed_factors = default_speed_factors(model.dtype, model.device, LIVE_GRID[0])
        if offsets is None and n_offsets is None:
            n_offsets = LIVE_GRID[1]
        self.speed_factors, grid = phase_grids(model, 0.0, speed_factors, offsets, n_offsets)
        self.n_offsets = len(grid)
        self._given_offsets = None if offsets is None else \
            check_grid(offsets, "offsets", False, torch.float64, model.device)
        check_state_size(len(self.speed_factors), len(grid), model.n_components,
                         P * model.n_basis, model.dtype)
        s = resolve_speed_prior(model, speed_prior_std, speed_prior_floor)
        speeds = resolve_component_speeds(model, speed_prior_std)
        self._log_prior = speed_log_priors(self.speed_factors, s, speed_prior_floor,
                                           speeds=speeds)
        self._speed_prior = (s, speed_prior_floor)          # the start-time prior's too
        self.temperature = resolve_temperature(model, temperature)
        self.timing_spacing = resolve_spacing(timing_spacing, float(lay.duration),
                                              float(self.speed_factors.min()))
        if isinstance(prune_margin, str) and prune_margin == "auto":
            # the margin reads the tempered evidence, calibrated at the default density
            # of reads and the model's noise: with other reads or noise, no pruning
            prune_margin = DEFAULT_MARGIN if noise is None and \
                self.timing_spacing is not None else None
        self.prune_margin = checked_margin(prune_margin)
        self._lock = threading.RLock()        # one update (or reset) at a time
        self._publish = threading.RLock()     # the fields that the readers use
        self.reset()

    def __getstate__(self):
        state = self.__dict__.copy()
        del state["_lock"], state["_publish"]
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._lock, self._publish = threading.RLock(), threading.RLock()

    def reset(self) -> None:
        """Back to the prior (no observations); default offsets are chosen again."""
        with self._lock, self._publish:
            self._reset()

    def _reset(self) -> None:
        m = self.model
        K, D, N, P = m.n_components, m.n_dofs, m.n_basis, len(self.dofs)
        obs = torch.as_tensor(self.dofs, device=m.device)
        mu = m.means_.reshape(K, D, N)[:, obs].reshape(K, P * N)
        cov = timing_parameters(m)[0].reshape(K, D, N, D, N)[:, obs][:, :, :, obs]
        self._states = CandidateStates(mu, cov.reshape(K, P * N, P * N))
        self._times, self._values = [], []
        self._ll = None                # (A*O, K) log p(y* | k, c) of the state's pairs
        self._post = None
        self._t_ref = None             # the first observed time: the clock of the grid
        self._last_bin = [None] * len(self.dofs)   # per DoF, the bin of its last read entry
        self._lag = LagMonitor()
        self._timing_exact = None      # (K,) components whose own MAP timing is kept whole
        self.n_timing_observations = 0
        self._rel_offsets = None
        self._offset_prior = None      # (O,) log prior of the offsets, at the first update
        self.offsets = self._given_offsets

    @property
    def n_observations(self) -> int:
        """Observations conditioned on so far."""
        return len(self._times)

    def update(self, t: float, value) -> torch.Tensor:
        """Condition every candidate on one observation of the P DoFs at time ``t``.

        Thread-safe: one update at a time, and the readers (:attr:`probs`,
        :meth:`trajectory_at`, ...) see the state before or after an update, never during
        it (they wait only while it publishes its result, not while it computes).

        Args:
            t: time stamp [s].
            value: ``(P,)`` observed positions (NaN = that DoF missing).

        Returns:
            ``probs`` ``(K,)``: ``p(k | y*)`` with the timing marginalized over the grid
            (eq. 16, 18; :attr:`probs`).
            On bad input nothing of the state changes. Observations must arrive in time
            order (a time before the previous one is a ``ValueError``); a value with every
            DoF missing (NaN) before the first observed one changes nothing.
        """
        with self._lock:
            self._update(t, value)
        return self.probs

    def _update(self, t, value) -> None:
        m, lay = self.model, self.layout
        P, N = len(self.dofs), m.n_basis
        t = checked_time(t)
        if self._times and t < self._times[-1]:
            raise ValueError(f"update: time {t!r} is before the previous observation's "
                             f"({self._times[-1]!r}); observations must arrive in time order "
                             "(for a batch in any order: tp.estimate_phase)")
        y = as_tensor(value, m.dtype, m.device, "update: value").detach()
        if y.numel() != P:
            raise ValueError(f"update: value must hold {P} numbers (DoFs "
                             f"{[lay.dof_names[d] for d in self.dofs]}), got shape "
                             f"{tuple(y.shape)}")
        y = y.reshape(1, P)
        if bool(torch.isinf(y).any()):
            raise ValueError(f"update: value must be finite or NaN, got {y.tolist()}")
        if bool(torch.isinf(y * y * 1e3).any()):        # read or not, it is kept
            raise ValueError(f"update: value {y.tolist()} is too large: its square overflows "
                             f"{m.dtype}. Give the values in the units of the demonstrations; "
                             "state unchanged")
        seen = ~torch.isnan(y[0])
        if self._t_ref is None and not bool(seen.any()):
            return                             # nothing observed yet: no clock, no grid
        if len(self._times) < UNIT_CHECKS:     # the first values: units, quaternion signs
            m.warn_far_outside(y, self.dofs)
        t_ref = t if self._t_ref is None else self._t_ref
        b = time_bin(t - t_ref, self.timing_spacing)
        # the entries the timing reads: each DoF's first in its time bin (core/phase_thinning)
        read = [bool(seen[j]) and (b is None or self._last_bin[j] != b) for j in range(P)]
        if self._t_ref is not None and not any(read):
            with self._publish:                # not read by the timing: kept for posterior()
                self._times.append(t)
                self._values.append(y[0])
                self._post = None
            return
        y_read = y.masked_fill(~torch.tensor(read, device=y.device)[None], math.nan)
        started = time.perf_counter()
        offsets = self._rel_offsets
        if offsets is None:      # relative to the first observed time (float64 offsets)
            _, offsets = phase_grids(m, 0.0, self.speed_factors, self._given_offsets,
                                     self.n_offsets if self._given_offsets is None else None,
                                     t_ref)
        a, K = self.speed_factors, m.n_components
        C = len(a) * len(offsets)
        tt = torch.tensor([t - t_ref], dtype=m.dtype, device=m.device)
        z = candidate_phases(tt, a, offsets, lay.duration).reshape(-1)       # (C,)
        t0 = offsets.to(m.dtype).repeat(len(a)).repeat_interleave(K)         # (C*K,)
        span = float(offsets.max() - offsets.min()) if len(offsets) > 1 else 0.0

        def observe(phases):
            return build_observations(lay.basis, phases, self.dofs, lay.dof_names, y_read,
                                      self.noise, self._default_noise)

        ll, commit = self._states.step(tt, z, t0, span, observe, P, N)      # eq. (5), (18)
        if not bool(torch.isfinite(ll).any()):
            raise ValueError(f"update: non-finite log-likelihoods at time {t}; state "
                             "unchanged")
        commit()
        ll = ll.reshape(C, K)
        if self._offset_prior is None:
            start = start_time_prior(0.0, float(lay.duration), *self._speed_prior, offsets)
            self._offset_prior = start(offsets)
        if self.prune_margin is not None:
            ll = self._prune(ll, len(a), len(offsets), K)
        with self._publish:
            self._ll, self._rel_offsets, self._t_ref = ll, offsets, t_ref
            self.n_timing_observations += 1
            self.offsets = offsets.to(torch.float64) + t_ref
            self._times.append(t)
            self._values.append(y[0])
            self._post = None
        self._last_bin = [b if r else last for r, last in zip(read, self._last_bin)]
        self._lag.add(time.perf_counter() - started, t, t - t_ref,
                      (len(a), self.n_offsets), self.n_active)

    def _prune(self, ll: torch.Tensor, A: int, O: int, K: int) -> torch.Tensor:
        """Stop updating the negligible pairs (:mod:`torchpromp.core.candidate_pruning`,
        :meth:`~torchpromp.model.candidate_states.CandidateStates.prune`); the
        ``(A*O, K)`` log-likelihoods with theirs at -inf."""
        keep, relevant = kept_candidates(ll.reshape(A, O, K), torch.log(self.model.weights_),
                                         self._log_prior, self._offset_prior,
                                         self.temperature, self.prune_margin)
        self._states.prune(keep.reshape(-1))
        # a component that was not relevant once has lost timings of its own
        self._timing_exact = relevant if self._timing_exact is None else \
            self._timing_exact & relevant
        return self._states.ll.reshape(ll.shape)

    @property
    def n_active(self) -> int:
        """Candidate-component pairs not dropped (:attr:`n_states` of them have started and
        hold a Gaussian of their own; the others share their component's)."""
        return self._states.n_active(len(self.speed_factors) * self.n_offsets
                                     * self.model.n_components)

    @property
    def n_states(self) -> int:
        """Gaussians that the next timing update conditions, besides the K shared ones of
        the candidates whose movement has not started."""
        return self._states.n_states

    def _check_started(self) -> None:
        if self._ll is None:
            raise RuntimeError("no observations yet: call update(t, value) first")

    @property
    def grid_log_likelihood(self) -> torch.Tensor:
        """``(A, O, K)`` ``log p(y*_1..t | k, alpha, t0)`` on the candidate grid."""
        with self._publish:
            self._check_started()
            return self._ll.reshape(self.speed_factors.shape[0], self.offsets.shape[0], -1)

    @property
    def phase_estimate(self) -> PhaseEstimate:
        """The current :class:`~torchpromp.core.phase.PhaseEstimate` on the grid (no
        refinement: equal to ``estimate_phase(..., refine=False)`` on the same grid).
        ``component_alpha`` / ``component_t0`` are NaN for a component whose own timing
        candidates were dropped by ``prune_margin`` (its tempered recognition mass fell
        more than the margin below the best one's; it keeps only its best few)."""
        with self._publish:
            ll = self.grid_log_likelihood                              # checks it started
            times = (torch.tensor(self._times, dtype=torch.float64, device=self.model.device)
                     - self._t_ref).to(self.model.dtype)
            est = estimate_from_grid(ll, torch.log(self.model.weights_), self.speed_factors,
                                     self._rel_offsets, times, float(self.layout.duration),
                                     self._log_prior, self.temperature,
                                     self._offset_prior).shifted(self._t_ref)
            if self._timing_exact is not None and not bool(self._timing_exact.all()):
                lost = ~self._timing_exact.to(est.component_alpha.device)
                est = dataclasses.replace(
                    est, component_alpha=est.component_alpha.masked_fill(lost, math.nan),
                    component_t0=est.component_t0.masked_fill(lost, math.nan))
            return est

    @property
    def probs(self) -> torch.Tensor:
        """``(K,)`` ``p(k | y*)`` with the timing marginalized over the grid (eq. 16, 18);
        the prior weights before any observation."""
        with self._publish:
            if self._ll is None:
                return self.model.weights_.clone()
            return self.phase_estimate.component_probs

    @property
    def component(self) -> int:
        """The most probable component C (eq. 20)."""
        return int(self.probs.argmax())

    def posterior(self) -> Posterior:
        """The model conditioned at component C's MAP phases of all observations so far
        (eq. 5, 16), with the marginalized recognition and ``phase_estimate`` attached (as
        :func:`~torchpromp.model.phase_estimation.condition_with_phase`); cached until the
        next :meth:`update`.

        Returns:
            :class:`Posterior` of one query: ``probs`` ``(K,)``, ``component`` ``()``,
            ``phase_estimate`` the :class:`~torchpromp.core.phase_estimate.PhaseEstimate`.
        """
        with self._publish:
            if self._post is None:
                self._post = posterior_at_estimate(self.model, self.phase_estimate,
                                                   torch.stack(self._values), self.dofs,
                                                   self.noise)
            return self._post

    def trajectory(self, phase_out=None, mode: str = "map") -> TrajectoryDistribution:
        """Posterior trajectory distribution (eq. 19) of the output DoFs.

        Args:
            phase_out: ``(T,)`` phases; default the constructor's ``phase_out``.
            mode: ``"map"`` (component C) or ``"mixture"``.

        Returns:
            :class:`~torchpromp.TrajectoryDistribution`, mean/std ``(T, Q)``.
        """
        z = self.phase_out if phase_out is None else phase_out
        with self._publish:
            post = self.posterior()
        return post.trajectory(z, self.out_dofs, mode=mode)

    def mean(self, phase_out=None) -> torch.Tensor:
        """``(T, Q)`` predicted mean trajectory of the output DoFs under component C.

        Args:
            phase_out: ``(T,)`` phases; default the constructor's ``phase_out``.
        """
        return self.trajectory(phase_out).mean

    def trajectory_at(self, times, mode: str = "map") -> TrajectoryDistribution:
        """The prediction at clock times [s], through the current timing estimate
        (component C's MAP speed and start): what to command *now* is
        ``trajectory_at([t_now]).mean[0]``.

        Args:
            times: ``(T,)`` clock times [s], the clock of :meth:`update`.
            mode: ``"map"`` or ``"mixture"``, as :meth:`trajectory`.

        Returns:
            :class:`~torchpromp.TrajectoryDistribution`, mean/std ``(T, Q)``.
        """
        kind = np.asarray(times.detach().cpu() if isinstance(times, torch.Tensor)
                          else times).dtype.kind
        if kind not in "iuf":
            raise TypeError(f"trajectory_at: times must be numbers [s], got {times!r}")
        with self._publish:                 # the estimate and the posterior of one state
            return self.trajectory(self.phase_estimate.phase_at(times), mode=mode)
