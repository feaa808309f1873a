"""Inference with a fitted :class:`~torchpromp.InteractionProMP`: conditioning and
recognition (eq. 5, 9, 16-18), the prior trajectory distribution (eq. 4, 10), sampling and
the scikit-learn-style scores (``predict_proba``, ``score_samples``, ``score``, ``bic``,
``aic``).

:class:`InferenceMixin` holds these methods of the model; it is not used on its own.
"""

from __future__ import annotations

import inspect
import math
import warnings

import torch

from ..core.cache_keys import version
from ..core.exceptions import user_stacklevel
from ..core.linalg import cholesky
from ..core.mixture import estimate_log_gaussian_prob
from ..core.threads import numel, sized_threads
from ..core.trajectory import trajectory_mean, trajectory_var
from .one_shot import condition_one
from .orientation_check import learned_quaternions, quaternion_sign_messages
from .params import check_integer, check_seed
from .phase_estimation import condition_with_phase
from .phase_estimation import estimate_phase as estimate_phase_fn
from .posterior import Posterior, TrajectoryDistribution, condition_mixture
from .prior_blocks import PriorBlocks
from .value_range import far_outside, value_range

__all__ = ["InferenceMixin"]


def _check_flat(phi: torch.Tensor, what: str) -> None:
    """Refuse a batch of output phases where the prior takes one ``(T,)`` vector."""
    if phi.ndim != 2:
        raise ValueError(f"{what}: phase_out must be one (T,) vector of phases, got shape "
                         f"{tuple(phi.shape[:-1])} (a batch of output phases is for "
                         "Posterior.trajectory, one row per query)")


