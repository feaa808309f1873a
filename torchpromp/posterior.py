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

from .linalg import LOG_2PI, cholesky, symmetrize


# --------------------------------------------------------------------------- H products
def _rows(cov: torch.Tensor, dof_idx: torch.Tensor, D: int, N: int) -> torch.Tensor:
    """Rows of ``cov`` ``(..., K, d, d)`` for the DoF of each entry: ``(..., K, m, N, d)``."""
    c = cov.reshape(*cov.shape[:-2], D, N, D * N)
    return c.index_select(-3, dof_idx)


def h_times(phi: torch.Tensor, mat: torch.Tensor, dof_idx, D: int, N: int) -> torch.Tensor:
    """``H mat``: phi ``(..., m, N)``, mat ``(..., K, d, d)`` -> ``(..., K, m, d)``."""
    rows = _rows(mat, dof_idx, D, N)                                     # (..., K, m, N, d)
    if rows.ndim != 4:
        return torch.einsum("...mn,...kmnf->...kmf", phi, rows)
    # a prior shared by all queries: one batched matmul per entry, (m, B, N) @ (m, N, K*d)
    K, m, _, d = rows.shape
    batch = phi.shape[:-2]
    ph = phi.reshape(-1, m, N).transpose(0, 1)
    out = torch.bmm(ph, rows.permute(1, 2, 0, 3).reshape(m, N, K * d))
    return out.reshape(m, -1, K, d).permute(1, 2, 0, 3).reshape(*batch, K, m, d)


def h_vec(phi: torch.Tensor, vec: torch.Tensor, dof_idx, D: int, N: int) -> torch.Tensor:
    """``H v``: phi ``(..., m, N)``, vec ``(..., K, d)`` -> ``(..., K, m)``."""
    v = vec.reshape(*vec.shape[:-1], D, N).index_select(-2, dof_idx)   # (..., K, m, N)
    return torch.einsum("...mn,...kmn->...km", phi, v)


def h_times_t(phi: torch.Tensor, a: torch.Tensor, dof_idx, D: int, N: int) -> torch.Tensor:
    """``A H^T``: a ``(..., K, r, d)`` -> ``(..., K, r, m)``.

    Uses the m rows of ``H`` for the observed entries only, ``(..., m, D*N)`` (each row is
    ``psi`` in its DoF's block), never the rows of all time steps.
    """
    onehot = torch.nn.functional.one_hot(dof_idx, D).to(phi.dtype)          # (m, D)
    h = (phi.unsqueeze(-2) * onehot.unsqueeze(-1)).flatten(-2)               # (..., m, d)
    return a @ h.unsqueeze(-3).transpose(-1, -2)


