"""Analytic shrinkage of weighted sample covariances toward a per-DoF diagonal target.

The alternative to choosing the regularization by held-out likelihood
(:mod:`torchpromp.model.selection`): a closed-form intensity ``rho`` in [0, 1] and the
shrunk covariance

    ``Sigma = (1 - rho) S + rho T``,   ``T = blockdiag(mu_1 I_N, ..., mu_D I_N)``,

where ``S`` is a mixture component's responsibility-weighted sample covariance of the
weight vectors (eq. 15 without a regularizer), and ``mu_j = tr(S_jj) / N`` is the mean
weight variance of DoF ``j``'s ``N x N`` block (weights are DoF-major, eq. 8). With one
DoF, ``T = mu I`` is the target of scikit-learn's ``LedoitWolf`` and ``OAS``. ``T`` keeps
each DoF's scale (DoFs in metres and in radians are shrunk alike) and has no coupling
between DoFs, so ``rho -> 1`` leaves the inferred DoFs at their prior.

* **Ledoit-Wolf** (Ledoit & Wolf 2004, "A well-conditioned estimator for
  large-dimensional covariance matrices", J. Multivariate Anal. 88, Lemma 3.2-3.4):
  ``rho = min(b^2, d^2) / d^2`` with ``d^2 = ||S - T||_F^2 / p`` and
  ``b^2 = (1/p) (1/n) E_i ||x_i x_i^T - S||_F^2`` (x centered, p = D*N).
* **OAS** (Chen, Wiesel, Eldar & Hero 2010, "Shrinkage algorithms for MMSE covariance
  estimation", IEEE Trans. Signal Process. 58(10), eq. 23, with scikit-learn's omission
  of the ``2/p`` terms): ``rho = min(1, (||S||_F^2 + tr(S)^2) / ((n + 1) ||S - T||_F^2))``.
  For one DoF ``||S - T||_F^2 = tr(S^2) - tr(S)^2 / p`` is the paper's denominator; with
  several DoFs it is the distance to the per-DoF target (the numerator, the Gaussian
  estimate of ``n E||S - Sigma||_F^2``, does not depend on the target).

**Weighted samples.** A component sees demo ``i`` with responsibility ``r_i``; with
``a_i = r_i / sum_j r_j`` the weighted mean and covariance are ``sum_i a_i x_i`` and
``S = sum_i a_i (x_i - m)(x_i - m)^T``, and every ``n`` of the formulas is the **effective
sample size** ``n_eff = (sum r)^2 / sum r^2 = 1 / sum a^2`` (the variance of a weighted
mean of i.i.d. terms is their variance over ``n_eff``); the expectation ``E_i`` of
Ledoit-Wolf's ``b^2`` is the ``a``-weighted mean. With unit weights ``n_eff = n`` and both
intensities equal scikit-learn's (``assume_centered=False``). As in scikit-learn, the
variance of the estimated target ``T`` itself is neglected.
"""

from __future__ import annotations

import dataclasses

import torch

from .linalg import symmetrize

__all__ = ["SHRINKAGE_METHODS", "AnalyticShrinkage", "analytic_shrinkage",
           "effective_sample_size", "per_dof_target", "shrink_toward_target",
           "shrinkage_intensity", "weighted_covariance"]

#: the accepted ``method`` names
SHRINKAGE_METHODS = ("ledoit_wolf", "oas")


def _check(X: torch.Tensor, weights: torch.Tensor | None, block_size: int | None):
    if not isinstance(X, torch.Tensor) or X.ndim != 2:
        raise ValueError(f"X must be a (M, d) tensor, got "
                         f"{tuple(X.shape) if isinstance(X, torch.Tensor) else type(X)}")
    M, d = X.shape
    if M < 1 or d < 1:
        raise ValueError(f"X must have at least one sample and one feature, got {(M, d)}")
    if not bool(torch.isfinite(X).all()):
        raise ValueError("X contains NaN or inf")
    n = d if block_size is None else int(block_size)
    if n < 1 or d % n:
        raise ValueError(f"block_size={block_size} must divide the weight dimension d={d}")
    if weights is None:
        weights = torch.ones(M, dtype=X.dtype, device=X.device)
    weights = torch.as_tensor(weights, dtype=X.dtype, device=X.device)
    squeeze = weights.ndim == 1
    weights = weights[None] if squeeze else weights
    if weights.ndim != 2 or weights.shape[1] != M:
        raise ValueError(f"weights must be (M,) or (K, M) with M={M}, got "
                         f"{tuple(weights.shape)}")
    if not bool(torch.isfinite(weights).all()) or bool((weights < 0).any()):
        raise ValueError("weights must be finite and >= 0")
    if bool((weights.sum(-1) <= 0).any()):
        raise ValueError("every row of weights needs a positive sum (a component with "
                         "no responsibility has no covariance)")
    return weights, n, squeeze


