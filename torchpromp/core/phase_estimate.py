"""The result of phase (speed) estimation: :class:`PhaseEstimate` (see
:mod:`torchpromp.core.phase` for the estimator and its module notes)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from .phase_grid import candidate_phases

__all__ = ["PhaseEstimate"]


@dataclass
class PhaseEstimate:
    """The estimated speed factor and time offset of an observed movement.

    Attributes:
        alpha: MAP speed factor of component C (duration scale: the movement lasts
            ``alpha * T_mean``).
        t0: MAP start time of component C [s].
        alpha_mean: posterior mean of alpha given component C.
        t0_mean: posterior mean of t0 given component C [s].
        alpha_std: posterior standard deviation of alpha (see the module notes).
        t0_std: posterior standard deviation of t0 [s].
        speed_factors: ``(A,)`` the (final) grid of speed factors.
        offsets: ``(O,)`` the (final) grid of offsets [s].
        log_likelihood: ``(A, O)`` ``log p(y* | alpha, t0)`` over that grid (eq. 18 summed
            over the components with the mixture weights; the data term, no prior).
        component_log_likelihood: ``(A, O, K)`` ``log p(y* | k, alpha, t0)``.
        phases: ``(n,)`` phases of the observations under the MAP candidate (clipped).
        duration: ``T_mean`` [s], the mean demo duration the phases refer to.
        coarse_log_likelihood: ``(A0, O0)`` the first grid's log-likelihoods (equal to
            ``log_likelihood`` without refinement).
        component: C, the most probable component (argmax of ``component_probs``).
        component_probs: ``(K,)`` ``p(k | y*)`` with the timing marginalized over the
            coarse grid (eq. 16, 18).
        component_log_marginal: ``(K,)`` ``log sum_c p(c | k) p(y* | k, c)`` (coarse grid).
        log_prior: ``(A0,)`` the normalized log prior of the coarse speed grid given
            component C (zeros minus ``log A0`` for the flat prior).
        offset_log_prior: ``(O0,)`` the normalized log prior of the coarse offsets (the
            start-time prior of the timing estimate; ``-log O0`` everywhere for the flat
            prior).
        component_alpha: ``(K,)`` each component's own MAP speed factor (coarse grid, with
            the prior; entry C is ``alpha``): a second task that explains the data at a
            very different speed shows here (the speed/task ambiguity of a partly
            observed movement).
        component_t0: ``(K,)`` each component's MAP start time [s] (entry C is ``t0``).
        temperature: the likelihood temperature ``tau`` of the timing posterior (the MAPs,
            means and stds above; see the module notes).
        component_log_prior: ``(A0, K)`` each component's normalized log speed prior on
            the coarse grid (column C is ``log_prior``; all columns equal for a shared
            prior).
    """

    alpha: float
    t0: float
    alpha_mean: float
    t0_mean: float
    alpha_std: float
    t0_std: float
    speed_factors: torch.Tensor
    offsets: torch.Tensor
    log_likelihood: torch.Tensor
    component_log_likelihood: torch.Tensor
    phases: torch.Tensor
    duration: float
    coarse_log_likelihood: torch.Tensor | None = None
    component: int = 0
    component_probs: torch.Tensor | None = None
    component_log_marginal: torch.Tensor | None = None
    log_prior: torch.Tensor | None = None
    component_alpha: torch.Tensor | None = None
    component_t0: torch.Tensor | None = None
    temperature: float = 1.0
    offset_log_prior: torch.Tensor | None = None
    component_log_prior: torch.Tensor | None = None

    def __repr__(self) -> str:
        """The estimate in one line (the grids and tables are attributes; their shapes).

        Returns:
            e.g. ``PhaseEstimate(alpha=1.104 +- 0.032, t0=0.012 +- 0.021 s, component=2
            (p=0.97), n=20 phases, grid 11 x 11, ...)``.
        """
        p = ("" if self.component_probs is None
             else f" (p={float(self.component_probs.reshape(-1)[self.component]):.3g})")
        return (f"PhaseEstimate(alpha={self.alpha:.4g} +- {self.alpha_std:.2g}, "
                f"t0={self.t0:.4g} +- {self.t0_std:.2g} s, component={self.component}{p}, "
                f"duration={self.duration:.4g} s, temperature={self.temperature:.3g}, "
                f"n={self.phases.numel()} phases, grid {self.speed_factors.numel()} x "
                f"{self.offsets.numel()}; the tables are attributes, e.g. "
                f"log_likelihood {tuple(self.log_likelihood.shape)})")

    def shifted(self, dt: float) -> PhaseEstimate:
        """The same estimate on a clock shifted by ``dt`` seconds (``t0``, ``t0_mean``,
        ``offsets`` and ``component_t0`` plus ``dt``, in float64): estimation runs on times
        relative to the first observation, so that a float32 model keeps the precision of
        epoch time stamps.

        Args:
            dt: the shift [s].

        Returns:
            a new :class:`PhaseEstimate`.
        """
        f64 = torch.float64
        return replace(self, t0=self.t0 + dt, t0_mean=self.t0_mean + dt,
                       offsets=self.offsets.to(f64) + dt,
                       component_t0=None if self.component_t0 is None
                       else self.component_t0.to(f64) + dt)

    def phase_at(self, times) -> torch.Tensor:
        """The phases of clock times under the estimate (component C's MAP timing):
        ``clip((t - t0) / (alpha * duration), 0, 1)``, e.g. to read a prediction at the
        time stamps of a recording (``post.trajectory(est.phase_at(t))``).

        Args:
            times: ``(T,)`` times [s] (a number, list, array or tensor).

        Returns:
            ``(T,)`` float64 phases in [0, 1] (on the device of ``phases``).
        """
        t = torch.as_tensor(times, dtype=torch.float64, device=self.phases.device)
        if t.ndim > 1:
            raise ValueError(f"phase_at: times must be (T,), got {tuple(t.shape)}")
        if not bool(torch.isfinite(t).all()):
            raise ValueError("phase_at: times must be finite")
        one = torch.ones(1, dtype=torch.float64, device=t.device)
        return candidate_phases(t.reshape(-1), self.alpha * one, self.t0 * one,
                                self.duration).reshape(-1)

    def time_at(self, phases) -> torch.Tensor:
        """The clock times of phases under the estimate, ``t0 + z alpha duration`` (the
        inverse of :meth:`phase_at` inside the movement; ``time_at(1.0)`` is its expected
        end).

        Args:
            phases: ``(T,)`` phases in [0, 1].

        Returns:
            ``(T,)`` float64 times [s].
        """
        z = torch.as_tensor(phases, dtype=torch.float64, device=self.phases.device)
        if z.ndim > 1 or not bool(((z >= 0) & (z <= 1)).all()):
            raise ValueError("time_at: phases must be (T,) values in [0, 1]")
        return self.t0 + z.reshape(-1) * (self.alpha * self.duration)
