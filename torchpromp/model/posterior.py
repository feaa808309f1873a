"""Conditioning of Gaussian weight distributions on partial observations, and trajectories.

The observation matrix ``H`` of eq. (9) is never built densely: an observation entry ``j``
(a phase, a DoF ``d_j`` and a kind, position or velocity) is a basis row ``phi_j`` (N,)
acting on the N weights of DoF ``d_j`` (the DoF-major layout of eq. 8), so every product
with ``H`` is a gather over DoF blocks followed by an einsum over the N basis functions.

All functions accept leading batch dimensions ``...`` (independent queries) and a component
dimension ``K``; weight vectors have length ``d = D * N``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..core.linalg import LOG_2PI, cholesky, symmetrize


# --------------------------------------------------------------------------- H products
def h_times(phi: torch.Tensor, cov: torch.Tensor, dof_idx, D: int, N: int,
            cols=None) -> torch.Tensor:
    """``H Sigma[:, cols]``: phi ``(..., m, N)``, cov ``(..., K, d, d)`` -> ``(..., K, m, C*N)``.

    ``cols`` (``(C,)`` DoF indices, default all D) restricts the columns to those DoFs'
    blocks. Only the DoF rows of the m entries are gathered; H itself is never built.
    """
    c = cov.reshape(*cov.shape[:-2], D, N, D, N).index_select(-4, dof_idx)  # (..., K, m, N, D, N)
    if cols is not None:
        c = c.index_select(-2, cols)
    rows = c.flatten(-2)                                                 # (..., K, m, N, C*N)
    if rows.ndim != 4:
        return torch.einsum("...mn,...kmnf->...kmf", phi, rows)
    # a prior shared by all queries: one batched matmul per entry, (m, B, N) @ (m, N, K*CN)
    K, m, _, f = rows.shape
    batch = phi.shape[:-2]
    ph = phi.reshape(-1, m, N).transpose(0, 1)
    out = torch.bmm(ph, rows.permute(1, 2, 0, 3).reshape(m, N, K * f))
    return out.reshape(m, -1, K, f).permute(1, 2, 0, 3).reshape(*batch, K, m, f)


def h_vec(phi: torch.Tensor, vec: torch.Tensor, dof_idx, D: int, N: int) -> torch.Tensor:
    """``H v``: phi ``(..., m, N)``, vec ``(..., K, d)`` -> ``(..., K, m)``."""
    v = vec.reshape(*vec.shape[:-1], D, N).index_select(-2, dof_idx)   # (..., K, m, N)
    return torch.einsum("...mn,...kmn->...km", phi, v)


def h_rows(phi: torch.Tensor, pos: torch.Tensor, n_blocks: int) -> torch.Tensor:
    """The m rows of ``H`` restricted to ``n_blocks`` DoF blocks: ``(..., m, n_blocks*N)``;
    entry j holds ``phi_j`` in block ``pos[j]`` (only observed entries, never all steps)."""
    onehot = torch.nn.functional.one_hot(pos, n_blocks).to(phi.dtype)          # (m, C)
    return (phi.unsqueeze(-2) * onehot.unsqueeze(-1)).flatten(-2)


def observed_blocks(dof_idx: torch.Tensor):
    """The distinct DoFs ``O`` of the entries and each entry's position in ``O``."""
    blocks, pos = torch.unique(dof_idx, sorted=True, return_inverse=True)
    return blocks, pos


# --------------------------------------------------------------------------- conditioning
@dataclass
class Conditioned:
    """Result of :func:`condition_gaussians`: the factors of eq. (5) and eq. (18).

    With ``S = H Sigma H^T + Sigma_y = L L^T`` and ``alpha = S^{-1} (y* - H mu)``:
    posterior mean ``mu + Sigma H^T alpha``, covariance ``Sigma - (L^{-1} H Sigma)^T
    (L^{-1} H Sigma)``. Both are formed lazily, and only for the DoFs a caller asks for.
    """

    phi: torch.Tensor             # (..., m, N) basis rows (zero where missing)
    dof_idx: torch.Tensor         # (m,) DoF of each entry
    blocks: torch.Tensor          # (C,) the distinct observed DoFs
    pos: torch.Tensor             # (m,) position of each entry's DoF in blocks
    chol: torch.Tensor            # (..., K, m, m) L
    alpha: torch.Tensor           # (..., K, m) S^{-1} r
    log_likelihood: torch.Tensor  # (..., K) log p(y* | k), eq. (18)


