"""The posterior of the conditioned Gaussians from their factors (eq. 5, 19).

:mod:`~torchpromp.core.conditioning` factors the innovation ``S = H Sigma H^T + Sigma_y``
of each query and component (:class:`~torchpromp.core.conditioning.Conditioned`); this
module turns those factors into the posterior mean ``mu + Sigma H^T S^{-1} (y* - H mu)``
of any weight blocks (all components, or only the component each query uses) and into
the low-rank update ``V`` of the posterior covariance ``Sigma - V^T V`` (eq. 5), without
forming ``H``.
"""

from __future__ import annotations

import torch

from .conditioning import Conditioned, cov_block
from .observation_rows import h_rows, h_times, is_range
from .trajectory import select_component

__all__ = ["DOWNDATE_CHUNK_BYTES", "GROUP_MIN_QUERIES", "component_mean_rows", "downdate_",
           "factor_mean", "gain_vector", "posterior_mean", "posterior_mean_rows",
           "scatter_blocks", "update_factor"]

#: :func:`downdate_` treats this many bytes of matrices at a time (they stay in cache
#: between the product and the symmetrization)
DOWNDATE_CHUNK_BYTES = 2 ** 21


def gain_vector(c: Conditioned, n_blocks: int) -> torch.Tensor:
    """``H^T alpha`` restricted to the observed blocks: ``(..., K, C*N)``."""
    if c.phi.ndim == 2 and c.alpha.ndim == 2:                           # one query
        return torch.matmul(c.alpha, h_rows(c.phi, c.pos, n_blocks))
    return scatter_blocks(c.alpha.unsqueeze(-1) * c.phi.unsqueeze(-3), c.pos, n_blocks)


def scatter_blocks(w: torch.Tensor, pos: torch.Tensor, n_blocks: int) -> torch.Tensor:
    """``H^T``-style sum of entry rows into their DoF blocks: ``sum_{j: pos_j = b} w_j``.

    Args:
        w: ``(..., m, N)`` one weighted basis row per entry (``alpha_j phi_j``).
        pos: ``(m,)`` long, each entry's block.
        n_blocks: the number of blocks.

    Returns:
        ``(..., n_blocks*N)``.
    """
    out = w.new_zeros(*w.shape[:-2], n_blocks, w.shape[-1])
    return out.index_add_(-2, pos, w).flatten(-2)


def posterior_mean(mean, cov, c: Conditioned, rows, D: int, N: int) -> torch.Tensor:
    """Posterior mean (eq. 5) of the weights of DoFs ``rows``: ``(..., K, R*N)``."""
    mq = mean.reshape(*mean.shape[:-1], D, N).index_select(-2, rows).flatten(-2)
    return posterior_mean_rows(mq, cov_block(cov, rows, c.blocks, D, N), c)


def posterior_mean_rows(mean_rows, cov_rows_o, c: Conditioned) -> torch.Tensor:
    """Posterior mean (eq. 5) ``mu_R + Sigma[R, O] H_O^T alpha`` from the prior blocks.

    Args:
        mean_rows: ``(..., K, R*N)`` prior means of the weights of R DoFs.
        cov_rows_o: ``(..., K, R*N, C*N)`` their prior covariance with the observed DoFs
            ``c.blocks``; ``(K, R*N, C*N)`` when shared by all queries.
        c: the :class:`Conditioned` factors.

    Returns:
        ``(..., K, R*N)``.
    """
    u = gain_vector(c, c.blocks.shape[0])                                # (..., K, C*N)
    if cov_rows_o.ndim == 3 and u.ndim > 2:
        # a prior shared by all queries: K GEMMs, (K, B, C*N) @ (K, C*N, R*N)
        K, f = u.shape[-2:]
        gain = torch.bmm(u.reshape(-1, K, f).transpose(0, 1), cov_rows_o.transpose(-1, -2))
        gain = gain.transpose(0, 1).reshape(*u.shape[:-2], K, cov_rows_o.shape[-2])
    elif cov_rows_o.ndim == 3 and u.ndim == 2:                          # one query
        gain = torch.matmul(cov_rows_o, u.unsqueeze(-1)).squeeze(-1)
    else:
        gain = torch.einsum("...kfg,...kg->...kf", cov_rows_o, u)
    return mean_rows + gain