def effective_sample_size(weights: torch.Tensor) -> torch.Tensor:
    """Kish's effective sample size ``(sum w)^2 / sum w^2``.

    Args:
        weights: ``(..., M)`` non-negative sample weights (responsibilities).

    Returns:
        ``(...,)``; ``M`` for unit weights.
    """
    return weights.sum(-1).pow(2) / weights.pow(2).sum(-1)


def weighted_covariance(X: torch.Tensor, weights: torch.Tensor):
    """Weighted mean and (maximum-likelihood, ``1/sum w``) covariance: eq. (14-15) of one
    component with its responsibilities, without a regularizer.

    Args:
        X: ``(M, d)`` samples (weight vectors).
        weights: ``(K, M)`` non-negative weights, each row with a positive sum.

    Returns:
        ``(means (K, d), covariances (K, d, d), centered (K, M, d))``.
    """
    a = weights / weights.sum(-1, keepdim=True)                      # (K, M)
    means = a @ X                                                    # (K, d)
    centered = X[None] - means[:, None]                              # (K, M, d)
    cov = torch.einsum("km,kmd,kme->kde", a, centered, centered)
    return means, symmetrize(cov), centered


def per_dof_target(S: torch.Tensor, block_size: int) -> torch.Tensor:
    """The per-DoF diagonal target ``blockdiag(mu_j I_N)``, ``mu_j = tr(S_jj) / N``.

    Args:
        S: ``(..., d, d)`` covariances, ``d = D * N`` (DoF-major, eq. 8).
        block_size: N, the weights per DoF (``d``: one block, scikit-learn's ``mu I``).

    Returns:
        ``(..., d)``: the target's diagonal (it is diagonal).
    """
    d = S.shape[-1]
    diag = S.diagonal(dim1=-2, dim2=-1)
    mu = diag.reshape(*diag.shape[:-1], d // block_size, block_size).mean(-1)
    return mu.repeat_interleave(block_size, dim=-1)


def shrink_toward_target(S: torch.Tensor, intensity: torch.Tensor,
                         block_size: int) -> torch.Tensor:
    """``(1 - rho) S + rho T`` with the per-DoF target :func:`per_dof_target`.

    Args:
        S: ``(..., K, d, d)`` covariances.
        intensity: ``(K,)`` (or broadcastable to ``S.shape[:-2]``) intensities in [0, 1].
        block_size: N.

    Returns:
        ``(..., K, d, d)``, a new tensor.
    """
    rho = torch.as_tensor(intensity, dtype=S.dtype, device=S.device)
    out = (1.0 - rho)[..., None, None] * S
    out.diagonal(dim1=-2, dim2=-1).add_(rho[..., None] * per_dof_target(S, block_size))
    return out


def shrinkage_intensity(X: torch.Tensor, weights: torch.Tensor | None = None,
                        block_size: int | None = None,
                        method: str = "ledoit_wolf") -> torch.Tensor:
    """The Ledoit-Wolf or OAS intensity of weighted samples (see the module docstring).

    Args:
        X: ``(M, d)`` samples (weight vectors of the demos).
        weights: ``(M,)`` or ``(K, M)`` responsibilities (None: unit weights).
        block_size: N, the weights per DoF of the per-DoF target (None: ``d``, one block,
            scikit-learn's ``mu I``).
        method: ``"ledoit_wolf"`` (Ledoit & Wolf 2004) or ``"oas"`` (Chen et al. 2010).

    Returns:
        ``(K,)`` (or ``()`` for ``(M,)`` / None weights) intensities in [0, 1]; 0 when
        ``d == 1`` (scikit-learn's convention: shrinkage changes nothing).

    Raises:
        ValueError: for a bad shape, NaN, negative weights or an unknown method.
    """
    return analytic_shrinkage(X, weights, block_size, method)[0]


def analytic_shrinkage(X: torch.Tensor, weights: torch.Tensor | None = None,
                       block_size: int | None = None, method: str = "ledoit_wolf"):
    """Intensity and shrunk covariance of weighted samples (Ledoit & Wolf 2004 / OAS,
    Chen et al. 2010) toward the per-DoF diagonal target.

    Args:
        X: ``(M, d)`` samples.
        weights: ``(M,)`` or ``(K, M)`` non-negative weights (None: unit weights).
        block_size: N weights per DoF (None: one block of ``d``).
        method: ``"ledoit_wolf"`` or ``"oas"``.

    Returns:
        ``(intensity (K,), shrunk covariance (K, d, d))``, without the K dim for ``(M,)``
        or None weights. With unit weights and one block they equal
        ``sklearn.covariance.LedoitWolf().fit(X).shrinkage_`` / ``.covariance_`` (or
        ``OAS``).
    """
    if method not in SHRINKAGE_METHODS:
        raise ValueError(f"method must be one of {SHRINKAGE_METHODS}, got {method!r}")
    weights, N, squeeze = _check(X, weights, block_size)
    d = X.shape[1]
    _, S, centered = weighted_covariance(X, weights)
    a = weights / weights.sum(-1, keepdim=True)
    n_eff = 1.0 / a.pow(2).sum(-1)                                   # (K,)
    target = per_dof_target(S, N)                                    # (K, d)
    S2 = S.pow(2).sum((-1, -2))                                      # ||S||_F^2
    dist2 = (S2 - 2 * (S.diagonal(dim1=-2, dim2=-1) * target).sum(-1)
             + target.pow(2).sum(-1)).clamp_min(0)                   # ||S - T||_F^2
    if method == "ledoit_wolf":
        # b^2 = (1/p)(1/n_eff) sum_i a_i ||x_i x_i^T - S||^2, with
        # sum_i a_i ||x_i x_i^T - S||^2 = sum_i a_i ||x_i||^4 - ||S||^2 (Lemma 3.3)
        fourth = (a * centered.pow(2).sum(-1).pow(2)).sum(-1)
        beta = ((fourth - S2) / n_eff).clamp_min(0) / d
        delta = dist2 / d
        rho = torch.where(delta > 0, torch.minimum(beta, delta) / delta.clamp_min(
            torch.finfo(X.dtype).tiny), torch.zeros_like(delta))
    else:
        trace = S.diagonal(dim1=-2, dim2=-1).sum(-1)
        den = (n_eff + 1) * dist2
        rho = torch.where(den > 0, ((S2 + trace.pow(2)) / den.clamp_min(
            torch.finfo(X.dtype).tiny)).clamp_max(1.0), torch.ones_like(den))
    if d == 1:
        rho = torch.zeros_like(rho)
    shrunk = shrink_toward_target(S, rho, N)
    shrunk = symmetrize(shrunk)
    return (rho[0], shrunk[0]) if squeeze else (rho, shrunk)


@dataclasses.dataclass
class AnalyticShrinkage:
    """The M-step structure ``S_k -> (1 - rho_k) S_k + rho_k T(S_k)`` with fixed
    per-component intensities (a callable ``shrink`` of
    :func:`~torchpromp.core.mixture.estimate_gaussian_parameters`).

    Attributes:
        intensity: ``(K,)`` intensities in [0, 1], one per mixture component.
        block_size: N weights per DoF of the per-DoF target.
    """

    intensity: torch.Tensor
    block_size: int

    def __call__(self, cov: torch.Tensor) -> torch.Tensor:
        """Shrink ``(..., K, d, d)`` component covariances; returns the same shape."""
        return shrink_toward_target(cov, self.intensity.to(cov), self.block_size)