def condition_gaussians(mean, cov, phi, dof_idx, y, mask, noise, D: int, N: int) -> Conditioned:
    """Condition K Gaussians over weights on observations ``y* = H w + eps`` (eq. 5, 9, 18).

    Args:
        mean: ``(..., K, d)`` prior means; cov ``(..., K, d, d)`` prior covariances.
        phi: ``(..., m, N)`` basis row of each observation entry (``psi(z)`` for a
            position, ``psi'(z) / duration`` for a velocity).
        dof_idx: ``(m,)`` long, the DoF of each entry.
        y: ``(..., m)`` observed values (anything where ``mask`` is False).
        mask: ``(..., m)`` bool, True where an entry is observed.
        noise: ``(..., m, m)`` observation noise covariance ``Sigma_y*``.

    Missing entries get a zero row in ``H``, a zero residual and unit noise decoupled from
    the rest, which leaves the posterior and the log-likelihood exactly as if the entry were
    absent (its constant ``-log(2 pi)/2`` is removed). Only the covariance blocks between
    observed DoFs are touched here.

    Returns:
        :class:`Conditioned`; ``log_likelihood`` is the joint Gaussian density of the whole
        sequence, ``N(y*; H mu_k, H Sigma_k H^T + Sigma_y*)`` (eq. 18).
    """
    maskf = mask.to(mean.dtype)
    phi = phi * maskf[..., None]
    blocks, pos = observed_blocks(dof_idx)
    A_o = h_times(phi, cov, dof_idx, D, N, blocks)                      # (..., K, m, C*N)
    S = torch.einsum("...kif,...jf->...kij", A_o, h_rows(phi, pos, blocks.shape[0]))
    R = noise * (maskf[..., :, None] * maskf[..., None, :]) + torch.diag_embed(1.0 - maskf)
    S = symmetrize(S + R.unsqueeze(-3))
    r = torch.where(mask.unsqueeze(-2), y.unsqueeze(-2) - h_vec(phi, mean, dof_idx, D, N),
                    torch.zeros((), dtype=mean.dtype, device=mean.device))
    L = cholesky(S, what="innovation covariance H Sigma H^T + Sigma_y")
    z = torch.linalg.solve_triangular(L, r.unsqueeze(-1), upper=False)  # (..., K, m, 1)
    alpha = torch.linalg.solve_triangular(L.transpose(-1, -2), z, upper=True).squeeze(-1)
    n_obs = maskf.sum(-1, keepdim=True)
    logdet = 2.0 * torch.log(L.diagonal(dim1=-2, dim2=-1)).sum(-1)
    ll = -0.5 * (z.squeeze(-1).pow(2).sum(-1) + logdet + n_obs * LOG_2PI)
    return Conditioned(phi, dof_idx, blocks, pos, L, alpha, ll)


def mixture_probs(log_weights: torch.Tensor, log_likelihood: torch.Tensor) -> torch.Tensor:
    """``p(k | y*)`` (eq. 16) by log-sum-exp: ``(K,)`` and ``(..., K)`` -> ``(..., K)``."""
    a = log_likelihood + log_weights
    return torch.exp(a - torch.logsumexp(a, -1, keepdim=True))


def _gain_vector(c: Conditioned, n_blocks: int) -> torch.Tensor:
    """``H^T alpha`` restricted to the observed blocks: ``(..., K, C*N)``."""
    h = h_rows(c.phi, c.pos, n_blocks)                                   # (..., m, C*N)
    return torch.einsum("...km,...mf->...kf", c.alpha, h)


def _cov_block(cov, rows, cols, D: int, N: int) -> torch.Tensor:
    """``Sigma[rows blocks, cols blocks]``: ``(..., K, R*N, C*N)``."""
    c = cov.reshape(*cov.shape[:-2], D, N, D, N).index_select(-4, rows).index_select(-2, cols)
    return c.reshape(*cov.shape[:-2], rows.shape[0] * N, cols.shape[0] * N)


def posterior_mean(mean, cov, c: Conditioned, rows, D: int, N: int) -> torch.Tensor:
    """Posterior mean (eq. 5) of the weights of DoFs ``rows``: ``(..., K, R*N)``."""
    u = _gain_vector(c, c.blocks.shape[0])
    gain = torch.einsum("...kfg,...kg->...kf", _cov_block(cov, rows, c.blocks, D, N), u)
    mq = mean.reshape(*mean.shape[:-1], D, N).index_select(-2, rows).flatten(-2)
    return mq + gain


