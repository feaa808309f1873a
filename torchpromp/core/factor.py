"""Low-rank-plus-diagonal covariances for the M-step: mixtures of probabilistic PCA
(Tipping & Bishop 1999) and of factor analysers (Ghahramani & Hinton 1996).

With 5-10 demos per component in ``d = D*N`` (hundreds of) dimensions, a full sample
covariance is mostly noise. These structures keep the ``q`` strongest directions of the
component's scatter and model the rest as independent noise:

* ``"ppca"``: ``Sigma = W W^T + sigma^2 I``, the closed-form maximum-likelihood solution
  given the weighted scatter ``S`` (Tipping & Bishop 1999, eq. 7-8):
  ``W = U_q (L_q - sigma^2 I)^{1/2}``, ``sigma^2`` the mean of the ``d - q`` smallest
  eigenvalues;
* ``"factor"``: ``Sigma = Lambda Lambda^T + Psi`` with ``Psi`` diagonal, by the EM
  iterations of Rubin & Thayer (1982) / Ghahramani & Hinton (1996) on ``S``, started from
  the PPCA solution; ``(Lambda Lambda^T + Psi)^{-1} Lambda`` is formed by the Woodbury
  identity (``O(d q^2)``, never a dense ``d x d`` inverse).

Both are maximizers (PPCA) or improvers (FA) of the expected complete-data log-likelihood
over their family given the responsibilities, so EM with them stays (generalized) EM and
its likelihood increases monotonically. The mixture's regularizer is added afterwards,
on the diagonal, as for the full type.
"""

from __future__ import annotations

import dataclasses

import torch

from .linalg import symmetrize

__all__ = ["FACTOR_GRID", "LOW_RANK_TYPES", "PROVISIONAL_FACTORS", "LowRankStructure",
           "factor_analysis_covariance", "factor_grid", "ppca_covariance"]

#: the ``covariance_type`` names of the low-rank-plus-diagonal structures
LOW_RANK_TYPES = ("ppca", "factor")
#: candidate ranks of ``n_factors="auto"`` (powers of two, fixed by principle)
FACTOR_GRID = (1, 2, 4, 8, 16)
#: rank of the provisional fit that yields the responsibilities for the selection
PROVISIONAL_FACTORS = 4


def factor_grid(d: int, n_demos: int) -> list[int]:
    """The ``FACTOR_GRID`` ranks a problem can identify: below the weight dimension ``d``
    and below the number of demos (a scatter of M demos has rank at most M - 1).

    Args:
        d: weight dimension ``D*N``.
        n_demos: number of training demos M.

    Returns:
        the candidate ranks (at least ``[1]``).
    """
    return [q for q in FACTOR_GRID if q < d and q < max(int(n_demos) - 1, 2)] or [1]


def ppca_covariance(S: torch.Tensor, n_factors: int) -> torch.Tensor:
    """The maximum-likelihood PPCA covariance for the sample covariance ``S``.

    Args:
        S: ``(..., d, d)`` symmetric positive semi-definite sample covariances.
        n_factors: ``q`` with ``1 <= q < d``.

    Returns:
        ``(..., d, d)`` ``W W^T + sigma^2 I`` (equals scikit-learn's
        ``PCA(q).get_covariance()`` up to its ``M / (M - 1)`` normalization).
    """
    d = S.shape[-1]
    q = int(n_factors)
    evals, evecs = torch.linalg.eigh(symmetrize(S))                 # ascending
    evals = evals.clamp_min(0)
    sigma2 = evals[..., : d - q].mean(-1)                           # (...,)
    top, U = evals[..., d - q:], evecs[..., d - q:]                 # (..., q), (..., d, q)
    scale = (top - sigma2[..., None]).clamp_min(0)
    cov = (U * scale[..., None, :]) @ U.transpose(-1, -2)
    cov.diagonal(dim1=-2, dim2=-1).add_(sigma2[..., None])
    return cov


