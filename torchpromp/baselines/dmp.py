"""Interaction DMPs (Ben Amor et al. 2014), the baseline of Sect. 3.4 (eq. 21-22).

Each DoF of each demo (human and robot) is imitated by a DMP (:mod:`.dmp_system`): its
forcing weights ``w`` (N), goal ``g`` and start ``q0``. A Gaussian is fitted over the
joint parameter vectors of all DoFs, ``theta = [w_1, g_1, q0_1, ..., w_D, g_D, q0_D]``
(DoF-major blocks of ``N + 2``). Observing the human's positions gives, through finite
differences, the pseudo-observations ``r = q'' + alpha_y q' + alpha_y beta_y q =
s psi^T w + alpha_y beta_y g`` of the human DoFs (linear in ``theta``), and the robot's
parameters follow by Gaussian conditioning (eq. 5, the kernel of
:mod:`torchpromp.core.conditioning`, with one "basis row" ``[s psi^T, alpha_y beta_y, 0]``
per entry). The robot's trajectory is the rollout of its conditioned mean parameters.

Finite differences need at least three consecutive observations, are inaccurate across
the gaps of sparse observations, and amplify noise. By default the position noise is
propagated exactly to the pseudo-observations (their covariance is ``A diag(sigma^2) A^T``
for the linear difference operator ``A``), the most a DMP can be given;
``noise_model="diagonal"`` keeps only its diagonal (accelerations treated as independent
measurements). Experiment E6 compares both with the Interaction ProMP.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import torch

from ..core.basis import check_phase
from ..core.conditioning import condition_gaussians
from ..core.linalg import cholesky, symmetrize
from ..core.mixture import estimate_gaussian_parameters
from ..core.posterior_update import posterior_mean, update_factor
from ..core.regularization import moment_sums, variance_scale
from ..data.demonstrations import Demonstrations, resolve_dofs
from ..data.validation import as_float64
from .dmp_system import ALPHA_Z, DMPBasis, forcing_targets, pseudo_observations, rollout

__all__ = ["DMPPosterior", "InteractionDMP"]

logger = logging.getLogger(__name__)

#: more RK4 steps per rollout than this (``1 / max_step``) is logged as a warning: the
#: rollout is a Python loop over the steps
SLOW_ROLLOUT_STEPS = 100_000


@dataclass
class DMPPosterior:
    """Gaussian over the joint DMP parameters after conditioning (eq. 5).

    Attributes:
        mean: ``(d,)`` posterior mean of ``theta``, ``d = D*(N+2)``.
        covariance: ``(d, d)`` posterior covariance.
        log_likelihood: scalar (0-d tensor) log density of the pseudo-observations under
            the prior.
    """

    mean: torch.Tensor
    covariance: torch.Tensor
    log_likelihood: torch.Tensor


def _positive(name: str, value, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TypeError(f"InteractionDMP: {name} must be a number, got {type(value).__name__}")
    v = float(value)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"InteractionDMP: {name} must be {'>= 0' if allow_zero else '> 0'}, "
                         f"got {value}")
    return v


class InteractionDMP:
    """Interaction DMPs: a Gaussian over joint human-robot DMP parameters (Sect. 3.4).

    Args:
        n_basis: N forcing-term RBFs per DoF (eq. 21).
        alpha_y: spring-damper gains of eq. (22) (critically damped: beta_y = alpha_y / 4).
        beta_y: spring-damper gains of eq. (22).
        alpha_z: canonical-system decay (the phase falls to ``exp(-alpha_z)`` at the end).
        overlap: RBF overlap of the forcing basis.
        reg_covar: added to the covariance diagonal, as a fraction of each parameter's
            variance across the demos (the weight space is larger than the number of demos).
        ridge: Tikhonov regularizer of the per-demo forcing regression, relative to the
            mean of the Gram matrix diagonal.
        obs_noise: default position noise variance of conditioning, as a fraction of each
            observed DoF's variance over the training samples.
        forcing_noise: floor of the pseudo-observation noise, as a fraction of their
            variance over the training samples (model error of the finite differences).
        max_step: largest RK4 step of the rollout in normalized time.
        noise_model: how position noise reaches the pseudo-observations: ``"propagated"``
            (default) the exact covariance ``A diag(sigma^2) A^T`` of the finite
            differences; ``"diagonal"`` only its diagonal, i.e. the finite-difference
            accelerations treated as independent measurements (the usual assumption when
            conditioning a DMP on observed forcing values, which ignores the strong
            correlation of neighbouring differences).

    Fitted attributes (after :meth:`fit`): ``parameters_`` ``(M, D*(N+2))`` per-demo
    ``theta``; ``mean_``, ``covariance_`` the Gaussian; ``reg_`` its diagonal regularizer;
    ``obs_noise_`` ``(D,)`` absolute position noise variances; ``forcing_noise_`` ``(D,)``;
    ``observed_``, ``inferred_``, ``dof_names_``.
    """

    def __init__(self, n_basis: int = 15, alpha_y: float = 25.0, beta_y: float = 6.25,
                 alpha_z: float = ALPHA_Z, overlap: float = 0.8, reg_covar: float = 1e-4,
                 ridge: float = 1e-10, obs_noise: float = 1e-4, forcing_noise: float = 1e-6,
                 max_step: float = 0.005, noise_model: str = "propagated"):
        self.basis = DMPBasis(n_basis, _positive("alpha_z", alpha_z), overlap)
        self.n_basis = self.basis.n_basis
        self.alpha_y = _positive("alpha_y", alpha_y)
        self.beta_y = _positive("beta_y", beta_y)
        self.reg_covar = _positive("reg_covar", reg_covar, allow_zero=True)
        self.ridge = _positive("ridge", ridge, allow_zero=True)
        self.obs_noise = _positive("obs_noise", obs_noise, allow_zero=True)
        self.forcing_noise = _positive("forcing_noise", forcing_noise)
        self.max_step = _positive("max_step", max_step)
        if self.max_step > 1:
            raise ValueError(f"InteractionDMP: max_step must be <= 1, got {max_step}")
        if 1.0 / self.max_step > SLOW_ROLLOUT_STEPS:
            logger.warning("InteractionDMP: max_step=%g means %d RK4 steps per rollout (the "
                           "default 0.005: 200); a rollout then takes minutes", self.max_step,
                           math.ceil(1.0 / self.max_step))
        if noise_model not in ("propagated", "diagonal"):
            raise ValueError("InteractionDMP: noise_model must be 'propagated' or 'diagonal', "
                             f"got {noise_model!r}")
        self.noise_model = noise_model

    @property
    def block(self) -> int:
        """Parameters per DoF: N forcing weights, the goal and the start."""
        return self.n_basis + 2

    # ------------------------------------------------------------------ fitting
    def imitate(self, phase, trajectory) -> torch.Tensor:
        """DMP parameters of one demo, every DoF (eq. 21-22 imitation by ridge regression).

        Args:
            phase: ``(T,)`` normalized times in [0, 1], strictly increasing.
            trajectory: ``(T, D)`` positions (rest to rest is reproduced best: the DMP
                starts at rest and comes to rest at its goal).

        Returns:
            ``(D*(N+2),)`` ``theta = [w_1, g_1, q0_1, ..., w_D, g_D, q0_D]``.

        Raises:
            ValueError: mismatched shapes, T < 3, a phase outside [0, 1] or not strictly
                increasing, or a NaN/inf position.
        """
        u = as_float64(phase, "InteractionDMP.imitate: phase").reshape(-1)
        y = as_float64(trajectory, "InteractionDMP.imitate: trajectory")
        if y.ndim != 2 or y.shape[0] != u.shape[0] or u.shape[0] < 3:
            raise ValueError(f"InteractionDMP.imitate: need phase (T,) and trajectory (T, D) "
                             f"with T >= 3, got {tuple(u.shape)} and {tuple(y.shape)}")
        check_phase(u, "InteractionDMP.imitate: phase")
        if not bool(torch.isfinite(u).all()) or not bool((u[1:] > u[:-1]).all()):
            raise ValueError("InteractionDMP.imitate: phase must be finite and strictly "
                             "increasing (finite differences divide by its steps)")
        if not bool(torch.isfinite(y).all()):
            t, d = (~torch.isfinite(y)).nonzero()[0].tolist()
            raise ValueError(f"InteractionDMP.imitate: trajectory holds {float(y[t, d])} at "
                             f"time step {t}, DoF {d}; a DMP imitates complete demos")
        F = forcing_targets(u, y, self.alpha_y, self.beta_y)            # (T, D)
        X = self.basis(u)                                               # (T, N)
        gram = X.T @ X
        gram = gram + self.ridge * gram.diagonal().mean() * torch.eye(self.n_basis,
                                                                      dtype=torch.float64)
        W = torch.cholesky_solve(X.T @ F, cholesky(gram, "DMP forcing Gram matrix")).T
        return torch.cat([W, y[-1:].T, y[:1].T], dim=1).reshape(-1)     # (D, N+2) blocks

    def fit(self, demos, observed=None) -> InteractionDMP:
        """Imitate every demo and fit the Gaussian over the joint DMP parameters.

        Args:
            demos: :class:`Demonstrations` (or M arrays ``(T_i, D)``, then ``observed`` says
                which DoFs are observed).
            observed: overrides ``demos.observed`` (indices or names).

        Returns:
            self.
        """
        if not isinstance(demos, Demonstrations):
            demos = Demonstrations(demos, observed=observed)
        if len(demos) < 2:
            raise ValueError("InteractionDMP.fit: at least 2 demonstrations are needed")
        names = list(demos.dof_names)
        obs = (resolve_dofs(observed, names, "InteractionDMP: observed")
               if observed is not None else list(demos.observed))
        phases = demos.phases()
        thetas = []
        for i, (z, y) in enumerate(zip(phases, demos.trajectories)):
            try:
                thetas.append(self.imitate(z, y))
            except ValueError as err:
                msg = str(err).removeprefix("InteractionDMP.imitate: ")
                raise ValueError(f"InteractionDMP.fit: demo {i}: {msg}") from None
        X = torch.stack(thetas)
        shift = X.mean(0)
        var = variance_scale(moment_sums(X, shift), shift)
        reg = self.reg_covar * var
        ones = torch.ones(1, X.shape[0], dtype=torch.float64)
        _, mean, cov = estimate_gaussian_parameters(X[None], ones[..., None], ones, reg[None])
        samples = torch.cat(demos.trajectories)
        obs_noise = self.obs_noise * samples.var(0)
        pseudo = torch.cat([pseudo_observations(z, y, self.alpha_y, self.beta_y)[0]
                            for z, y in zip(phases, demos.trajectories)])
        forcing_noise = self.forcing_noise * pseudo.var(0).clamp_min(1e-12)
        if not all(bool(torch.isfinite(t).all()) for t in (cov, obs_noise, forcing_noise)):
            big = samples.abs().argmax()
            raise ValueError(
                f"InteractionDMP.fit: the fitted Gaussian or noise is not finite: the values "
                f"are too large (largest |value| {float(samples.flatten()[big]):.3g}, DoF "
                f"{names[int(big) % len(names)]!r}); give the demos in smaller units")
        # assigned only now: a fit that raises leaves the object as it was
        self.dof_names_, self.observed_ = names, obs
        self.inferred_ = [d for d in range(demos.n_dofs) if d not in obs]
        self.parameters_, self.reg_ = X, reg
        self.mean_, self.covariance_ = mean[0, 0], symmetrize(cov[0, 0])
        self.obs_noise_, self.forcing_noise_ = obs_noise, forcing_noise
        logger.info("InteractionDMP: %d demos, %d DoFs, %d parameters", len(demos),
                    demos.n_dofs, X.shape[1])
        return self

    def _check_fitted(self):
        if not hasattr(self, "mean_"):
            raise RuntimeError("InteractionDMP: call fit(demos) first")

    # ------------------------------------------------------------------ inference
    def condition(self, phase, values, dofs=None, noise=None) -> DMPPosterior:
        """Condition the joint parameters on observed positions of some DoFs (eq. 5).

        Args:
            phase: ``(n,)`` strictly increasing phases in [0, 1] of n >= 3 *consecutive*
                observations (finite differences form their velocities and accelerations).
            values: ``(n, P)`` observed positions of the P DoFs ``dofs`` (no NaN).
            dofs: the P DoFs (indices or names); default the observed DoFs.
            noise: position noise variance, scalar or ``(P,)``; default ``obs_noise_``.
                It is propagated through the finite differences to the pseudo-observations.

        Returns:
            :class:`DMPPosterior`.
        """
        self._check_fitted()
        cols = (list(self.observed_) if dofs is None
                else resolve_dofs(dofs, self.dof_names_, "InteractionDMP: dofs"))
        if not cols:
            raise ValueError("InteractionDMP: dofs is empty: condition on at least one DoF")
        u = as_float64(phase, "InteractionDMP: phase").reshape(-1)
        v = as_float64(values, "InteractionDMP: values")
        if v.ndim == 1 and len(cols) == 1:
            v = v[:, None]
        if v.ndim != 2 or v.shape != (u.shape[0], len(cols)):
            raise ValueError(f"InteractionDMP: values must be (n, {len(cols)}) for phase "
                             f"({u.shape[0]},), got {tuple(v.shape)}")
        n, P = v.shape
        if n < 3:
            raise ValueError(
                f"InteractionDMP: got {n} observation(s); conditioning a DMP needs at least 3 "
                "consecutive observations, because its forcing term is observed through the "
                "accelerations, which are second finite differences of the positions "
                "(Sect. 3.4). Interaction ProMPs condition on positions directly.")
        check_phase(u, "InteractionDMP: phase")
        if not bool(torch.isfinite(u).all()) or not bool((u[1:] > u[:-1]).all()):
            raise ValueError("InteractionDMP: phase must be finite and strictly increasing "
                             "(finite differences need consecutive, ordered observations)")
        if not bool(torch.isfinite(v).all()):
            raise ValueError("InteractionDMP: values contain NaN/inf; finite differences "
                             "cannot skip a missing observation")
        sig = self._noise(noise, cols)
        r, A = pseudo_observations(u, v, self.alpha_y, self.beta_y)     # (n, P), (n, n)
        AA = A @ A.T
        if self.noise_model == "diagonal":
            AA = torch.diag(AA.diagonal())
        R = torch.kron(AA, torch.diag(sig)) + torch.diag(
            self.forcing_noise_[cols].repeat(n))                        # time-major entries
        feat = self.basis(u)                                            # (n, N)
        ab = torch.full((n, 1), self.alpha_y * self.beta_y, dtype=torch.float64)
        rows = torch.cat([feat, ab, torch.zeros_like(ab)], 1)           # [s psi, a b, 0]
        phi = rows.repeat_interleave(P, dim=0)                          # (n*P, N+2)
        dof_idx = torch.tensor(cols, dtype=torch.long).repeat(n)
        D, B = len(self.dof_names_), self.block
        mean, cov = self.mean_[None], self.covariance_[None]
        c = condition_gaussians(mean, cov, phi, dof_idx, r.reshape(-1),
                                torch.ones(n * P, dtype=torch.bool), R, D, B)
        every = torch.arange(D)
        mu = posterior_mean(mean, cov, c, every, D, B)[0]
        V = update_factor(cov, c, every, D, B)[0]
        return DMPPosterior(mu, symmetrize(self.covariance_ - V.T @ V), c.log_likelihood[0])

    def _noise(self, noise, cols) -> torch.Tensor:
        if noise is None:
            return self.obs_noise_[cols]
        nz = as_float64(noise, "InteractionDMP: noise")
        if nz.ndim == 0:
            nz = nz.expand(len(cols))
        if nz.shape != (len(cols),):
            raise ValueError(f"InteractionDMP: noise must be a non-negative scalar or "
                             f"({len(cols)},) per DoF, got shape {tuple(nz.shape)}")
        if not bool(torch.isfinite(nz).all()) or bool((nz < 0).any()):
            raise ValueError(f"InteractionDMP: noise variances must be finite and >= 0, got "
                             f"{nz.tolist()}")
        return nz.clone()

    def rollout(self, parameters, phase_out, dofs=None) -> torch.Tensor:
        """Integrate the DMPs of given parameters (eq. 22) from rest at their starts.

        Args:
            parameters: ``(..., D*(N+2))`` joint parameter vectors (e.g. ``parameters_[i]``
                or a posterior mean).
            phase_out: ``(T,)`` output phases in [0, 1].
            dofs: the Q DoFs to roll out; default all.

        Returns:
            ``(..., T, Q)`` positions.
        """
        self._check_fitted()
        cols = (list(range(len(self.dof_names_))) if dofs is None
                else resolve_dofs(dofs, self.dof_names_, "InteractionDMP: dofs"))
        zo = as_float64(phase_out, "InteractionDMP: phase_out").reshape(-1)
        if bool(torch.isnan(zo).any()):
            raise ValueError(f"InteractionDMP: phase_out contains NaN at index "
                             f"{int(torch.isnan(zo).nonzero()[0])}")
        check_phase(zo, "InteractionDMP: phase_out")
        theta = as_float64(parameters, "InteractionDMP: parameters")
        size = len(self.dof_names_) * self.block
        if theta.ndim == 0 or theta.shape[-1] != size:
            raise ValueError(f"InteractionDMP: parameters must be (..., {size}) = (..., D*(N+2)) "
                             f"with D={len(self.dof_names_)}, N={self.n_basis}, got shape "
                             f"{tuple(theta.shape)}")
        if not bool(torch.isfinite(theta).all()):
            raise ValueError("InteractionDMP: parameters contain NaN/inf")
        blocks = theta.reshape(*theta.shape[:-1], len(self.dof_names_), self.block)[..., cols, :]
        N = self.n_basis
        return rollout(self.basis, blocks[..., :N], blocks[..., N + 1], blocks[..., N],
                       zo, self.alpha_y, self.beta_y, self.max_step)

    def predict(self, phase, values, phase_out, dofs=None, noise=None) -> torch.Tensor:
        """Robot trajectory from observed human positions: condition, then roll out.

        Args:
            phase: ``(n,)`` phases of n >= 3 consecutive observations (see :meth:`condition`).
            values: ``(n, P)`` observed positions of ``dofs``.
            phase_out: ``(T,)`` output phases in [0, 1].
            dofs: the P observed DoFs; default the observed DoFs.
            noise: position noise variance, scalar or ``(P,)``; default ``obs_noise_``
                (see :meth:`condition`).

        Returns:
            ``(T, Q)`` the inferred DoFs (all DoFs if every DoF is observed) rolled out from
            the conditioned mean parameters.
        """
        post = self.condition(phase, values, dofs, noise)
        out = self.inferred_ if self.inferred_ else None
        return self.rollout(post.mean, phase_out, out)