def update_factor(cov, c: Conditioned, cols, D: int, N: int) -> torch.Tensor:
    """``V = L^{-1} H Sigma[:, cols]`` so that ``Sigma+ = Sigma - V^T V``: ``(..., K, m, C*N)``."""
    A = h_times(c.phi, cov, c.dof_idx, D, N, cols)
    return torch.linalg.solve_triangular(c.chol, A, upper=False)


# --------------------------------------------------------------------------- trajectories
class TrajectoryDistribution:
    """Gaussian marginals of a trajectory distribution (eq. 10, 19) at given phases.

    Attributes:
        phase: ``(T,)`` phases.
        mean: ``(..., T, Q)`` means of the Q DoFs.
        var: ``(..., T, Q)`` marginal variances (computed on first access).
        std: ``(..., T, Q)`` marginal standard deviations.
        dof_names: the Q DoF names.
    """

    def __init__(self, phase, mean, var, dof_names):
        self.phase = phase
        self.mean = mean
        self._var = var
        self.dof_names = list(dof_names)

    @property
    def var(self) -> torch.Tensor:
        if callable(self._var):
            self._var = self._var().clamp_min(0)
        return self._var

    @property
    def std(self) -> torch.Tensor:
        return self.var.sqrt()

    def __repr__(self) -> str:
        return f"TrajectoryDistribution(mean={tuple(self.mean.shape)}, dofs={self.dof_names})"


def trajectory_mean(mean, phi_out, dofs, D: int, N: int) -> torch.Tensor:
    """``psi(z)^T w_q`` means: mean ``(..., d)``, phi_out ``(T, N)``, dofs ``(Q,)`` -> ``(..., T, Q)``."""
    mq = mean.reshape(*mean.shape[:-1], D, N).index_select(-2, dofs)   # (..., Q, N)
    return torch.einsum("tn,...qn->...tq", phi_out, mq)


def trajectory_var(cov, factor, phi_out, dofs, D: int, N: int) -> torch.Tensor:
    """Marginal variances of ``psi(z)^T w_q`` under ``cov - V^T V``.

    Args:
        cov: ``(..., d, d)`` prior covariance or None (then only ``- diag(V^T V)`` terms);
            factor ``(..., m, d)`` or None (the low-rank update).
        phi_out: ``(T, N)``; dofs ``(Q,)`` long.

    Returns:
        ``(..., T, Q)``.
    """
    var = 0.0
    if cov is not None:
        c = cov.reshape(*cov.shape[:-2], D, N, D, N).index_select(-4, dofs)
        cqq = torch.diagonal(c.index_select(-2, dofs), dim1=-4, dim2=-2)    # (..., N, N, Q)
        var = torch.einsum("tn,...npq,tp->...tq", phi_out, cqq, phi_out)
    if factor is not None:
        vq = factor.reshape(*factor.shape[:-1], D, N).index_select(-2, dofs)  # (..., m, Q, N)
        var = var - torch.einsum("...mqn,tn->...mtq", vq, phi_out).pow(2).sum(-3)
    return var


def moment_match(probs, mean, var):
    """Moment-matched mixture: probs ``(..., K)``, mean/var ``(..., K, T, Q)`` -> ``(..., T, Q)``."""
    p = probs[..., None, None]
    m = (p * mean).sum(-3)
    v = (p * (var + mean.pow(2))).sum(-3) - m.pow(2)
    return m, v.clamp_min(0)


def select_component(component, x):
    """Pick component ``C`` per query: component ``(...,)``, x ``(..., K, ...)``."""
    lead = component.ndim
    idx = component.reshape(*component.shape, *([1] * (x.ndim - lead)))
    idx = idx.expand(*component.shape, 1, *x.shape[lead + 1:])
    return x.gather(lead, idx).squeeze(lead)




