"""The mixture conditioned on observations (Sect. 3.3.2): :class:`Posterior`.

Built from a :class:`~torchpromp.model.layout.Layout` and the conditioning kernel of
:mod:`torchpromp.core.conditioning`; weight means and covariances are formed lazily and
trajectories only touch the covariance blocks of the DoFs they return.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from ..core.compression import predicted_var_bound
from ..core.conditioning import (
    Conditioned,
    condition_gaussians,
    condition_observed,
    condition_observed_rows,
    mixture_probs,
)
from ..core.linalg import symmetrize
from ..core.memory import check_fits
from ..core.observation_rows import (
    observed_blocks,
)
from ..core.observations import entry_dofs
from ..core.posterior_update import (
    component_mean_rows,
    posterior_mean,
    posterior_mean_rows,
    update_factor,
)
from ..core.shapes import broadcast_shapes
from ..core.threads import sized_threads
from ..core.trajectory import (
    basis_product,
    moment_match,
    select_component,
    trajectory_var,
)
from .layout import Layout
from .prior_blocks import PriorBlocks

#: largest intermediate of a trajectory-variance chunk, in bytes (the ``(b, K, m, T, Q)``
#: products of :func:`posterior_trajectory_var`; queries are processed b at a time)
VAR_CHUNK_BYTES = 64 * 2**20


class TrajectoryDistribution:
    """Gaussian marginals of a trajectory distribution (eq. 10, 19) at given phases.

    ``var`` is what the caller asked for: the variance of the trajectory *function*
    ``psi(z)^T w`` (weight uncertainty only, ``predictive=False``), or that plus the
    variance a new recording shows about it (``predictive=True``, the default of
    :meth:`Posterior.trajectory` for positions).

    Attributes:
        phase: ``(T,)`` (or ``(..., T)``) phases.
        mean: ``(..., T, Q)`` means of the Q DoFs.
        var: ``(..., T, Q)`` marginal variances (computed on first access).
        std: ``(..., T, Q)`` marginal standard deviations.
        dof_names: the Q DoF names.

    Args:
        phase: ``(T,)`` (or ``(..., T)``) phases of the marginals.
        mean: ``(..., T, Q)`` means of the Q DoFs.
        var: ``(..., T, Q)`` marginal variances, or a callable without arguments that
            returns them (evaluated, and clamped at 0, on the first access of ``var``).
        dof_names: the Q DoF names.
    """

    def __init__(self, phase, mean, var, dof_names):
        self.phase = phase
        self.mean = mean
        self._var = var
        self.dof_names = list(dof_names)

    @property
    def var(self) -> torch.Tensor:
        """``(..., T, Q)`` marginal variances; a lazy variance is computed (and clamped at
        0) on the first access and kept."""
        if callable(self._var):
            self._var = self._var().clamp_min(0)
        return self._var

    @property
    def std(self) -> torch.Tensor:
        """``(..., T, Q)`` marginal standard deviations, ``var.sqrt()`` (recomputed on
        every access)."""
        return self.var.sqrt()

    def __repr__(self) -> str:
        return f"TrajectoryDistribution(mean={tuple(self.mean.shape)}, dofs={self.dof_names})"


def condition_mixture(layout: Layout, log_weights, mean, cov, ll_prev, phase, values,
                      dofs=None, noise=None, velocities=None, velocity_noise=None,
                      duration=None, blocks: PriorBlocks | None = None) -> Posterior:
    """Condition the K components ``N(mean_k, cov_k)`` on observations (eq. 5, 9, 16-18).

    Args:
        layout: the model's :class:`Layout`.
        log_weights: ``(K,)`` log prior component probabilities.
        mean: ``(..., K, D*N)`` prior weight means.
        cov: ``(..., K, D*N, D*N)`` prior weight covariances.
        ll_prev: ``(..., K)`` log-likelihood of earlier observations, or None (none, 0).
        phase: ``(..., n)``.
        values: ``(..., n, P)``, NaN = missing.
        dofs: the P observed DoFs (default the layout's observed ones).
        noise: observation noise variance: None (the model's ``obs_noise_``), a scalar, ``(P,)``
            per DoF, ``(P, P)`` per time step or ``(n*P, n*P)`` (time-major) for the whole
            sequence (as in :meth:`~torchpromp.InteractionProMP.condition`).
        velocities: optional ``(..., n, P)``.
        velocity_noise: as ``noise``.
        duration: seconds per unit phase for velocities.
        blocks: the cached :class:`PriorBlocks` of ``(mean, cov)`` (a ``(K, D*N)`` prior
            shared by all queries), or None.

    Returns:
        :class:`Posterior`.
    """
    bound = predicted_var_bound(layout.basis, cov, layout.resolve(dofs, layout.observed))
    _, obs = layout.observations(phase, values, dofs, noise, velocities, velocity_noise,
                                 duration, compress=bound)
    if blocks is not None and blocks.matches(mean, cov):
        o, _ = observed_blocks(obs.dof_idx)
        if obs.rows is not None:                 # many queries, few distinct phases
            cond = condition_observed_rows(blocks.mean_rows(o), blocks.cov_rows(o, o),
                                           obs.phi, obs.rows, obs.row_idx, obs.dof_idx, obs.y,
                                           obs.mask, obs.noise, layout.n_basis)
        else:
            cond = condition_observed(blocks.mean_rows(o), blocks.cov_rows(o, o), obs.phi,
                                      obs.dof_idx, obs.y, obs.mask, obs.noise,
                                      layout.n_basis)
    else:
        blocks = None
        cond = condition_gaussians(mean, cov, obs.phi, obs.dof_idx, obs.y, obs.mask,
                                   obs.noise, layout.n_dofs, layout.n_basis)
    ll = cond.log_likelihood
    if obs.log_constant is not None:                   # a compressed sequence (eq. 18)
        ll = ll + obs.log_constant.unsqueeze(-1)
    ll = ll if ll_prev is None else ll_prev + ll
    return Posterior(layout, log_weights, mean, cov, cond, ll, blocks)


def posterior_trajectory_var(cov, cond: Conditioned, phi_out, dofs, D: int, N: int,
                             max_bytes: int = VAR_CHUNK_BYTES) -> torch.Tensor:
    """Posterior marginal variances of ``psi(z)^T w_q`` (eq. 19) in chunks of queries.

    ``trajectory_var(cov, update_factor(cov, cond, dofs), phi_out, ...)`` for all queries at
    once would hold ``(..., K, m, T, Q)`` products (gigabytes for 10^4 queries); this does
    the same computation ``b`` queries at a time so that no intermediate exceeds
    ``max_bytes``. The result is the same.

    Args:
        cov: ``(K, d, d)`` prior covariances shared by all queries, or ``(..., K, d, d)``.
        cond: the :class:`~torchpromp.core.conditioning.Conditioned` factors, batch ``...``.
        phi_out: ``(T, N)`` shared output basis, or ``(..., T, N)`` one per query.
        dofs: ``(Q,)`` long output DoFs.
        D: the number of DoFs.
        N: basis functions per DoF.
        max_bytes: bound on the largest intermediate of a chunk.

    Returns:
        ``(..., K, T, Q)``.
    """
    K, m = cond.chol.shape[-3], cond.chol.shape[-1]
    T, Q = phi_out.shape[-2], int(dofs.shape[0])
    batch = broadcast_shapes(cond.chol.shape[:-3], cond.phi.shape[:-2],
                                   cov.shape[:-3], phi_out.shape[:-2])
    B = math.prod(batch)
    per_query = K * m * max(T * Q, 2 * Q * N) * cov.element_size()
    step = max(1, int(max_bytes) // max(per_query, 1))
    if B <= step:
        return trajectory_var(cov, update_factor(cov, cond, dofs, D, N), phi_out, dofs, D, N)

    def flat(x, tail: int):                       # (..., tail dims) -> (B, tail dims)
        return x.expand(*batch, *x.shape[x.ndim - tail:]).reshape(B, *x.shape[x.ndim - tail:])

    shared_cov, shared_phi = cov.ndim == 3, phi_out.ndim == 2
    chol, phi = flat(cond.chol, 3), flat(cond.phi, 2)
    covs = cov if shared_cov else flat(cov, 3)
    phis = phi_out if shared_phi else flat(phi_out, 2)
    out = torch.empty(B, K, T, Q, dtype=cov.dtype, device=cov.device)
    for s in range(0, B, step):
        e = min(s + step, B)
        sub = dataclasses.replace(cond, phi=phi[s:e], chol=chol[s:e], z=None,
                                  log_likelihood=None)
        c = covs if shared_cov else covs[s:e]
        p = phis if shared_phi else phis[s:e]
        out[s:e] = trajectory_var(c, update_factor(c, sub, dofs, D, N), p, dofs, D, N)
    return out.reshape(*batch, K, T, Q)


class Posterior:
    """The mixture conditioned on observations y* (Sect. 3.3.2).

    Created by :meth:`InteractionProMP.condition`; batch shape ``...`` is that of the query.

    Args:
        layout: the model's :class:`Layout`.
        log_weights: ``(K,)`` log prior component probabilities.
        prior_mean: ``(..., K, D*N)``.
        prior_cov: ``(..., K, D*N, D*N)``.
        cond: the :class:`~torchpromp.core.conditioning.Conditioned` factors.
        log_likelihood: ``(..., K)`` accumulated ``log p(y* | k)``.
        blocks: the :class:`PriorBlocks` of ``(prior_mean, prior_cov)``, or None.

    Attributes:
        log_likelihood: ``(..., K)`` ``log p(y* | k)``, the joint density of the whole
            observed sequence (eq. 17-18), accumulated over recursive updates.
        probs: ``(..., K)`` ``p(k | y*)`` (eq. 16), the mixture weights as prior.
        component: ``(...,)`` ``C = argmax_k p(k | y*)`` (eq. 20).
        means: ``(..., K, D*N)`` posterior weight means (eq. 5).
        covariances: ``(..., K, D*N, D*N)`` posterior weight covariances (eq. 5).
    """

    def __init__(self, layout: Layout, log_weights, prior_mean, prior_cov, cond: Conditioned,
                 log_likelihood, blocks: PriorBlocks | None = None):
        self.layout = layout
        self._blocks = blocks
        self._log_weights = log_weights
        self._prior_mean = prior_mean
        self._prior_cov = prior_cov
        self._cond = cond
        self._means = None
        self.log_likelihood = log_likelihood
        self._probs = None
        self._component = None

    @property
    def probs(self) -> torch.Tensor:
        """``(..., K)`` ``p(k | y*)`` (eq. 16), formed on first access (or as set)."""
        if self._probs is None:
            self._probs = mixture_probs(self._log_weights, self.log_likelihood)
        return self._probs

    @probs.setter
    def probs(self, value: torch.Tensor) -> None:
        self._probs = value

    @property
    def component(self) -> torch.Tensor:
        """``(...,)`` ``C = argmax_k p(k | y*)`` (eq. 20), formed on first access (or as set)."""
        if self._component is None:
            self._component = self.probs.argmax(-1)
        return self._component

    @component.setter
    def component(self, value: torch.Tensor) -> None:
        self._component = value

    @property
    def batch_shape(self) -> torch.Size:
        """The leading query dimensions ``...``."""
        return self.log_likelihood.shape[:-1]

    @property
    def prior_covariances(self) -> torch.Tensor:
        """``(..., K, D*N, D*N)`` the prior weight covariances ``Sigma`` this posterior was
        conditioned from (eq. 5; the model's ``covariances_`` for a first conditioning, the
        previous posterior's for a recursive one)."""
        return self._prior_cov

    @property
    def conditioned(self) -> Conditioned:
        """The :class:`~torchpromp.core.conditioning.Conditioned` factors of the
        observations: the basis rows of ``H``, the Cholesky factor ``L`` of ``S = H Sigma
        H^T + Sigma_y`` and the whitened innovation ``L^{-1} (y* - H mu)`` per component
        (eq. 5, 18)."""
        return self._cond

    @property
    def prior_blocks(self) -> PriorBlocks | None:
        """The model's cached per-DoF blocks of the prior (:class:`PriorBlocks`) that this
        posterior reads its trajectories from, or None where it uses the prior's dense
        tensors (a recursive update, a prior that requires grad, a prior not the model's)."""
        return self._blocks

    def __repr__(self) -> str:
        lay = self.layout
        return (f"Posterior(batch_shape={tuple(self.batch_shape)}, "
                f"K={self.probs.shape[-1]}, D={lay.n_dofs}, N={lay.n_basis}, "
                f"observed entries={int(self._cond.phi.shape[-2])})")

    def _all(self):
        return torch.arange(self.layout.n_dofs, device=self._prior_mean.device)

    @property
    def means(self) -> torch.Tensor:
        """``(..., K, D*N)`` posterior weight means ``mu + K (y* - H mu)`` (eq. 5)."""
        if self._means is None:
            lay = self.layout
            self._means = posterior_mean(self._prior_mean, self._prior_cov, self._cond,
                                         self._all(), lay.n_dofs, lay.n_basis)
        return self._means

    @property
    def covariances(self) -> torch.Tensor:
        """``(..., K, D*N, D*N)`` posterior weight covariances ``Sigma - K H Sigma`` (eq. 5),
        materialized on demand (``Sigma - V^T V``, symmetrized)."""
        lay = self.layout
        d = self._prior_cov.shape[-1]
        # the product V^T V, the difference and its symmetrized copy: 3 of them at once
        check_fits((*self.log_likelihood.shape, d, d), self._prior_cov.element_size(),
                   "Posterior.covariances", "read trajectory().std, which never forms them, "
                   "or condition fewer queries at a time", copies=3)
        V = update_factor(self._prior_cov, self._cond, None, lay.n_dofs, lay.n_basis)
        return symmetrize(self._prior_cov - V.transpose(-1, -2) @ V)

    @sized_threads(lambda self, *a, **kw: self.log_likelihood.numel()
                   * self._prior_mean.shape[-1] * self.layout.n_basis)
    def trajectory(self, phase_out, dofs=None, mode: str = "map", derivative: bool = False,
                   predictive: bool | None = None) -> TrajectoryDistribution:
        """Posterior trajectory distribution (eq. 19) at phases ``phase_out``.

        Args:
            phase_out: ``(T,)`` phases in [0, 1], or ``(..., T)`` one row per query (the
                query batch shape ``...``, or leading dims that broadcast to it, e.g.
                ``(1, T)``; pad ragged rows with any valid phase).
            dofs: indices or names of the DoFs to return; default all D.
            mode: ``"map"``: the posterior of the most probable component C (eq. 19-20, the
                paper); ``"mixture"``: the moment-matched mixture of all K conditioned
                components weighted by ``p(k | y*)``.
            derivative: return velocities ``dq/dt = psi'(z)^T w / duration`` instead.
            predictive: ``True``: add to the variance the variance of the demos about
                their own fitted trajectories (``residual_var_``): the distribution of a
                *new recording* of the DoFs, whose nominal bands cover held-out recordings
                (README, "Prediction quality"). ``False``: the variance of the mean
                trajectory function ``psi(z)^T w`` only (eq. 19, weight uncertainty).
                ``None`` (default): ``True`` for positions of a model that knows
                ``residual_var_`` (every model fitted by this version), ``False`` for
                velocities (``derivative=True``) and for models loaded from version-1
                files, which lack it.

        Returns:
            :class:`TrajectoryDistribution` with mean and std ``(..., T, Q)``; the std is
            computed on first access.
        """
        lay = self.layout
        if mode not in ("map", "mixture"):
            raise ValueError(f"mode must be 'map' or 'mixture', got {mode!r}")
        dof_list, phi_out, phase_out = lay.output_basis(phase_out, dofs, derivative)
        if phi_out.ndim > 2 and phi_out.shape[:-2] != self.batch_shape:
            lead, batch = phi_out.shape[:-2], self.batch_shape
            if len(lead) > len(batch) or any(a not in (1, b) for a, b in
                                             zip(lead[::-1], batch[::-1])):
                raise ValueError(f"phase_out: leading dims {tuple(lead)} must equal (or "
                                 f"broadcast to) the query batch shape {tuple(batch)}")
            phi_out = phi_out.expand(*batch, *phi_out.shape[-2:])
            phase_out = phase_out.expand(*batch, phase_out.shape[-1])
        idx = entry_dofs(dof_list, 1, phi_out.device)
        D, N, Q = lay.n_dofs, lay.n_basis, len(dof_list)
        names = [lay.dof_names[d] for d in dof_list]
        cov, c = self._prior_cov, self._cond
        if predictive:                        # checked now (the variance is formed lazily)
            lay.recording_var(idx, predictive, derivative)

        def traj(w):                                          # (..., [K,] Q*N) -> (..., [K,] T, Q)
            return basis_product(phi_out, w.reshape(*w.shape[:-1], Q, N))

        def var_all():                                                    # (..., K, T, Q)
            var = posterior_trajectory_var(cov, c, phi_out, idx, D, N)
            if lay.conditional_scale != 1.0:
                var = lay.conditional_var(trajectory_var(cov, None, phi_out, idx, D, N), var)
            return var + lay.recording_var(idx, predictive, derivative)

        if mode == "map":
            C = self.component
            if self._blocks is not None:              # cached gathers, component C only
                wc = component_mean_rows(self._blocks.mean_rows(idx),
                                         self._blocks.cov_rows(idx, c.blocks), c, C)
            else:
                wc = select_component(C, posterior_mean(self._prior_mean, cov, c, idx, D, N))
            return TrajectoryDistribution(phase_out, traj(wc),
                                          lambda: select_component(C, var_all()), names)
        if self._blocks is not None:                                     # cached gathers
            wq = posterior_mean_rows(self._blocks.mean_rows(idx),
                                     self._blocks.cov_rows(idx, c.blocks), c)
        else:
            wq = posterior_mean(self._prior_mean, cov, c, idx, D, N)      # (..., K, Q*N)
        probs = self.probs                                  # the mean is linear in the weights
        mean = traj((probs.unsqueeze(-1) * wq).sum(-2))
        return TrajectoryDistribution(
            phase_out, mean, lambda: moment_match(probs, traj(wq), var_all())[1], names)

    def condition(self, phase, values, dofs=None, noise=None, **kw) -> Posterior:
        """Condition again (recursive form of eq. 5): this posterior becomes the prior.

        The arguments are those of :meth:`InteractionProMP.condition` (see there for
        details) without phase estimation; log-likelihoods add up, so ``probs`` is
        ``p(k | y*_1, y*_2)``.

        Args:
            phase: ``(..., n)`` phases of the new observations.
            values: ``(..., n, P)`` observed positions, NaN = missing; leading dims must
                broadcast with this posterior's query batch shape.
            dofs: indices or names of the P observed DoFs; default the model's
                ``observed``.
            noise: observation noise variance: None (the model's ``obs_noise_``), a
                scalar, ``(P,)`` per DoF, ``(P, P)`` per time step or ``(n*P, n*P)``
                (time-major) for the whole sequence.
            **kw: ``velocities`` ``(..., n, P)``, ``velocity_noise`` (forms as ``noise``)
                and ``duration`` (seconds per unit phase), as in
                :meth:`InteractionProMP.condition`.

        Returns:
            :class:`Posterior` conditioned on all observations so far.
        """
        lead = tuple(tuple(getattr(x, "shape", None) or np.shape(x))[:-k]
                     for x, k in ((phase, 1), (values, 2)))
        try:
            broadcast_shapes(self.batch_shape, *lead)
        except RuntimeError:
            raise ValueError(f"condition: phase / values with leading dims {lead[0]} / "
                             f"{lead[1]} do not broadcast with this posterior's query batch "
                             f"shape {tuple(self.batch_shape)}") from None
        return condition_mixture(self.layout, self._log_weights, self.means, self.covariances,
                                 self.log_likelihood, phase, values, dofs, noise, **kw)