def _fa_step(S, L, psi):
    """One EM step of factor analysis on the sample covariance (Rubin & Thayer 1982).

    ``beta = Lambda^T (Lambda Lambda^T + Psi)^{-1}`` by the Woodbury identity:
    ``beta = (I + Lambda^T Psi^{-1} Lambda)^{-1} Lambda^T Psi^{-1}``.
    """
    q = L.shape[-1]
    eye = torch.eye(q, dtype=S.dtype, device=S.device)
    LtPi = L.transpose(-1, -2) / psi[..., None, :]                   # (..., q, d)
    G = eye + LtPi @ L                                               # (..., q, q)
    beta = torch.linalg.solve(G, LtPi)                               # (..., q, d)
    SbT = S @ beta.transpose(-1, -2)                                 # (..., d, q)
    Ezz = eye - beta @ L + beta @ SbT                                # (..., q, q)
    L_new = torch.linalg.solve(Ezz, SbT.transpose(-1, -2)).transpose(-1, -2)
    psi_new = (S.diagonal(dim1=-2, dim2=-1) - (L_new * SbT).sum(-1))
    return L_new, psi_new


def factor_analysis_covariance(S: torch.Tensor, n_factors: int, n_iter: int = 50,
                               min_noise: float = 1e-12) -> torch.Tensor:
    """A factor-analysis covariance ``Lambda Lambda^T + Psi`` for the sample covariance.

    Args:
        S: ``(..., d, d)`` symmetric positive semi-definite sample covariances.
        n_factors: ``q`` with ``1 <= q < d``.
        n_iter: EM iterations from the PPCA solution (each increases the likelihood).
        min_noise: floor of ``Psi`` relative to the largest diagonal entry of ``S``.

    Returns:
        ``(..., d, d)``.
    """
    d, q = S.shape[-1], int(n_factors)
    S = symmetrize(S)
    evals, evecs = torch.linalg.eigh(S)
    evals = evals.clamp_min(0)
    sigma2 = evals[..., : d - q].mean(-1, keepdim=True)
    L = evecs[..., d - q:] * (evals[..., d - q:] - sigma2).clamp_min(0).sqrt()[..., None, :]
    floor = min_noise * S.diagonal(dim1=-2, dim2=-1).amax(-1, keepdim=True).clamp_min(
        torch.finfo(S.dtype).tiny)
    psi = sigma2.expand(*S.shape[:-1]).clamp_min(floor)
    for _ in range(int(n_iter)):
        L, psi = _fa_step(S, L, psi)
        psi = torch.maximum(psi, floor)
    cov = L @ L.transpose(-1, -2)
    cov.diagonal(dim1=-2, dim2=-1).add_(psi)
    return cov


@dataclasses.dataclass(frozen=True)
class LowRankStructure:
    """The M-step structure of ``covariance_type="ppca"`` or ``"factor"``: a callable
    ``(..., d, d) scatter -> (..., d, d) structured covariance`` that
    :func:`~torchpromp.core.mixture.estimate_gaussian_parameters` applies before adding
    the regularizer.

    Attributes:
        kind: ``"ppca"`` or ``"factor"``.
        n_factors: ``q``.
        n_iter: FA iterations per M-step.
        coupling: optional ``(d, d)`` cross-DoF shrinkage factor
            (:func:`~torchpromp.core.mixture.coupling_factor`) applied elementwise to the
            structured covariance: ``(1 - s) C + s blockdiag(C)``.
    """

    kind: str
    n_factors: int
    n_iter: int = 50
    coupling: torch.Tensor | None = dataclasses.field(default=None, compare=False)

    def __post_init__(self):
        if self.kind not in LOW_RANK_TYPES:
            raise ValueError(f"kind must be one of {LOW_RANK_TYPES}, got {self.kind!r}")
        if int(self.n_factors) < 1:
            raise ValueError(f"n_factors must be >= 1, got {self.n_factors}")

    def __call__(self, S: torch.Tensor) -> torch.Tensor:
        d = S.shape[-1]
        if self.n_factors >= d:
            raise ValueError(f"n_factors={self.n_factors} must be smaller than the weight "
                             f"dimension D*N={d}")
        if self.kind == "ppca":
            C = ppca_covariance(S, self.n_factors)
        else:
            C = factor_analysis_covariance(S, self.n_factors, self.n_iter)
        return C if self.coupling is None else C * self.coupling
