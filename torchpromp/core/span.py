"""EM iterations in the span of the demos: fewer demos than weight dimensions (M < d).

A ProMP mixture is usually fitted to a few dozen demos in hundreds of weight dimensions
(48 demos x 200 weights on the bundled toolbox). The M-step covariance (eq. 15) is then a
scatter of rank at most M plus the diagonal regularizer ``reg``. In the metric of the
regularizer (``x' = reg^{-1/2} x``) every demo lies in an M-dimensional subspace,
``x'_j = Q y_j`` (a thin QR of the whitened demos, computed once per fit), and so does
every mean (a linear combination of demos, eq. 14). The whitened covariance is
``I + Q C_k Q^T`` with ``C_k`` the ``(M, M)`` scatter of the coordinates ``y_j``, so that

    (w - mu_k)^T Sigma_k^{-1} (w - mu_k) = (y - m_k)^T (I + C_k)^{-1} (y - m_k),
    log |Sigma_k| = sum log reg + log |I + C_k|,

exactly (eq. 12 without the ``d x d`` covariance or its Cholesky factor). An EM iteration
costs ``O(K M^3)`` instead of ``O(K d^3)``. Pooling (:func:`~.mixture.pool_covariances`) is a
convex combination of the covariances and acts on ``C_k`` alike.

The coupling shrinkage ``(1 - s) S + s blockdiag(S)``
(:func:`~.mixture.coupling_factor`) keeps the structure: the whitened covariance is
``B_k + (1 - s) Q C_k Q^T`` with ``B_k = I + s blockdiag(Q C_k Q^T)`` block diagonal
(D blocks of N x N). Whitened once more by ``B_k``'s block Cholesky factor ``L_B``, the
demos span ``L_B^{-1} Q = Q_2 R_2`` (``R_2`` the upper Cholesky factor of the Gram matrix
``Q^T B_k^{-1} Q``, per component and iteration; only ``R_2^T R_2`` enters), and

    (w - mu_k)^T Sigma_k^{-1} (w - mu_k) = |L^{-1} R_2 (y - m_k)|^2,
    L L^T = I + (1 - s) R_2 C_k R_2^T,
    log |Sigma_k| = sum log reg + log |B_k| + log |L L^T|,

at ``O(K (d M^2 + D N^3))`` per iteration. A low-rank structure (``"ppca"``, ``"factor"``)
or an analytic shrinkage does not keep it, and :func:`applicable` says when this path
applies. :func:`~.em.run_em` forms the ``d x d`` covariances once, after the last
iteration, from the responsibilities of the last M-step (tested equal to the dense loop).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .linalg import gaussian_log_density, log_det_from_cholesky
from .mixture import coupling_factor, identity

__all__ = ["Coordinates", "SpanParams", "applicable", "coordinates", "coupling_of",
           "log_prob", "m_step"]


def coupling_of(shrink, d: int):
    """``(s, N)`` when ``shrink`` is the ``(d, d)`` factor :func:`coupling_factor` ``(s, d/N,
    N)`` (checked entry by entry), ``(0.0, None)`` for None, else None."""
    if shrink is None:
        return 0.0, None
    if not isinstance(shrink, torch.Tensor) or shrink.shape != (d, d):
        return None
    row = shrink[0]
    off = (row != 1).nonzero()
    if off.numel() == 0:
        return None                     # an all-ones factor: not produced by the library
    N = int(off[0])
    s = 1.0 - float(row[N])
    if N == 0 or d % N or not torch.equal(
            shrink, coupling_factor(s, d // N, N, shrink.dtype, shrink.device)):
        return None
    return s, N


def applicable(X: torch.Tensor, reg: torch.Tensor, shrink, reduce) -> bool:
    """Whether :func:`~.em.run_em` iterates in the span of the demos.

    Args:
        X: ``(B, M, d)`` weight vectors.
        reg: ``(B, d)`` diagonal regularizer.
        shrink: the M-step's cross-DoF factor or structure (None: the full covariance).
        reduce: the all-reduce of the sufficient statistics.

    Returns:
        True when there are fewer demos than dimensions (``M < d``), the covariance is full
        or coupling-shrunk (``shrink`` None or a :func:`coupling_factor`; ``s = 1`` is the
        ``"diag"`` type),
        the demos are all on this process (``reduce`` is the identity) and every
        regularizer is positive and finite (the whitening ``reg^{-1/2}`` exists).
    """
    if reduce is not identity or not X.shape[-2] < X.shape[-1]:
        return False
    c = coupling_of(shrink, X.shape[-1])
    return c is not None and bool(((reg > 0) & torch.isfinite(reg)).all())


@dataclass
class Coordinates:
    """The whitened demos in their span, computed once per fit (:func:`coordinates`)."""

    Y: torch.Tensor           # (B, M, r) coordinates, reg^{-1/2} x_j = Q Y[j]
    Q: torch.Tensor           # (B, d, r) orthonormal basis of the span
    logdet_reg: torch.Tensor  # (B,) sum log reg
    shrinkage: float          # s of the coupling factor (0: full covariance)
    n_basis: int | None       # N (None when s = 0)


def coordinates(X: torch.Tensor, reg: torch.Tensor, shrink=None) -> Coordinates:
    """Coordinates of the whitened demos in their span.

    Args:
        X: ``(B, M, d)`` weight vectors, ``M < d``.
        reg: ``(B, d)`` positive diagonal regularizer.
        shrink: None or the coupling factor of the M-step (see :func:`applicable`).

    Returns:
        :class:`Coordinates` (a thin Householder QR of ``(reg^{-1/2} X)^T``, ``r = M``).
    """
    s, N = coupling_of(shrink, X.shape[-1])
    if X.shape[0] > 1 and X.stride(0) == 0 and reg.stride(0) == 0:   # one data set for all
        c = coordinates(X[:1], reg[:1], shrink)
        B = X.shape[0]
        return Coordinates(c.Y.expand(B, *c.Y.shape[1:]), c.Q.expand(B, *c.Q.shape[1:]),
                           c.logdet_reg.expand(B), s, N)
    white = X * reg.rsqrt()[:, None, :]                                   # (B, M, d)
    Q, R = torch.linalg.qr(white.transpose(-1, -2))                      # (B, d, M), (B, M, M)
    return Coordinates(R.transpose(-1, -2), Q, torch.log(reg).sum(-1), s, N)


@dataclass
class SpanParams:
    """One M-step in span coordinates (``B`` problems, ``K`` components, ``r = M``)."""

    nk: torch.Tensor        # (B, K) effective demo counts (with scikit-learn's 10 eps)
    means: torch.Tensor     # (B, K, r) coordinates of the means
    chol: torch.Tensor      # (B, K, r, r) lower Cholesky factors L
    proj: torch.Tensor | None     # (B, K, r, r) R_2 (None: the identity, s = 0)
    logdet: torch.Tensor    # (B, K) log |Sigma_k|


def m_step(c: Coordinates, resp: torch.Tensor, mask: torch.Tensor, pool) -> SpanParams:
    """M-step (eq. 13-15) in span coordinates.

    Args:
        c: the :class:`Coordinates` of the demos.
        resp: ``(B, M, K)`` responsibilities.
        mask: ``(B, M)`` sample weights.
        pool: ``pool(C (B, K, r, r), nk (B, K))`` -> pooled ``C``
            (:func:`~.mixture.pool_covariances` with the fit's strength).

    Returns:
        :class:`SpanParams`; ``nk`` and the means are those of
        :func:`~.mixture.estimate_gaussian_parameters` (in coordinates).
    """
    Y = c.Y
    r = resp * mask[..., None]                                           # (B, M, K)
    nk = r.sum(1) + 10 * torch.finfo(Y.dtype).eps
    means = torch.einsum("bmk,bmi->bki", r, Y) / nk[..., None]
    diff = Y[:, None] - means[:, :, None]                                # (B, K, M, r)
    C = pool(torch.einsum("bmk,bkmi,bkmj->bkij", r, diff, diff) / nk[..., None, None], nk)
    logdet = c.logdet_reg[:, None].expand(nk.shape)
    if c.shrinkage == 0.0:
        A, proj = C, None
    else:
        s, N = c.shrinkage, c.n_basis
        B, K, rk = C.shape[0], C.shape[1], C.shape[-1]
        D = c.Q.shape[1] // N
        # the diagonal blocks Q_d C_k Q_d^T as two batched GEMMs: Q (B, d, r) times all
        # K scatters side by side, then per DoF block against Q_d^T (no broadcast copies)
        QC = torch.bmm(c.Q, C.permute(0, 2, 1, 3).reshape(B, rk, K * rk))   # (B, d, K*r)
        Qb = c.Q.reshape(B * D, N, rk)
        blocks = torch.bmm(QC.reshape(B * D, N * K, rk), Qb.transpose(1, 2))  # (B*D, N*K, N)
        blocks = blocks.reshape(B, D, N, K, N).permute(0, 3, 1, 2, 4).mul(s)  # (B, K, D, N, N)
        blocks.diagonal(dim1=-2, dim2=-1).add_(1.0)                      # B_k's blocks
        Qd = c.Q.reshape(B, 1, D, N, rk)
        Lb = torch.linalg.cholesky(blocks)
        V = torch.linalg.solve_triangular(Lb, Qd.expand(B, K, *Qd.shape[2:]), upper=False)
        # only R_2^T R_2 = V^T V enters, so the Gram matrix's upper Cholesky factor serves:
        # it errs by O(eps |V|^2) in it, as a Householder QR does (|V| <= 1 as B_k >= I),
        # at a third of the cost; the QR remains for a Gram matrix it cannot factor
        Vf = V.reshape(B, K, -1, rk)
        proj, info = torch.linalg.cholesky_ex(Vf.transpose(-1, -2) @ Vf, upper=True)
        if bool(info.any()):
            proj = torch.linalg.qr(Vf, mode="r")[1]                          # (B, K, r, r)
        A = (1.0 - s) * (proj @ C @ proj.transpose(-1, -2))
        logdet = logdet + log_det_from_cholesky(Lb).sum(-1)
    A.diagonal(dim1=-2, dim2=-1).add_(1.0)
    L = torch.linalg.cholesky(A)
    logdet = logdet + log_det_from_cholesky(L)
    return SpanParams(nk, means, L, proj, logdet)


def log_prob(c: Coordinates, params: SpanParams, d: int) -> torch.Tensor:
    """``log N(w_i; mu_k, Sigma_k)`` (the densities of eq. 12) from span coordinates.

    Args:
        c: the :class:`Coordinates` of the demos.
        params: the :class:`SpanParams` of the last M-step.
        d: the weight dimension ``D * N``.

    Returns:
        ``(B, M, K)``, equal to :func:`~.mixture.estimate_log_gaussian_prob` of the
        ``d x d`` covariances.
    """
    diff = (c.Y[:, None] - params.means[:, :, None]).transpose(-1, -2)  # (B, K, r, M)
    if params.proj is not None:
        diff = params.proj @ diff
    z = torch.linalg.solve_triangular(params.chol, diff, upper=False)
    maha = z.pow(2).sum(-2)                                              # (B, K, M)
    return gaussian_log_density(maha, params.logdet[..., None], d).transpose(-1, -2)