class InferenceMixin:
    """The inference methods of :class:`~torchpromp.InteractionProMP` (see there)."""

    @sized_threads(lambda self, phase, values=None, *a, **kw: numel(values)
                   * self.n_components * self.means_.shape[-1] * self.n_basis)
    def condition(self, phase, values, dofs=None, noise=None, velocities=None,
                  velocity_noise=None, duration=None, times=None, estimate_phase: bool = False,
                  phase_options: dict | None = None, **unknown) -> Posterior:
        """Condition every component on observations y* (eq. 5, 9) and recognize (16-18).

        Args:
            phase: ``(..., n)`` phases of the observations (each row its own phase, so
                observations may be sparse and asynchronous).
            values: ``(..., n, P)`` observed positions of the P DoFs ``dofs``; NaN marks a
                missing entry. Leading dims are independent queries.
            dofs: indices or names of the P observed DoFs; default the model's ``observed``.
            noise: observation noise variance: scalar, ``(P,)`` per DoF, ``(P, P)`` per time
                step, or ``(n*P, n*P)`` (time-major) for the whole sequence; default
                ``obs_noise_``.
            velocities: optional ``(..., n, P)`` observed velocities (d/dt, in units per
                second) at the same phases.
            velocity_noise: noise variance of ``velocities``, in the same forms as
                ``noise`` (scalar, ``(P,)``, ``(P, P)`` or ``(n*P, n*P)``); default
                ``velocity_noise_``.
            duration: seconds per unit phase for velocities (default ``duration_``).
            times: with ``estimate_phase=True``: ``(n,)`` time stamps [s] of one query's
                observations (``phase`` must then be None).
            estimate_phase: estimate the speed factor and start time from ``times``
                (:func:`~torchpromp.model.phase_estimation.condition_with_phase`: eq. 18 on
                a grid with the speed prior learned from the demos' durations) and condition
                at the estimated phases; ``p(k | y*)`` marginalizes the timing and the
                estimate is ``post.phase_estimate``. Positions only (no ``velocities``).
            phase_options: keywords of
                :func:`~torchpromp.model.phase_estimation.estimate_phase` (``speed_factors``,
                ``offsets``, ``refine``, ``speed_prior_std``, ``speed_prior_floor``, ...).
            unknown: no other keyword is accepted; one of
                :func:`~torchpromp.model.phase_estimation.estimate_phase`'s given here is a
                ``TypeError`` that points to ``phase_options``.

        Returns:
            :class:`Posterior` with ``log_likelihood`` and ``probs`` ``(..., K)`` and
            ``component`` ``(...)``.
        """
        if unknown:
            name = next(iter(unknown))
            hint = (f"; the keywords of tp.estimate_phase go in phase_options={{{name!r}: "
                    "...}" if name in inspect.signature(estimate_phase_fn).parameters else "")
            raise TypeError(f"condition() got an unexpected keyword argument {name!r}{hint}")
        post = self._condition(phase, values, dofs, noise, velocities, velocity_noise,
                               duration, times, estimate_phase, phase_options)
        self.warn_far_outside(values, dofs)          # after the checks of the input
        return post

    def _condition(self, phase, values, dofs, noise, velocities, velocity_noise, duration,
                   times, estimate_phase, phase_options) -> Posterior:
        if not isinstance(estimate_phase, bool):
            raise TypeError(f"condition: estimate_phase must be True or False, got "
                            f"{estimate_phase!r}")
        if estimate_phase or times is not None or phase_options is not None:
            if not estimate_phase:
                raise ValueError("condition: times/phase_options are used only with "
                                 "estimate_phase=True (else give the phases)")
            if times is None or phase is not None:
                raise ValueError("condition: estimate_phase=True needs times=(n,) time stamps "
                                 "and phase=None (the phases are estimated)")
            if velocities is not None:
                raise ValueError("condition: estimate_phase=True conditions on positions "
                                 "only; velocities are not supported")
            return condition_with_phase(self, times, values, dofs, noise,
                                        **(phase_options or {}))
        if noise is None and velocities is None and velocity_noise is None \
                and duration is None:
            post = condition_one(self, phase, values, dofs)     # one observation, one query
            if post is not None:
                return post
        lay = self.layout()
        blocks = self.prior_blocks()                  # blocks.mean/cov: means_, covariances_
        return condition_mixture(lay, torch.log(self.weights_), blocks.mean, blocks.cov,
                                 None, phase, values, dofs, noise, velocities, velocity_noise,
                                 duration, blocks)

    def warn_far_outside(self, values, dofs=None) -> None:
        """Warn when observed values lie far outside every component's band
        (:mod:`torchpromp.model.value_range`: another unit than the training data's), and
        when observed quaternion DoFs are in another sign convention than the learned ones
        (:mod:`torchpromp.model.orientation_check`).

        Args:
            values: ``(..., n, P)`` observed values.
            dofs: the P observed DoFs (indices or names); default the model's ``observed``.
        """
        # keyed on the prior's own tensors (held: their ids are not reused) and versions;
        # nothing of an autograd graph is kept
        m, c = self.means_, self.covariances_
        cache = self.__dict__.get("_value_range_cache")
        if cache is None or cache[0] is not m or cache[1] is not c or \
                cache[2] != (version(m), version(c)):
            cache = (m, c, (version(m), version(c)), *value_range(self),
                     learned_quaternions(self))
            self.__dict__["_value_range_cache"] = cache
        if dofs is None:
            idx = self.observed
        else:
            lay = self.layout()
            try:
                idx = lay.resolve(dofs, lay.observed)
            except (ValueError, TypeError, IndexError, KeyError):
                return                              # conditioning names the bad dofs
        for message in quaternion_sign_messages(cache[5], values, idx, self.dof_names):
            warnings.warn(message, UserWarning, stacklevel=user_stacklevel())
        far = far_outside(cache[3], cache[4], values, idx, self.dof_names)
        if far:
            names = ", ".join(far[:3]) + (f" and {len(far) - 3} more" if len(far) > 3 else "")
            warnings.warn(f"the observed values of DoF(s) {names} lie far outside what the "
                          "model learned (at their median, more than 30 times its band's "
                          "half-width from its centre, or more than 20 times nearer zero "
                          "than any value it learned): are they in the units of the "
                          "training data (metres, not millimetres, or millimetres, not "
                          "metres; radians, not degrees)? The recognition and prediction "
                          "below are not to be trusted", UserWarning,
                          stacklevel=user_stacklevel())

    def prior_blocks(self) -> PriorBlocks:
        """The cached per-DoF blocks of the fitted prior that conditioning reads
        (:class:`~torchpromp.model.posterior.PriorBlocks`); rebuilt whenever ``means_`` or
        ``covariances_`` is replaced or modified in place (refit, ``load_state_dict``,
        ``.to(...)``)."""
        cache = self.__dict__.get("_prior_blocks_cache")
        if cache is None or not cache.matches(self.means_, self.covariances_):
            cache = PriorBlocks(self.means_, self.covariances_, self.n_dofs, self.n_basis)
            # a prior that requires grad: its blocks carry the graph of this call only
            self.__dict__["_prior_blocks_cache"] = None if cache.grad else cache
        return cache

    def recognize(self, phase, values, dofs=None, **kw) -> torch.Tensor:
        """Recognize the interaction (eq. 16-18): the same as ``condition(...).probs``.

        Args:
            phase: ``(..., n)`` phases of the observations (as in :meth:`condition`).
            values: ``(..., n, P)`` observed positions, NaN = missing (as in
                :meth:`condition`).
            dofs: indices or names of the P observed DoFs; default the model's
                ``observed``.
            **kw: the other keywords of :meth:`condition` (``noise``, ``velocities``,
                ``velocity_noise``, ``duration``, ``times``, ``estimate_phase``,
                ``phase_options``).

        Returns:
            ``p(k | y*)`` ``(..., K)``.
        """
        return self.condition(phase, values, dofs, **kw).probs

    def predict(self, phase, values, phase_out, dofs=None, out_dofs=None, mode: str = "map",
                **kw) -> torch.Tensor:
        """Mean trajectory of the inferred DoFs given observations (eq. 5, 19).

        Args:
            phase: ``(..., n)`` phases of the observations (as in :meth:`condition`).
            values: ``(..., n, P)`` observed positions, NaN = missing (as in
                :meth:`condition`).
            phase_out: ``(T,)`` output phases in [0, 1], or ``(..., T)`` one row per query.
            dofs: indices or names of the P observed DoFs; default the model's
                ``observed``.
            out_dofs: indices or names of the Q output DoFs; default the DoFs that are not
                observed (the robot's), or all D when every DoF is observed.
            mode: as in :meth:`Posterior.trajectory`: ``"map"`` (default) the most probable
                component's posterior, or ``"mixture"`` the moment-matched mixture.
            **kw: the other keywords of :meth:`condition` (``noise``, ``velocities``,
                ``velocity_noise``, ``duration``, ``times``, ``estimate_phase``,
                ``phase_options``).

        Returns:
            ``(..., T, Q)`` posterior mean trajectory.
        """
        post = self.condition(phase, values, dofs, **kw)
        out = post.layout.resolve(out_dofs, self.inferred or range(self.n_dofs))
        return post.trajectory(phase_out, out, mode=mode).mean

    def trajectory(self, phase_out, dofs=None, derivative: bool = False,
                   predictive: bool | None = None) -> TrajectoryDistribution:
        """Prior trajectory distribution of every component (eq. 4, 10).

        Args:
            phase_out: ``(T,)`` phases in [0, 1].
            dofs: indices or names of the Q DoFs to return; default all D.
            derivative: velocities ``psi'(z)^T w / duration`` instead of positions.
            predictive: as in :meth:`Posterior.trajectory`: ``True`` adds ``residual_var_``
                (the distribution of a new recording), ``False`` is the weight
                uncertainty of eq. (10) only; ``None`` (default) is ``True`` for positions
                when ``residual_var_`` is known.

        Returns:
            :class:`TrajectoryDistribution` with mean/std ``(K, T, Q)``.
        """
        lay = self.layout()
        dof_list, phi, z = lay.output_basis(phase_out, dofs, derivative)
        _check_flat(phi, "trajectory")
        idx = torch.as_tensor(dof_list, device=self.device)
        D, N = self.n_dofs, self.n_basis
        mu = trajectory_mean(self.means_, phi, idx, D, N)
        var = trajectory_var(self.covariances_, None, phi, idx, D, N)
        var = var + lay.recording_var(idx, predictive, derivative)
        return TrajectoryDistribution(z, mu, var, [self.dof_names[d] for d in dof_list])

    def sample(self, n: int, phase_out, generator: torch.Generator | None = None) -> torch.Tensor:
        """Sample ``n`` trajectories of all D DoFs from the mixture (eq. 4, 11).

        Components are drawn with probabilities ``weights_``, weights from
        ``N(mu_k, Sigma_k)`` via Cholesky factors.

        Args:
            n: number of trajectories (an integer >= 1).
            phase_out: ``(T,)`` output phases in [0, 1].
            generator: a CPU ``torch.Generator``, an integer seed >= 0 (a fresh generator
                seeded with it) or None (torch's global generator).

        Returns:
            ``(n, T, D)`` sampled position trajectories.
        """
        n = check_integer("sample: n", n, 1)
        if generator is not None and not isinstance(generator, torch.Generator):
            try:
                seed = check_seed("sample: generator", generator)
            except (TypeError, ValueError):
                raise TypeError("sample: generator must be a torch.Generator, an integer seed "
                                f">= 0 or None, got {generator!r}") from None
            generator = torch.Generator().manual_seed(seed)
        _, phi, _ = self.layout().output_basis(phase_out, None, False)
        _check_flat(phi, "sample")
        k = torch.multinomial(self.weights_.cpu().double(), int(n), replacement=True,
                              generator=generator).to(self.device)
        eps = torch.randn(int(n), self.means_.shape[-1], generator=generator,
                          dtype=torch.float64).to(dtype=self.dtype, device=self.device)
        L = cholesky(self.covariances_, what="component covariance")
        w = self.means_[k] + torch.einsum("sde,se->sd", L[k], eps)
        return torch.einsum("tn,sdn->std", phi, w.reshape(int(n), self.n_dofs, self.n_basis))

    # ------------------------------------------------------------------ scikit-learn style
    def predict_proba(self, phase, values, dofs=None, **kw) -> torch.Tensor:
        """scikit-learn's name for :meth:`recognize`: ``p(k | y*)`` (eq. 16-18).

        Args:
            phase: ``(..., n)`` phases of the observations.
            values: ``(..., n, P)`` observed values of the DoFs ``dofs``.
            dofs: observed DoFs (default the model's ``observed``).
            **kw: further arguments of :meth:`condition` (``noise``, ...).

        Returns:
            ``(..., K)`` component probabilities.
        """
        return self.recognize(phase, values, dofs, **kw)

    def score_samples(self, demos) -> torch.Tensor:
        """Log-likelihood of each demo's weight vector under the mixture (eq. 11),
        ``log sum_k alpha_k N(w_i; mu_k, Sigma_k)``.

        The demos are projected with :meth:`project` (eq. 8); the density is that of the
        ``D*N`` weights (scikit-learn's ``GaussianMixture.score_samples`` on them), not
        of the raw samples.

        Args:
            demos: :class:`~torchpromp.Demonstrations` or a list of ``(T_i, D)`` arrays with
                the model's D DoFs.

        Returns:
            ``(M,)`` log-densities.
        """
        self.check_fitted()
        W = self.project(demos)
        chol = cholesky(self.covariances_, what="component covariance")
        logp = estimate_log_gaussian_prob(W[None], self.means_[None], chol[None])[0]
        return torch.logsumexp(logp + torch.log(self.weights_), dim=-1)

    def score(self, demos) -> float:
        """Mean of :meth:`score_samples` over the demos (scikit-learn's ``score``).

        Args:
            demos: as in :meth:`score_samples`.

        Returns:
            the mean log-likelihood per demo.
        """
        return float(self.score_samples(demos).mean())

    def n_parameters(self) -> int:
        """Free parameters of the fitted mixture: ``K - 1`` weights, ``K*D*N`` mean entries
        and the covariance entries (``D*N (D*N + 1) / 2`` per component for ``"full"``,
        ``D * N (N + 1) / 2`` for ``"diag"``, ``d q - q (q - 1) / 2`` loadings plus 1
        (``"ppca"``) or ``d`` (``"factor"``) noise variances).

        Returns:
            int, the count used by :meth:`bic` and :meth:`aic`.
        """
        self.check_fitted()
        K, D, N = self.n_components, self.n_dofs, self.n_basis
        d = D * N
        if self.covariance_type == "full":
            cov = d * (d + 1) // 2
        elif self.covariance_type == "diag":
            cov = D * N * (N + 1) // 2
        else:                  # q loadings per dimension minus the rotation, plus the noise
            q = self.n_factors_ if self.n_factors_ is not None else self.n_factors
            cov = d * q - q * (q - 1) // 2 + (1 if self.covariance_type == "ppca" else d)
        return K * (d + cov) + K - 1

    def bic(self, demos) -> float:
        """Bayesian information criterion of the demos' weights (lower is better):
        ``-2 M score + n_parameters log M`` (scikit-learn's ``bic``).

        Args:
            demos: as in :meth:`score_samples`.

        Returns:
            the BIC.
        """
        ll = self.score_samples(demos)
        return float(-2.0 * ll.sum() + self.n_parameters() * math.log(ll.shape[0]))

    def aic(self, demos) -> float:
        """Akaike information criterion (lower is better): ``-2 M score + 2 n_parameters``.

        Args:
            demos: as in :meth:`score_samples`.

        Returns:
            the AIC.
        """
        return float(-2.0 * self.score_samples(demos).sum() + 2 * self.n_parameters())
