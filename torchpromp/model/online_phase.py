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
(default grid 29 x 31, K = 3, P = 3, N = 20: 78 MB; 0.07-0.09 s per update on one thread
of the shared 2-core CPU: the downdate in place, the mean from its factor). With many
observed DoFs it grows with ``(P*N)^2``: 12 DoFs, K = 4 hold 1.66 GB on the default grid
(~1.1 s per update); a state above :data:`STATE_WARN_BYTES` is logged as a warning with
the grid that would fit.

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

from ..core.conditioning import condition_gaussians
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
from ..core.posterior_update import downdate_, factor_mean, update_factor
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

__all__ = ["STATE_WARN_BYTES", "PhaseEstimatingOnlineConditioner", "physical_memory"]

logger = logging.getLogger(__name__)

#: a candidate state larger than this [bytes] is logged as a warning
STATE_WARN_BYTES = 2**30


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

    Attributes (after each :meth:`update`):
        grid_log_likelihood: ``(A, O, K)`` ``log p(y* | k, alpha, t0)``.
        n_observations: observations so far.
        n_timing_observations: those the timing likelihood has read (some of their
            DoFs, at least).
    """

    def __init__(self, model, dofs=None, out_dofs=None, phase_out=None, noise=None,
                 speed_factors=None, offsets=None, speed_prior_std="auto",
                 speed_prior_floor: float = SPEED_PRIOR_FLOOR, temperature="auto",
                 n_offsets: int | None = None, timing_spacing="auto"):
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
        self._mean, self._cov = mu, cov.reshape(K, P * N, P * N)   # shared until the 1st update
        self._times, self._values = [], []
        self._ll = None
        self._post = None
        self._t_ref = None             # the first observed time: the clock of the grid
        self._last_bin = [None] * len(self.dofs)   # per DoF, the bin of its last read entry
        self._slow_warned = False
        self.n_timing_observations = 0
        self._rel_offsets = None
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
        a = self.speed_factors
        tt = torch.tensor([t - t_ref], dtype=m.dtype, device=m.device)
        z = candidate_phases(tt, a, offsets, lay.duration).reshape(-1, 1)   # (C, 1)
        ob = build_observations(lay.basis, z, self.dofs, lay.dof_names, y_read, self.noise,
                                self._default_noise)
        local = torch.arange(P, device=m.device)
        cond = condition_gaussians(self._mean, self._cov, ob.phi, local, ob.y, ob.mask,
                                   ob.noise, P, N, keep_products=True)     # eq. (5), (18)
        ll = cond.log_likelihood if self._ll is None else self._ll + cond.log_likelihood
        if not bool(torch.isfinite(ll).any()):
            raise ValueError(f"update: non-finite log-likelihoods at time {t}; state "
                             "unchanged")
        V = update_factor(self._cov, cond, None, P, N)                 # (C, K, m, PN)
        mean = factor_mean(self._mean, V, cond)                          # eq. (5)
        if self._cov.shape[:-2] != V.shape[:-2] or not self._cov.is_contiguous():
            # the first update: the shared prior, broadcast into the one (C, K, PN, PN)
            # state tensor (later updates rewrite it in place: no second one)
            out = self._cov.new_empty(*V.shape[:-2], V.shape[-1], V.shape[-1])
            self._cov = out.copy_(self._cov.expand_as(out))
        downdate_(self._cov, V)                                          # eq. (5)
        self._mean, self._ll, self._rel_offsets, self._t_ref = mean, ll, offsets, t_ref
        self._last_bin = [b if r else last for r, last in zip(read, self._last_bin)]
        self.n_timing_observations += 1
        self._warn_if_slow(time.perf_counter() - started)
        self.offsets = offsets.to(torch.float64) + t_ref
        self._times.append(t)
        self._values.append(y[0])
        self._post = None
        return self.probs

    def _warn_if_slow(self, seconds: float) -> None:
        """Log once when an update of the candidates (after the first, which allocates the
        state) takes longer than the time between the samples they read: a live stream
        would fall behind."""
        if self._slow_warned or self.n_timing_observations < 2 or \
                self.timing_spacing is None or seconds <= self.timing_spacing:
            return
        self._slow_warned = True
        logger.warning(
            "PhaseEstimatingOnlineConditioner: an update of the %d x %d candidates took "
            "%.3g s, longer than the %.3g s between the samples the timing reads "
            "(timing_spacing): a live stream would fall behind. Pass a coarser grid "
            "(speed_factors=np.geomspace(0.5, 2, 9), n_offsets=9: ~10x faster) or fewer "
            "dofs (README, 'Phase (speed) estimation')", len(self.speed_factors),
            self.n_offsets, seconds, self.timing_spacing)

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

    def mean(self) -> torch.Tensor:
        """``(T, Q)`` predicted mean trajectory of the output DoFs under component C."""
        return self.trajectory().mean
