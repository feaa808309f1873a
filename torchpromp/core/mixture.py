"""EM for a Gaussian mixture over weight vectors (Sect. 3.3.1, eq. 11-15), batched.

Pure functions in the style of scikit-learn's ``_gaussian_mixture.py``. Every function takes a leading batch dimension ``B``
(independent problems: ``n_init`` restarts, LOOCV folds) and a ``mask`` ``(B, M)`` of
sample weights in {0, 1} so that B subsets of one data set are fitted in one call.

Sufficient statistics are formed as sums over demos, which a ``reduce`` callable (an
all-reduce across processes; identity by default) turns into global sums. The driver that
iterates these steps is :mod:`torchpromp.core.em`; the k-means++ initialization is
:mod:`torchpromp.core.kmeans`. The covariance
is a second, centred pass with the *final* means of the iteration, never ``E[ww^T] - mu mu^T``
(catastrophic cancellation) and never a mean taken mid-pass.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from .exceptions import ComponentCollapseError
from .linalg import (
    NotPositiveDefiniteError,
    cholesky,
    gaussian_log_density,
    log_det_from_cholesky,
    symmetrize_,
)

Reduce = Callable[[torch.Tensor], torch.Tensor]


def identity(x: torch.Tensor) -> torch.Tensor:
    """The ``reduce`` of a single process: no all-reduce."""
    return x


#: memory budget [bytes] of one chunk of demos' ``(B, K, m, d)`` differences in the E- and
#: M-steps: 48,000 demos stream through in bounded memory (sums are additive over chunks)
CHUNK_BYTES = 32 * 2 ** 20


def demo_chunks(row_numbers: int, M: int, max_bytes: int | None = None) -> list:
    """Slices of ``range(M)`` with at most ``max_bytes`` (default :data:`CHUNK_BYTES`)
    of float64 per chunk, a demo costing ``row_numbers`` numbers; one slice when all fit
    (then the result is bit-identical to the unchunked computation)."""
    budget = CHUNK_BYTES if max_bytes is None else max_bytes
    m = max(1, int(budget // max(1, 8 * row_numbers)))
    return [slice(i, min(M, i + m)) for i in range(0, M, m)]


# --------------------------------------------------------------------------- E-step
def estimate_log_gaussian_prob(X: torch.Tensor, means: torch.Tensor,
                               chol: torch.Tensor) -> torch.Tensor:
    """``log N(w_i; mu_k, Sigma_k)`` for all demos and components.

    Args:
        X: ``(B, M, d)`` weight vectors. means: ``(B, K, d)``. chol: ``(B, K, d, d)``
            lower Cholesky factors of the covariances.

    Returns:
        ``(B, M, K)`` log-densities.
    """
    B, M, d = X.shape
    maha = []
    for s in demo_chunks(B * means.shape[1] * d, M):                   # bounded memory
        diff = X[:, None, s, :] - means[:, :, None, :]                 # (B, K, m, d)
        z = torch.linalg.solve_triangular(chol, diff.transpose(-1, -2), upper=False)
        maha.append(z.pow(2).sum(-2))                                    # (B, K, m)
    maha = maha[0] if len(maha) == 1 else torch.cat(maha, -1)
    logdet = log_det_from_cholesky(chol)                                 # (B, K)
    return gaussian_log_density(maha, logdet[..., None], d).transpose(-1, -2)


def e_step(X, weights, means, chol, mask, reduce: Reduce = identity):
    """Responsibilities (eq. 12) by log-sum-exp and the mean log-likelihood.

    Args:
        X ``(B, M, d)``; weights ``(B, K)``; means ``(B, K, d)``; chol ``(B, K, d, d)``;
        mask ``(B, M)`` sample weights.

    Returns:
        ``(mean_log_likelihood (B,), log_resp (B, M, K))``; the mean is over the masked
        demos (of all processes when ``reduce`` all-reduces).
    """
    return responsibilities(estimate_log_gaussian_prob(X, means, chol), weights, mask, reduce)


def responsibilities(log_prob, weights, mask, reduce: Reduce = identity):
    """The E-step (eq. 12) from the component densities.

    Args:
        log_prob: ``(B, M, K)`` ``log N(w_i; mu_k, Sigma_k)``.
        weights: ``(B, K)`` mixture weights.
        mask: ``(B, M)`` sample weights.
        reduce: all-reduce of the sums across processes.

    Returns:
        ``(mean_log_likelihood (B,), log_resp (B, M, K))`` as :func:`e_step`.
    """
    weighted = log_prob + torch.log(weights)[:, None, :]
    log_norm = torch.logsumexp(weighted, dim=-1)                         # (B, M)
    log_resp = weighted - log_norm[..., None]
    total = reduce(torch.stack([(log_norm * mask).sum(-1), mask.sum(-1)], -1))
    return total[..., 0] / total[..., 1], log_resp


# --------------------------------------------------------------------------- M-step
def coupling_factor(shrinkage, n_dofs: int, n_basis: int, dtype=torch.float64,
                    device=None) -> torch.Tensor:
    """Elementwise factor that shrinks the cross-DoF blocks of a covariance.

    ``(1 - s) * Sigma + s * blockdiag(Sigma)``: entries within a DoF's N x N block keep
    factor 1, entries coupling two different DoFs get ``1 - s`` (a convex combination of
    PSD matrices, so PSD). ``s = 0`` is the full covariance, ``s = 1`` the per-DoF
    ``"diag"`` type (no coupling between DoFs).

    Args:
        shrinkage: ``s`` in [0, 1], a float or ``(B,)``.
        n_dofs: D.
        n_basis: N.
        dtype: dtype of the result.
        device: device of the result.

    Returns:
        ``(d, d)`` or ``(B, d, d)``, ``d = D * N``.
    """
    s = torch.as_tensor(shrinkage, dtype=dtype, device=device)
    dof = torch.arange(n_dofs * n_basis, device=device) // n_basis
    same = (dof[:, None] == dof[None, :]).to(dtype)
    return same + (1.0 - s[..., None, None]) * (1.0 - same)


def estimate_weights_means(X, resp, mask, reduce: Reduce = identity):
    """Effective counts and means of the M-step (eq. 13-14).

    Args:
        X: ``(B, M, d)`` weight vectors.
        resp: ``(B, M, K)`` responsibilities.
        mask: ``(B, M)`` sample weights.
        reduce: all-reduce of the sums across processes.

    Returns:
        ``(nk (B, K), means (B, K, d))``; ``nk`` includes scikit-learn's ``10 * eps``.
    """
    r = resp * mask[..., None]
    first = reduce(torch.cat([r.sum(1)[..., None], torch.einsum("bmk,bmd->bkd", r, X)], -1))
    nk = first[..., 0] + 10 * torch.finfo(X.dtype).eps
    return nk, first[..., 1:] / nk[..., None]


def estimate_gaussian_parameters(X, resp, mask, reg, reduce: Reduce = identity,
                                 shrink: torch.Tensor | None = None, symmetric: bool = True):
    """M-step (eq. 13-15) with ``reg`` added to every covariance diagonal.

    Args:
        X: ``(B, M, d)`` weight vectors.
        resp: ``(B, M, K)`` responsibilities.
        mask: ``(B, M)`` sample weights.
        reg: ``(B, d)`` diagonal regularizer (scikit-learn's ``reg_covar``, per dimension).
        reduce: all-reduce of the sums across processes.
        shrink: optional ``(d, d)`` or ``(B, d, d)`` elementwise factor of the scatter
            (:func:`coupling_factor`), or a callable ``(B, K, d, d) -> (B, K, d, d)`` that
            structures the scatter (:class:`~torchpromp.core.factor.LowRankStructure`);
            None keeps the full covariance.
        symmetric: symmetrize the covariances (a pass over ``(B, K, d, d)``); the EM loop
            passes False, as its Cholesky factors read only the lower triangle, and
            symmetrizes once at the end.

    Returns:
        ``(nk (B, K), means (B, K, d), covariances (B, K, d, d))``. ``nk`` includes the
        ``10 * eps`` scikit-learn adds so that an empty component does not divide by zero.
    """
    r = resp * mask[..., None]
    nk, means = estimate_weights_means(X, resp, mask, reduce)
    scatter = None
    for s in demo_chunks(X.shape[0] * means.shape[1] * X.shape[-1], X.shape[1]):
        diff = X[:, None, s, :] - means[:, :, None, :]                   # (B, K, m, d)
        part = torch.einsum("bmk,bkmd,bkme->bkde", r[:, s], diff, diff)
        scatter = part if scatter is None else scatter.add_(part)
    scatter = reduce(scatter)
    cov = scatter.div_(nk[..., None, None])          # the sums are a temporary: in place
    # in place on the (B, K, d, d) temporaries: at 48 folds x 200 dims each pass is ~50 MB
    if callable(shrink):              # a low-rank structure (torchpromp.core.factor)
        cov = shrink(cov)
    elif shrink is not None:
        cov.mul_(shrink if shrink.ndim == 2 else shrink[:, None])
    if symmetric:
        cov = symmetrize_(cov)
    cov.diagonal(dim1=-2, dim2=-1).add_(reg[:, None])
    return nk, means, cov


def covariance_cholesky(cov: torch.Tensor, nk: torch.Tensor | None = None) -> torch.Tensor:
    """Cholesky factors ``(B, K, d, d)``; a singular component raises
    :class:`ComponentCollapseError` naming it (and its effective number of demos)."""
    try:
        return cholesky(cov, what="component covariance", max_tries=0)
    except NotPositiveDefiniteError:
        _, info = torch.linalg.cholesky_ex(cov)
        b, k = (info > 0).nonzero()[0].tolist()
        n = "" if nk is None else f" (effective number of demos {nk[b, k].item():.3g})"
        raise ComponentCollapseError(
            f"mixture component {k} (batch {b}) collapsed: its covariance is singular{n}. "
            "Use reg_covar > 0, fewer components, or more demonstrations.") from None


def pool_covariances(cov: torch.Tensor, nk: torch.Tensor, strength: float,
                     inplace: bool = False) -> torch.Tensor:
    """Shrink each component's covariance toward the pooled within-component covariance.

    ``Sigma_k <- (n_k Sigma_k + s Sigma_pool) / (n_k + s)`` with
    ``Sigma_pool = sum_j n_j Sigma_j / sum_j n_j``: the pooled covariance acts as ``s``
    pseudo-demos of a conjugate prior on each component (regularized discriminant
    analysis, Friedman 1989; Fraley & Raftery 2007 for mixtures). A component fitted to
    few demos (``n_k`` much below ``d``) has a sample covariance of rank ``n_k - 1``: in the
    other directions only ``reg`` remains, so any new demo looks improbable under it and an
    unrelated larger component wins recognition (eq. 20). Pooling gives those directions
    the spread the other components show; a component with many demos keeps its own
    estimate. Convex combinations keep the diagonal ``reg`` and any elementwise cross-DoF
    factor of the M-step. ``s = 0`` returns ``cov`` unchanged (scikit-learn's M-step).

    Args:
        cov: ``(B, K, d, d)`` M-step covariances (eq. 15, ``reg`` included); only the lower
            triangle needs to be valid.
        nk: ``(B, K)`` effective demo counts.
        strength: ``s >= 0``, the prior's weight in demos.
        inplace: overwrite ``cov`` (one pass over it, no new ``(B, K, d, d)`` memory: for
            the 48 x K fold covariances of a LOOCV that is most of the cost).

    Returns:
        ``(B, K, d, d)`` (``cov`` itself when ``inplace``).
    """
    s = float(strength)
    if s < 0 or not math.isfinite(s):
        raise ValueError(f"pooling strength must be a finite number >= 0, got {strength}")
    if s == 0.0 or cov.shape[1] == 1:
        return cov
    pooled = torch.einsum("bk,bkde->bde", nk, cov) / nk.sum(-1)[:, None, None]
    to_pool = (s / (nk + s))[..., None, None]                  # 1 - n_k / (n_k + s)
    if inplace:
        return cov.lerp_(pooled[:, None], to_pool)
    return torch.lerp(cov, pooled[:, None], to_pool)