# --------------------------------------------------------------------------- Posterior
class Posterior:
    """The mixture conditioned on observations y* (Sect. 3.3.2).

    Created by :meth:`InteractionProMP.condition`; batch shape ``...`` is that of the query.
    Weight means and covariances are computed on first access; trajectories only touch the
    covariance blocks of the DoFs they return.

    Attributes:
        log_likelihood: ``(..., K)`` ``log p(y* | k)``, the joint density of the whole
            observed sequence (eq. 17-18), accumulated over recursive updates.
        probs: ``(..., K)`` ``p(k | y*)`` (eq. 16), the mixture weights as prior.
        component: ``(...,)`` ``C = argmax_k p(k | y*)`` (eq. 20).
        means: ``(..., K, D*N)`` posterior weight means (eq. 5).
        covariances: ``(..., K, D*N, D*N)`` posterior weight covariances (eq. 5).
    """

    def __init__(self, model, prior_mean, prior_cov, cond: Conditioned, log_likelihood):
        self._model = model
        self._prior_mean = prior_mean
        self._prior_cov = prior_cov
        self._cond = cond
        self._means = None
        self.log_likelihood = log_likelihood
        self.probs = mixture_probs(torch.log(model.weights_), log_likelihood)
        self.component = self.probs.argmax(-1)

    @property
    def batch_shape(self) -> torch.Size:
        """The leading query dimensions ``...``."""
        return self.log_likelihood.shape[:-1]

    def _all(self):
        m = self._model
        return torch.arange(m.n_dofs, device=self._prior_mean.device)

    @property
    def means(self) -> torch.Tensor:
        """``(..., K, D*N)`` posterior weight means ``mu + K (y* - H mu)`` (eq. 5)."""
        if self._means is None:
            m = self._model
            self._means = posterior_mean(self._prior_mean, self._prior_cov, self._cond,
                                         self._all(), m.n_dofs, m.n_basis)
        return self._means

    @property
    def covariances(self) -> torch.Tensor:
        """``(..., K, D*N, D*N)`` posterior weight covariances ``Sigma - K H Sigma`` (eq. 5),
        materialized on demand (``Sigma - V^T V``, symmetrized)."""
        m = self._model
        V = update_factor(self._prior_cov, self._cond, None, m.n_dofs, m.n_basis)
        return symmetrize(self._prior_cov - V.transpose(-1, -2) @ V)

    def trajectory(self, phase_out, dofs=None, mode: str = "map",
                   derivative: bool = False) -> TrajectoryDistribution:
        """Posterior trajectory distribution (eq. 19) at phases ``phase_out``.

        Args:
            phase_out: ``(T,)`` phases in [0, 1].
            dofs: indices or names of the DoFs to return; default all D.
            mode: ``"map"``: the posterior of the most probable component C (eq. 19-20, the
                paper); ``"mixture"``: the moment-matched mixture of all K conditioned
                components weighted by ``p(k | y*)``.
            derivative: return velocities ``dq/dt = psi'(z)^T w / duration`` instead.

        Returns:
            :class:`TrajectoryDistribution` with mean and std ``(..., T, Q)``; the std is
            computed on first access.
        """
        m = self._model
        if mode not in ("map", "mixture"):
            raise ValueError(f"mode must be 'map' or 'mixture', got {mode!r}")
        dof_list, phi_out, phase_out = m._output_basis(phase_out, dofs, derivative)
        idx = torch.as_tensor(dof_list, device=phi_out.device)
        D, N, Q = m.n_dofs, m.n_basis, len(dof_list)
        names = [m.dof_names[d] for d in dof_list]
        cov, c = self._prior_cov, self._cond
        wq = posterior_mean(self._prior_mean, cov, c, idx, D, N)          # (..., K, Q*N)

        def traj(w):                                                      # (..., Q*N) -> (..., T, Q)
            return torch.einsum("tn,...qn->...tq", phi_out, w.reshape(*w.shape[:-1], Q, N))

        def var_all():                                                    # (..., K, T, Q)
            prior = trajectory_var(cov, None, phi_out, idx, D, N)
            V = update_factor(cov, c, idx, D, N)                          # (..., K, m, Q*N)
            proj = torch.einsum("...kmqn,tn->...kmtq", V.reshape(*V.shape[:-1], Q, N), phi_out)
            return prior - proj.pow(2).sum(-3)

        if mode == "map":
            C = self.component
            return TrajectoryDistribution(phase_out, traj(select_component(C, wq)),
                                          lambda: select_component(C, var_all()), names)
        probs = self.probs                                  # the mean is linear in the weights
        mean = traj((probs.unsqueeze(-1) * wq).sum(-2))
        return TrajectoryDistribution(
            phase_out, mean, lambda: moment_match(probs, traj(wq), var_all())[1], names)

    def condition(self, phase, values, dofs=None, noise=None, **kw) -> Posterior:
        """Condition again (recursive form of eq. 5): this posterior becomes the prior.

        Same arguments as :meth:`InteractionProMP.condition`; log-likelihoods add up, so
        ``probs`` is ``p(k | y*_1, y*_2)``.
        """
        return self._model._condition_prior(self.means, self.covariances, self.log_likelihood,
                                            phase, values, dofs, noise, **kw)