#: batches of at least this many queries form the posterior mean of their chosen
#: components by one GEMM per component over its queries (fewer multiply-adds than all K)
GROUP_MIN_QUERIES = 32


def component_mean_rows(mean_rows, cov_rows_o, c: Conditioned, component) -> torch.Tensor:
    """Posterior mean (eq. 5) of one component per query, ``C``, from the prior blocks.

    ``select_component(component, posterior_mean_rows(mean_rows, cov_rows_o, c))`` without
    the means of the other components: the gain ``Sigma_C[R, O] H_O^T alpha_C`` of each
    query is formed for its component only (eq. 19-20 read nothing else).

    Args:
        mean_rows: ``(K, R*N)`` prior means of the weights of R DoFs, shared by all queries,
            or ``(..., K, R*N)``.
        cov_rows_o: ``(K, R*N, C*N)`` their prior covariance with the observed DoFs
            ``c.blocks``, shared, or ``(..., K, R*N, C*N)``.
        c: the :class:`Conditioned` factors, batch ``...``.
        component: ``(...,)`` long, the component of each query.

    Returns:
        ``(..., R*N)``.
    """
    if cov_rows_o.ndim != 3 or mean_rows.ndim != 2:                     # per-query priors
        return select_component(component, posterior_mean_rows(mean_rows, cov_rows_o, c))
    alpha = c.component_alpha(component)                                # (..., m)
    if component.ndim == 0 and c.phi.ndim == 2:                         # one query
        k = int(component)
        if is_range(c.pos, c.blocks.shape[0]):      # entry j in block j: H^T alpha by rows
            u = (alpha.unsqueeze(-1) * c.phi).reshape(-1)
        else:
            u = torch.mv(h_rows(c.phi, c.pos, c.blocks.shape[0]).transpose(0, 1), alpha)
        return torch.addmv(mean_rows[k], cov_rows_o[k], u)
    batch = component.shape
    u = scatter_blocks(alpha.unsqueeze(-1) * c.phi, c.pos, c.blocks.shape[0])  # (..., C*N)
    u = u.expand(*batch, u.shape[-1]).reshape(-1, u.shape[-1])          # (B, C*N)
    comp = component.reshape(-1)
    K = cov_rows_o.shape[0]
    if comp.shape[0] < GROUP_MIN_QUERIES or K == 1:
        gain = torch.bmm(u.unsqueeze(0).expand(K, *u.shape), cov_rows_o.transpose(-1, -2))
        out = mean_rows.index_select(0, comp) + gain.gather(
            0, comp.view(1, -1, 1).expand(1, -1, gain.shape[-1])).squeeze(0)
        return out.reshape(*batch, -1)
    out = mean_rows.index_select(0, comp)                               # (B, R*N)
    for k in range(K):                                 # one GEMM over each component's queries
        idx = (comp == k).nonzero().squeeze(-1)
        if idx.shape[0]:
            out.index_add_(0, idx, torch.mm(u.index_select(0, idx), cov_rows_o[k].transpose(0, 1)))
    return out.reshape(*batch, -1)


def update_factor(cov, c: Conditioned, cols, D: int, N: int) -> torch.Tensor:
    """``V = L^{-1} H Sigma[:, cols]`` so that ``Sigma+ = Sigma - V^T V`` (the covariance
    update of eq. 5); ``H Sigma`` from ``c.h_cov`` where the conditioning kept it for all D
    blocks.

    Args:
        cov: ``(..., K, D*N, D*N)`` prior weight covariances.
        c: the :class:`~torchpromp.core.conditioning.Conditioned` factors (``L`` is
            ``c.chol``, ``(..., K, m, m)``).
        cols: ``(C,)`` DoF indices of the columns to return, or None for all D.
        D: the number of DoFs.
        N: basis functions per DoF.

    Returns:
        ``(..., K, m, C*N)`` (``C = D`` for ``cols=None``).
    """
    if cols is None and c.h_cov is not None and is_range(c.blocks, D):
        A = c.h_cov
    else:
        A = h_times(c.phi, cov, c.dof_idx, D, N, cols)
    return torch.linalg.solve_triangular(c.chol, A, upper=False)