# --------------------------------------------------------------------------- conditioning
@dataclass
class Conditioned:
    """Result of :func:`condition_gaussians` (see there for shapes)."""

    mean: torch.Tensor            # (..., K, d) posterior means, eq. (5)
    factor: torch.Tensor          # (..., K, m, d) V = L^{-1} H Sigma, Sigma+ = Sigma - V^T V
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
    absent (its constant ``-log(2 pi)/2`` is removed).

    Returns:
        :class:`Conditioned`; ``log_likelihood`` is the joint Gaussian density of the whole
        sequence, ``N(y*; H mu_k, H Sigma_k H^T + Sigma_y*)`` (eq. 18).
    """
    maskf = mask.to(mean.dtype)
    phi = phi * maskf[..., None]
    A = h_times(phi, cov, dof_idx, D, N)                                 # (..., K, m, d)
    S = h_times_t(phi, A, dof_idx, D, N)                                 # (..., K, m, m)
    R = noise * (maskf[..., :, None] * maskf[..., None, :]) + torch.diag_embed(1.0 - maskf)
    S = symmetrize(S + R.unsqueeze(-3))
    r = torch.where(mask.unsqueeze(-2), y.unsqueeze(-2) - h_vec(phi, mean, dof_idx, D, N),
                    torch.zeros((), dtype=mean.dtype, device=mean.device))
    L = cholesky(S, what="innovation covariance H Sigma H^T + Sigma_y")
    V = torch.linalg.solve_triangular(L, A, upper=False)                # (..., K, m, d)
    z = torch.linalg.solve_triangular(L, r.unsqueeze(-1), upper=False).squeeze(-1)
    post_mean = mean + torch.einsum("...kmd,...km->...kd", V, z)
    n_obs = maskf.sum(-1, keepdim=True)
    logdet = 2.0 * torch.log(L.diagonal(dim1=-2, dim2=-1)).sum(-1)
    ll = -0.5 * (z.pow(2).sum(-1) + logdet + n_obs * LOG_2PI)
    return Conditioned(post_mean, V, ll)


def mixture_probs(log_weights: torch.Tensor, log_likelihood: torch.Tensor) -> torch.Tensor:
    """``p(k | y*)`` (eq. 16) by log-sum-exp: ``(K,)`` and ``(..., K)`` -> ``(..., K)``."""
    a = log_likelihood + log_weights
    return torch.exp(a - torch.logsumexp(a, -1, keepdim=True))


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

    Attributes:
        log_likelihood: ``(..., K)`` ``log p(y* | k)``, the joint density of the whole
            observed sequence (eq. 17-18), accumulated over recursive updates.
        probs: ``(..., K)`` ``p(k | y*)`` (eq. 16), the mixture weights as prior.
        component: ``(...,)`` ``C = argmax_k p(k | y*)`` (eq. 20).
        means: ``(..., K, D*N)`` posterior weight means (eq. 5).
    """

    def __init__(self, model, prior_mean, prior_cov, cond: Conditioned, log_likelihood):
        self._model = model
        self._prior_mean = prior_mean
        self._prior_cov = prior_cov
        self._factor = cond.factor
        self.means = cond.mean
        self.log_likelihood = log_likelihood
        self.probs = mixture_probs(torch.log(model.weights_), log_likelihood)
        self.component = self.probs.argmax(-1)

    @property
    def batch_shape(self) -> torch.Size:
        """The leading query dimensions ``...``."""
        return self.log_likelihood.shape[:-1]

    @property
    def covariances(self) -> torch.Tensor:
        """``(..., K, D*N, D*N)`` posterior weight covariances ``Sigma - K H Sigma`` (eq. 5).

        Materialized on demand (``Sigma - V^T V``, symmetrized); the trajectory methods
        never need it.
        """
        vtv = torch.einsum("...kmd,...kme->...kde", self._factor, self._factor)
        return symmetrize(self._prior_cov - vtv)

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
            :class:`TrajectoryDistribution` with mean and std ``(..., T, Q)``.
        """
        m = self._model
        if mode not in ("map", "mixture"):
            raise ValueError(f"mode must be 'map' or 'mixture', got {mode!r}")
        dof_list, phi_out, phase_out = m._output_basis(phase_out, dofs, derivative)
        idx = torch.as_tensor(dof_list, device=phi_out.device)
        D, N = m.n_dofs, m.n_basis
        names = [m.dof_names[d] for d in dof_list]
        cov, factor, means = self._prior_cov, self._factor, self.means
        if mode == "map":
            C = self.component
            fac_c = select_component(C, factor)
            mean = trajectory_mean(select_component(C, means), phi_out, idx, D, N)

            def var_c():
                if cov.ndim == 3:   # prior shared by all queries: (K, T, Q), then pick C
                    prior = trajectory_var(cov, None, phi_out, idx, D, N)[C]
                else:
                    prior = trajectory_var(select_component(C, cov), None, phi_out, idx, D, N)
                return prior + trajectory_var(None, fac_c, phi_out, idx, D, N)  # adds -diag(V^T V)

            return TrajectoryDistribution(phase_out, mean, var_c, names)
        mu = trajectory_mean(means, phi_out, idx, D, N)
        var = trajectory_var(cov, factor, phi_out, idx, D, N)
        mean, var = moment_match(self.probs, mu, var)
        return TrajectoryDistribution(phase_out, mean, var, names)

    def condition(self, phase, values, dofs=None, noise=None, **kw) -> Posterior:
        """Condition again (recursive form of eq. 5): this posterior becomes the prior.

        Same arguments as :meth:`InteractionProMP.condition`; log-likelihoods add up, so
        ``probs`` is ``p(k | y*_1, y*_2)``.
        """
        return self._model._condition_prior(self.means, self.covariances, self.log_likelihood,
                                            phase, values, dofs, noise, **kw)
