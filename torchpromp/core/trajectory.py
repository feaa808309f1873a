"""Trajectory marginals of weight Gaussians (eq. 10, 19) and their mixture moments.

``psi(z)^T w`` at output phases for the DoFs a caller asks for: means, variances under a
prior or a conditioned covariance ``Sigma - V^T V`` (:mod:`.conditioning`), the
moment-matched mixture over components and the MAP component's values.
"""

from __future__ import annotations

import torch

# --------------------------------------------------------------------------- trajectories
#: at most this many leading (component or query) rows of ``w`` go through one broadcast
#: ``matmul``; more go through ``einsum``, which folds them into a single GEMM (1,000
#: queries x 7 DoFs x 20 bases at 100 phases: 4.7 ms as a broadcast bmm, 1.4 ms as one GEMM)
MATMUL_MAX_ROWS = 4


def basis_product(phi_out: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``psi(z)^T w_q`` for every output phase and DoF.

    Args:
        phi_out: ``(T, N)`` shared output basis, or ``(..., T, N)`` one per query (its
            leading dims are those of ``w`` without the component dim, if any).
        w: ``(..., [K,] Q, N)`` weights.

    Returns:
        ``(..., [K,] T, Q)``.
    """
    if phi_out.ndim > 2 and w.ndim > phi_out.ndim:                   # a component dim
        phi_out = phi_out.unsqueeze(-3)
    if phi_out.ndim == 2 and (w.ndim == 2 or (w.ndim == 3 and w.shape[0] <= MATMUL_MAX_ROWS)):
        return torch.matmul(phi_out, w.transpose(-1, -2))
    return torch.einsum("...tn,...qn->...tq", phi_out, w)


def trajectory_mean(mean, phi_out, dofs, D: int, N: int) -> torch.Tensor:
    """``psi(z)^T w_q`` means (eq. 10).

    Args:
        mean: ``(..., [K,] d)`` weight means.
        phi_out: ``(T, N)`` or ``(..., T, N)`` (see :func:`basis_product`).
        dofs: ``(Q,)`` long DoF indices.
        D: the number of DoFs.
        N: basis functions per DoF.

    Returns:
        ``(..., [K,] T, Q)``.
    """
    mq = mean.reshape(*mean.shape[:-1], D, N).index_select(-2, dofs)   # (..., Q, N)
    return basis_product(phi_out, mq)


def trajectory_var(cov, factor, phi_out, dofs, D: int, N: int) -> torch.Tensor:
    """Marginal variances of ``psi(z)^T w_q`` under ``cov - V^T V`` (eq. 10, 19).

    Args:
        cov: ``(..., K, d, d)`` prior covariance or None (then only ``- diag(V^T V)``).
        factor: ``(..., K, m, Q*N)`` or None, the low-rank update ``V`` restricted to the
            columns of DoFs ``dofs`` (``update_factor(..., cols=dofs)``).
        phi_out: ``(T, N)`` or ``(..., T, N)`` one per query.
        dofs: ``(Q,)`` long.
        D: the number of DoFs.
        N: basis functions per DoF.

    Returns:
        ``(..., K, T, Q)``.
    """
    ph = phi_out.unsqueeze(-3) if phi_out.ndim > 2 else phi_out      # (..., 1, T, N)
    cqq = None
    if cov is not None:
        c = cov.reshape(*cov.shape[:-2], D, N, D, N).index_select(-4, dofs)
        cqq = torch.diagonal(c.index_select(-2, dofs), dim1=-4, dim2=-2)    # (..., N, N, Q)
    if factor is None:
        return torch.einsum("...tn,...npq,...tp->...tq", ph, cqq, ph)
    vq = factor.reshape(*factor.shape[:-1], dofs.shape[0], N)            # (..., m, Q, N)
    m, T = vq.shape[-3], ph.shape[-2]
    if m * T > N * (m + T):
        # many entries and phases: the N x N blocks V_q^T V_q first (m Q N^2 + T Q N^2
        # multiply-adds instead of m T Q N), one quadratic form with the prior's
        vtv = torch.einsum("...mqn,...mqp->...npq", vq, vq)                # (..., N, N, Q)
        return torch.einsum("...tn,...npq,...tp->...tq", ph,
                            vtv.neg() if cqq is None else cqq - vtv, ph)
    var = torch.einsum("...mqn,...tn->...mtq", vq, ph).pow(2).sum(-3)
    return var.neg() if cqq is None else torch.einsum(
        "...tn,...npq,...tp->...tq", ph, cqq, ph) - var


def mixture_moments(probs: torch.Tensor, means: torch.Tensor) -> tuple:
    """Mean and spread of the component means of a mixture (eq. 16, 19).

    Accumulated one component at a time (fused multiply-adds on ``(..., X)`` slices, any
    memory layout of ``means``), never as a broadcast ``(..., K, X)`` product.

    Args:
        probs: ``(..., K)`` component probabilities ``p(k | y*)``.
        means: ``(..., K, X)`` component means of X outputs (batch dims broadcast with
            ``probs``').

    Returns:
        ``(mean (..., X), spread (..., X))``: ``sum_k p_k mu_k`` and
        ``sum_k p_k mu_k^2 - mean^2`` (>= 0), the mixture's variance without the
        components' own variances (the moment-matched variance is
        ``sum_k p_k var_k + spread``).
    """
    for k in range(probs.shape[-1]):
        mu = means[..., k, :]
        weighted = mu * probs[..., k, None]                  # in the layout of means
        if k == 0:
            # mean is accumulated in place: its own tensor (weighted is saved for autograd)
            mean, second = weighted.clone(), weighted * mu
        else:
            mean.add_(weighted)
            second.addcmul_(weighted, mu)
    return mean, second.sub_(mean * mean).clamp_min_(0)


def moment_match(probs, mean, var):
    """Moment-matched mixture (eq. 19): :func:`mixture_moments` plus ``sum_k p_k var_k``.

    Args:
        probs: ``(..., K)`` component probabilities.
        mean: ``(..., K, T, Q)`` component means.
        var: ``(..., K, T, Q)`` component variances.

    Returns:
        ``(mean, var)``, each ``(..., T, Q)``.
    """
    T, Q = mean.shape[-2:]
    m, spread = mixture_moments(probs, mean.flatten(-2))
    own = (probs[..., None, None] * var).sum(-3)
    return m.unflatten(-1, (T, Q)), own + spread.unflatten(-1, (T, Q))


def select_component(component, x):
    """Pick component ``C`` per query.

    Args:
        component: ``(...,)`` long component index per query (or a 0-d index for all).
        x: ``(..., K, ...)`` per-component values (K right after the query dims).

    Returns:
        ``x`` without its K axis: ``(..., ...)``.
    """
    lead = component.ndim
    if lead and x.shape[:lead] == component.shape:
        # advanced indexing: one (..., K) slice per query, any strides, no expanded index
        grids = [torch.arange(n, device=component.device).view(
            *([1] * i), n, *([1] * (lead - 1 - i))) for i, n in enumerate(component.shape)]
        return x[(*grids, component)]
    idx = component.reshape(*component.shape, *([1] * (x.ndim - lead)))
    idx = idx.expand(*component.shape, 1, *x.shape[lead + 1:])
    return x.gather(lead, idx).squeeze(lead)