def downdate_(cov: torch.Tensor, V: torch.Tensor, symmetrize: bool = True) -> torch.Tensor:
    """The covariance update of eq. (5) in place: ``Sigma <- sym(Sigma - V^T V)``.

    A few matrices at a time (:data:`DOWNDATE_CHUNK_BYTES`): the product and the
    symmetrization ``(A + A^T) / 2`` of a chunk run while it is in cache, so the batch is
    read and written once instead of twice (the recursive states of
    :class:`~torchpromp.model.online_phase.PhaseEstimatingOnlineConditioner`, 680 MB per
    update on a 6-DoF lab model: on 5,916 matrices of 120 x 120, one thread, 0.15-0.26 s
    against 0.19-0.31 s for a whole-batch product then
    :func:`~torchpromp.core.linalg.symmetrize_`, whose values it gives bit for bit).

    ``symmetrize=False`` leaves out the symmetrization, about half of the cost (its
    transposed read): ``Sigma - V^T V`` sums the same products in the same order for
    entry ``(i, j)`` and ``(j, i)`` (the product of two numbers does not depend on their
    order), so a symmetric ``Sigma`` stays symmetric to rounding at most; a caller that
    updates many times symmetrizes every few updates
    (:data:`~torchpromp.model.candidate_states.SYMMETRIZE_EVERY`).

    Args:
        cov: ``(..., n, n)`` contiguous covariances, overwritten.
        V: ``(..., m, n)`` factors (:func:`update_factor`), the same batch shape.
        symmetrize: whether to symmetrize the result (default True).

    Returns:
        ``cov``.
    """
    n, m = V.shape[-1], V.shape[-2]
    if not cov.is_contiguous() or cov.shape[:-2] != V.shape[:-2]:
        raise ValueError(f"downdate_: expected a contiguous (..., {n}, {n}) batch of "
                         f"V's batch shape {tuple(V.shape[:-2])}, got {tuple(cov.shape)}")
    flat, Vf = cov.view(-1, n, n), V.reshape(-1, m, n)
    if not symmetrize:
        flat.baddbmm_(Vf.transpose(-1, -2), Vf, alpha=-1.0)
        return cov
    step = max(1, DOWNDATE_CHUNK_BYTES // (n * n * cov.element_size()))
    buf = cov.new_empty((min(step, flat.shape[0]), n, n))
    for i in range(0, flat.shape[0], step):
        x, v = flat[i:i + step], Vf[i:i + step]
        x.baddbmm_(v.transpose(-1, -2), v, alpha=-1.0)
        t = buf[:x.shape[0]]
        t.copy_(x.transpose(-1, -2))
        x.add_(t).mul_(0.5)
    return cov


def factor_mean(mean: torch.Tensor, V: torch.Tensor, c: Conditioned) -> torch.Tensor:
    """Posterior mean (eq. 5) from the covariance update's factor: ``mu + V^T z``.

    With ``V = L^{-1} H Sigma[:, cols]`` (:func:`update_factor`) and ``z = L^{-1} (y* - H
    mu)`` (``c.z``), ``V^T z = Sigma[cols, :] H^T S^{-1} (y* - H mu)``: the gain of
    :func:`posterior_mean` at ``O(m)`` per weight, for a caller that forms ``V`` anyway
    (a recursive update of the covariance), instead of a second pass over ``Sigma``.

    Args:
        mean: ``(..., K, C*N)`` prior means of the weights of the ``cols`` blocks.
        V: ``(..., K, m, C*N)`` from :func:`update_factor`.
        c: the :class:`Conditioned` factors ``V`` was formed from.

    Returns:
        ``(..., K, C*N)``.
    """
    return mean + torch.matmul(V.transpose(-1, -2), c.z.unsqueeze(-1)).squeeze(-1)
