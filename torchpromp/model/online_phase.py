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
updates of ``(P*N, P*N)`` covariances (C candidates); memory ``C * K * (P*N)^2`` numbers
(default grid 29 x 51, K = 3, P = 3, N = 20: 128 MB; 0.07-0.09 s per update on one thread
of the shared 2-core CPU: the downdate in place, the mean from its factor). With many
observed DoFs it grows with ``(P*N)^2``: 12 DoFs, K = 4 hold 1.66 GB on the default grid
(~1.1 s per update); a state above :data:`STATE_WARN_BYTES` is logged as a warning with
the grid that would fit.

Two things make a live stream cheaper than that, the estimate unchanged. A candidate whose
start time ``t0`` is still ahead has read every observation at phase 0, so all of them
share one Gaussian per component until their movement starts (exact). And the pairs that
fall more than ``prune_margin`` nats below the best in recognition and in their
component's timing posterior stop being updated (:mod:`torchpromp.core.candidate_pruning`):
as the human moves the posterior concentrates, and a fifth into the movement 1 pair in 10
or fewer is left.

Recognition ``p(k | y*)`` marginalizes the timing over the grid with the same speed prior as
the batch estimator (learned from the demos' durations, with a broad floor); the trajectory
prediction conditions the model at the most probable component's MAP phases of all
observations so far (:meth:`posterior`, cached until the next update). The candidates read
the entries the batch estimator reads (at most one per DoF and time bin,
:mod:`torchpromp.core.phase_thinning`), so a fast stream updates them about 56 times per
movement duration on the default grid and only stores the other samples.
"""

from __future__ import annotations

import logging
import math
import time

import torch

from ..core.candidate_pruning import DEFAULT_MARGIN, kept_candidates
from ..core.memory import physical_memory
from ..core.observation_inputs import as_tensor, check_has_values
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
from ..core.phase_thinning import resolve_spacing, time_bin
from .candidate_states import CandidateStates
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

__all__ = ["LAG_WARN_SECONDS", "STATE_WARN_BYTES", "PhaseEstimatingOnlineConditioner",
           "physical_memory"]

logger = logging.getLogger(__name__)

#: a candidate state larger than this [bytes] is logged as a warning
STATE_WARN_BYTES = 2**30
#: a stream whose timing updates have taken this many seconds [s] more than the stream
#: time they cover is logged as falling behind
LAG_WARN_SECONDS = 0.5


class PhaseEstimatingOnlineConditioner:
    """Recursive conditioning of a fitted model on time-stamped observations.

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.
        dofs: the P observed DoFs (indices or names); default ``model.observed``.
        out_dofs: the Q predicted DoFs; default ``model.inferred``.
        phase_out: ``(T,)`` output phases of :meth:`mean` (default 100 in [0, 1]).
        noise: observation noise variance: scalar, ``(P,)`` or ``(P, P)``; default
            ``model.obs_noise_``.
        speed_factors: candidate alphas (> 0); default as
            :func:`~torchpromp.model.phase_estimation.estimate_phase`.
        offsets: candidate start times [s]; default, fixed at the first update,
            ``t_first + duration_ * linspace(-0.5, 0.5, n_offsets)``.
        speed_prior_std: the speed prior's spread, as
            :func:`~torchpromp.model.phase_estimation.estimate_phase` (default ``"auto"``;
            the start-time prior around the first observation has ``s duration_``).
        speed_prior_floor: the weight of their broad parts (default 0.05).
        temperature: the likelihood temperature of the timing posterior, as
            :func:`~torchpromp.model.phase_estimation.estimate_phase` (default ``"auto"``:
            the model's ``timing_temperature_``).
        n_offsets: the number of default offsets (51), for a coarser grid when the start
            time is not known before the first observation (the live case).
        timing_spacing: as :func:`~torchpromp.model.phase_estimation.estimate_phase`:
            the candidates are updated with at most one observation of each DoF per bin
            of this many seconds from the first observed time (``"auto"``:
            ``min(speed_factors) * duration_ / 28``; None: every one); the others are
            kept for :meth:`posterior` and cost nothing more.
        prune_margin: candidate-component pairs more than this many nats below the best
            in both recognition and their component's timing posterior stop being
            updated (:mod:`torchpromp.core.candidate_pruning`; their log-likelihood
            reads -inf): as the human moves the posterior concentrates, and the updates
            get 10-50x cheaper. Default 30 (the probabilities move by ~1e-9 at most);
            None updates every candidate (the batch estimator's grid exactly).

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
                 prune_margin: float | None = DEFAULT_MARGIN):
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
        self.speed_factors, grid = phase_grids(model, 0.0, speed_factors, offsets, n_offsets)
        self.n_offsets = len(grid)
        self._given_offsets = None if offsets is None else \
            check_grid(offsets, "offsets", False, torch.float64, model.device)
        self._warn_size(len(self.speed_factors), len(grid), P * model.n_basis)
        s = resolve_speed_prior(model, speed_prior_std, speed_prior_floor)
        speeds = resolve_component_speeds(model, speed_prior_std)
        self._log_prior = speed_log_priors(self.speed_factors, s, speed_prior_floor,
                                           speeds=speeds)
        self._speed_prior = (s, speed_prior_floor)          # the start-time prior's too
        self.temperature = resolve_temperature(model, temperature)
        self.timing_spacing = resolve_spacing(timing_spacing, float(lay.duration),
                                              float(self.speed_factors.min()))
        if prune_margin is not None:
            prune_margin = real_scalar(prune_margin)
            if isinstance(prune_margin, bool) or not isinstance(prune_margin, (int, float)):
                raise TypeError(f"prune_margin must be a number of nats or None, got "
                                f"{prune_margin!r}")
            if not math.isfinite(prune_margin) or prune_margin <= 0:
                raise ValueError(f"prune_margin must be a positive number of nats or None, "
                                 f"got {prune_margin!r}")
        self.prune_margin = None if prune_margin is None else float(prune_margin)
        self.reset()

    def _warn_size(self, A: int, O: int, PN: int) -> None:
        """Warn when the ``(A * O, K, PN, PN)`` state exceeds :data:`STATE_WARN_BYTES`."""
        K, size = self.model.n_components, torch.finfo(self.model.dtype).bits // 8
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

    def reset(self) -> None:
        """Back to the prior (no observations); default offsets are chosen again."""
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
        self._slow_warned = False
        self._busy = 0.0               # seconds spent in timing updates (the lag warning)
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
        m, lay = self.model, self.layout
        P, N = len(self.dofs), m.n_basis
        t = self._checked_time(t)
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
        seen = ~torch.isnan(y[0])
        if self._t_ref is None and not bool(seen.any()):
            return self.probs                  # nothing observed yet: no clock, no grid
        t_ref = t if self._t_ref is None else self._t_ref
        b = time_bin(t - t_ref, self.timing_spacing)
        # the entries the timing reads: each DoF's first in its time bin (core/phase_thinning)
        read = [bool(seen[j]) and (b is None or self._last_bin[j] != b) for j in range(P)]
        if self._t_ref is not None and not any(read):
            self._times.append(t)              # not read by the timing: kept for posterior()
            self._values.append(y[0])
            self._post = None
            return self.probs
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
        self._ll, self._rel_offsets, self._t_ref = ll.reshape(C, K), offsets, t_ref
        if self.prune_margin is not None:
            self._prune(len(a), len(offsets), K)
        self._last_bin = [b if r else last for r, last in zip(read, self._last_bin)]
        self.n_timing_observations += 1
        self._warn_if_slow(time.perf_counter() - started, t)
        self.offsets = offsets.to(torch.float64) + t_ref
        self._times.append(t)
        self._values.append(y[0])
        self._post = None
        return self.probs

    def _prune(self, A: int, O: int, K: int) -> None:
        """Stop updating the negligible pairs (:mod:`torchpromp.core.candidate_pruning`,
        :meth:`~torchpromp.model.candidate_states.CandidateStates.prune`)."""
        m = self.model
        if self._offset_prior is None:
            duration = float(self.layout.duration)
            start = start_time_prior(0.0, duration, *self._speed_prior, self._rel_offsets)
            self._offset_prior = start(self._rel_offsets)
        keep = kept_candidates(self._ll.reshape(A, O, K), torch.log(m.weights_),
                               self._log_prior, self._offset_prior, self.temperature,
                               self.prune_margin).reshape(-1)
        self._states.prune(keep)
        self._ll = self._states.ll.reshape(self._ll.shape)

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

    def _warn_if_slow(self, seconds: float, t: float) -> None:
        """Log once when the timing updates so far have taken more than
        :data:`LAG_WARN_SECONDS` longer than the stream time they cover: a live loop that
        waits for each update would be that far behind (the first updates, before the
        posterior concentrates, are the slowest)."""
        self._busy += seconds
        lag = self._busy - (t - self._t_ref)
        if self._slow_warned or lag <= LAG_WARN_SECONDS:
            return
        self._slow_warned = True
        logger.warning(
            "PhaseEstimatingOnlineConditioner: the timing updates of the %d x %d candidates "
            "(%d of them still updated) took %.3g s while the stream advanced %.3g s: a "
            "live loop would be %.3g s behind. Pass a coarser grid "
            "(speed_factors=np.geomspace(0.5, 2, 9), n_offsets=9: ~10x faster), fewer "
            "dofs, or call update() from a worker thread (it releases the GIL) (README, "
            "'Phase (speed) estimation')", len(self.speed_factors), self.n_offsets,
            self.n_active, self._busy, t - self._t_ref, lag)

    @staticmethod
    def _checked_time(t) -> float:
        """The time stamp of :meth:`update` as a finite float, or an error naming it."""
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

    # ------------------------------------------------------------------ estimates
    def _check_started(self) -> None:
        if self._ll is None:
            raise RuntimeError("no observations yet: call update(t, value) first")

    @property
    def grid_log_likelihood(self) -> torch.Tensor:
        """``(A, O, K)`` ``log p(y*_1..t | k, alpha, t0)`` on the candidate grid."""
        self._check_started()
        return self._ll.reshape(self.speed_factors.shape[0], self.offsets.shape[0], -1)

    @property
    def phase_estimate(self) -> PhaseEstimate:
        """The current :class:`~torchpromp.core.phase.PhaseEstimate` on the grid (no
        refinement: equal to ``estimate_phase(..., refine=False)`` on the same grid)."""
        ll = self.grid_log_likelihood                                  # checks it started
        times = (torch.tensor(self._times, dtype=torch.float64, device=self.model.device)
                 - self._t_ref).to(self.model.dtype)
        duration, o = float(self.layout.duration), self._rel_offsets
        start = start_time_prior(0.0, duration, *self._speed_prior, o)   # the first observed
        return estimate_from_grid(ll, torch.log(self.model.weights_), self.speed_factors, o,
                                  times, duration, self._log_prior, self.temperature,
                                  start(o)).shifted(self._t_ref)

    @property
    def probs(self) -> torch.Tensor:
        """``(K,)`` ``p(k | y*)`` with the timing marginalized over the grid (eq. 16, 18);
        the prior weights before any observation."""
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
        return self.posterior().trajectory(z, self.out_dofs, mode=mode)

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
        return self.trajectory(self.phase_estimate.phase_at(times), mode=mode)
