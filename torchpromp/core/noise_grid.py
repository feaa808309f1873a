"""Conditioning at a whole grid of observation-noise scales from one eigendecomposition.

The auto-regularization (:mod:`torchpromp.model.selection`) scores the same observations
under many observation noises ``v * Sigma_y`` (``Sigma_y = diag(w)``). Conditioning
(eq. 5, 18, 19) needs ``S(v)^{-1}`` and ``log det S(v)`` of the innovation covariance
``S(v) = H Sigma H^T + v diag(w)``; with ``W^{-1/2} H Sigma H^T W^{-1/2} = U diag(lambda)
U^T``,

    S(v)^{-1} = W^{-1/2} U diag(1 / (lambda + v)) U^T W^{-1/2},
    log det S(v) = sum log(lambda + v) + sum log w,

so one symmetric eigendecomposition gives every ``v`` in ``O(m)`` per output instead of
one Cholesky factorization and one triangular solve per ``v``
(:func:`noise_grid_factor`; :func:`condition_noise_grid` composes its pieces).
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


@dataclass
class NoiseGridFactor:
    """The whitened eigendecomposition of ``H Sigma H^T`` (:func:`noise_grid_factor`).

    Attributes:
        lam: ``(..., m)`` eigenvalues ``lambda`` (>= 0) of ``W^{-1/2} H Sigma H^T W^{-1/2}``.
        U: ``(..., m, m)`` its eigenvectors.
        s: ``(m,)`` or ``(..., m)`` ``w^{-1/2}`` (1 at missing entries).
        log_w: ``()`` or ``(...)`` ``sum log w`` over the m entries.
        n_obs: ``(...)`` observed entries per query.
        n_missing: ``(...)`` missing entries per query (``m - n_obs``).
    """

    lam: torch.Tensor
    U: torch.Tensor
    s: torch.Tensor
    log_w: torch.Tensor
    n_obs: torch.Tensor
    n_missing: torch.Tensor

    def rotate(self, x: torch.Tensor) -> torch.Tensor:
        """``U^T W^{-1/2} x``: ``(..., m)`` -> ``(..., m)``."""
        # U^T (s r) as a contraction: a decomposition shared by queries (a size-1 batch dim
        # of A against the queries' dim of r) is not expanded per query
        return torch.einsum("...ji,...j->...i", self.U, self.s * x)

    def rotate_columns(self, X: torch.Tensor) -> torch.Tensor:
        """``U^T W^{-1/2} X``: ``(..., m, f)`` -> ``(..., m, f)``."""
        return torch.einsum("...ji,...jf->...if", self.U, self.s.unsqueeze(-1) * X)

    def inverse(self, v: torch.Tensor) -> torch.Tensor:
        """``1 / (lambda + v)``: v ``(G,)`` -> ``(G, ..., m)``, the eigenvalues of the
        whitened ``S(v)^{-1}``."""
        return 1.0 / (self.lam + v.reshape(-1, *([1] * self.lam.ndim)))

    def log_likelihood(self, rt: torch.Tensor, v: torch.Tensor,
                       inv: torch.Tensor) -> torch.Tensor:
        """``log N(y*; H mu, S(v))`` (eq. 18) per scale.

        Args:
            rt: ``(..., m)`` rotated innovations ``U^T W^{-1/2} (y* - H mu)``
                (:meth:`rotate`).
            v: ``(G,)`` scales.
            inv: ``(G, ..., m)`` :meth:`inverse` of ``v``.

        Returns:
            ``(G, ...)``.
        """
        lam = self.lam
        nb = max(lam.ndim - 1, self.n_missing.ndim)         # batch dims (A may have more)
        vv = v.reshape(-1, *([1] * lam.ndim))
        logdet = ((lam + vv).log().sum(-1) + self.log_w
                  - self.n_missing * v.reshape(-1, *([1] * nb)).log())
        return -0.5 * ((rt.pow(2) * inv).sum(-1) + logdet + self.n_obs * LOG_2PI)


def noise_scales(scales, like: torch.Tensor) -> torch.Tensor:
    """``(G,)`` noise multiples ``v`` as a tensor of ``like``'s dtype and device.

    Raises:
        ValueError: a scale is not positive and finite (or there are none).
    """
    v = torch.as_tensor(scales, dtype=like.dtype, device=like.device).reshape(-1)
    if v.numel() == 0 or not bool(torch.isfinite(v).all() & (v > 0).all()):
        raise ValueError(f"scales: expected positive finite noise multiples, got "
                         f"{v.tolist()}")
    return v


def noise_grid_factor(A: torch.Tensor, noise: torch.Tensor,
                      mask: torch.Tensor) -> NoiseGridFactor:
    """Eigendecomposition of the whitened ``H Sigma H^T`` shared by all noise scales.

    Args:
        A: ``(..., m, m)`` ``H Sigma H^T`` with zero rows and columns at missing entries.
        noise: ``(m,)`` or ``(..., m)`` unit noise variances ``w`` (positive where
            observed).
        mask: ``(..., m)`` bool, True where an entry is observed.

    Returns:
        :class:`NoiseGridFactor`.

    Raises:
        ValueError: an observed entry's noise is not positive.
    """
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
    n_obs = mask.to(A.dtype).sum(-1)
    return NoiseGridFactor(lam, U, s, w.log().sum(-1), n_obs, mask.shape[-1] - n_obs)


def grid_gain(inv: torch.Tensor, rt: torch.Tensor, Xt: torch.Tensor) -> torch.Tensor:
    """``X^T S(v)^{-1} r`` (eq. 5 mapped to the outputs) per scale: inv ``(G, ..., m)``,
    rt ``(..., m)`` (:meth:`NoiseGridFactor.rotate`), Xt ``(..., m, f)``
    (:meth:`NoiseGridFactor.rotate_columns`) -> ``(G, ..., f)``."""
    return torch.einsum("g...m,...mf->g...f", inv * rt, Xt)


def grid_reduction(inv: torch.Tensor, Xt: torch.Tensor) -> torch.Tensor:
    """``diag(X^T S(v)^{-1} X)`` (eq. 5, 19) per scale: inv ``(G, ..., m)``, Xt
    ``(..., m, f)`` -> ``(G, ..., f)``."""
    return torch.einsum("g...m,...mf->g...f", inv, Xt.pow(2))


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
    v = noise_scales(scales, A)
    fac = noise_grid_factor(A, noise, mask)
    rt, Xt, inv = fac.rotate(r), fac.rotate_columns(X), fac.inverse(v)
    return NoiseGridConditioned(fac.log_likelihood(rt, v, inv), grid_gain(inv, rt, Xt),
                                grid_reduction(inv, Xt))


__all__ = ["NoiseGridConditioned", "NoiseGridFactor", "condition_noise_grid", "grid_gain",
           "grid_reduction", "noise_grid_factor", "noise_scales"]
