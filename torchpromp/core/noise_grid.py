"""Conditioning at a whole grid of observation-noise scales from one eigendecomposition.

The auto-regularization (:mod:`torchpromp.model.selection`) scores the same observations
under many observation noises ``v * Sigma_y`` (``Sigma_y = diag(w)``). Conditioning
(eq. 5, 18, 19) needs ``S(v)^{-1}`` and ``log det S(v)`` of the innovation covariance
``S(v) = H Sigma H^T + v diag(w)``; with ``W^{-1/2} H Sigma H^T W^{-1/2} = U diag(lambda)
U^T``,

    S(v)^{-1} = W^{-1/2} U diag(1 / (lambda + v)) U^T W^{-1/2},
    log det S(v) = sum log(lambda + v) + sum log w,

so one symmetric eigendecomposition gives every ``v`` in ``O(m)`` per output instead of
one Cholesky factorization and one triangular solve per ``v``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .linalg import LOG_2PI, symmetrize


@dataclass
class NoiseGridConditioned:
    """Result of :func:`condition_noise_grid` (``G`` noise scales, batch ``...``).

    Attributes:
        log_likelihood: ``(G, ...)`` ``log N(y*; H mu, S(v))`` (eq. 18) per scale.
        gain: ``(G, ..., f)`` posterior minus prior mean of the f outputs,
            ``X^T S(v)^{-1} (y* - H mu)`` (eq. 5 mapped to the outputs).
        reduction: ``(G, ..., f)`` prior minus posterior variance of the f outputs,
            ``diag(X^T S(v)^{-1} X)`` (eq. 5, 19).
    """

    log_likelihood: torch.Tensor
    gain: torch.Tensor
    reduction: torch.Tensor


def condition_noise_grid(A: torch.Tensor, X: torch.Tensor, r: torch.Tensor,
                         noise: torch.Tensor, mask: torch.Tensor,
                         scales) -> NoiseGridConditioned:
    """Condition a Gaussian on observations ``y*`` at every noise scale in ``scales``.

    Args:
        A: ``(..., m, m)`` ``H Sigma H^T`` of the m entries, with zero rows and columns at
            missing entries (``H``'s rows are zero there, as in
            :func:`~torchpromp.core.conditioning.condition_gaussians`).
        X: ``(..., m, f)`` ``H Sigma B^T``: the prior covariance between the entries and f
            linear outputs ``B w`` (e.g. trajectory points of the inferred DoFs); zero rows
            at missing entries.
        r: ``(..., m)`` innovations ``y* - H mu`` (0 at missing entries).
        noise: ``(m,)`` or ``(..., m)`` unit noise variances ``w`` of the entries (positive
            where observed).
        mask: ``(..., m)`` bool, True where an entry is observed.
        scales: ``(G,)`` positive noise multiples ``v``.

    Missing entries are conditioned on as in ``condition_gaussians`` (absent): they neither
    change the posterior nor the log-likelihood. Batch dims broadcast: ``A`` and ``X``
    shared by queries that differ only in ``r`` (the same observation phases, nothing
    missing) are decomposed once.

    Returns:
        :class:`NoiseGridConditioned`.

    Raises:
        ValueError: a scale is not positive and finite, or an observed entry's noise is not
            positive.
    """
    v = torch.as_tensor(scales, dtype=A.dtype, device=A.device).reshape(-1)
    if v.numel() == 0 or not bool(torch.isfinite(v).all() & (v > 0).all()):
        raise ValueError(f"scales: expected positive finite noise multiples, got "
                         f"{v.tolist()}")
    if bool(mask.all()):                       # keep a shared noise shared (no expansion)
        w = noise.to(A.dtype)
    else:
        w = torch.where(mask, noise.to(A.dtype).expand(mask.shape),
                        torch.ones((), dtype=A.dtype, device=A.device))
    if not bool((w > 0).all()):
        raise ValueError("noise: an observed entry has a non-positive noise variance")
    s = w.rsqrt()
    lam, U = torch.linalg.eigh(symmetrize(s[..., :, None] * A * s[..., None, :]))
    lam = lam.clamp_min(0.0)                             # rounding of a PSD matrix
    # U^T (s r) and U^T (s X) as contractions: a decomposition shared by queries (a size-1
    # batch dim of A against the queries' dim of r) is not expanded per query
    rt = torch.einsum("...ji,...j->...i", U, s * r)                        # (..., m)
    Xt = torch.einsum("...ji,...jf->...if", U, s.unsqueeze(-1) * X)        # (..., m, f)
    vv = v.reshape(-1, *([1] * lam.ndim))                                  # (G, 1.., 1)
    inv = 1.0 / (lam + vv)                                                 # (G, ..., m)
    n_obs = mask.to(A.dtype).sum(-1)
    n_missing = mask.shape[-1] - n_obs
    nb = max(lam.ndim - 1, n_missing.ndim)              # batch dims (A may have more)
    logdet = ((lam + vv).log().sum(-1) + w.log().sum(-1)
              - n_missing * v.reshape(-1, *([1] * nb)).log())
    ll = -0.5 * ((rt.pow(2) * inv).sum(-1) + logdet + n_obs * LOG_2PI)
    gain = torch.einsum("g...m,...mf->g...f", inv * rt, Xt)
    reduction = torch.einsum("g...m,...mf->g...f", inv, Xt.pow(2))
    return NoiseGridConditioned(ll, gain, reduction)


__all__ = ["NoiseGridConditioned", "condition_noise_grid"]
