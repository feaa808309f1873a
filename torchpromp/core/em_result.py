"""The result of an EM fit and what is done to it after the iterations (Sect. 3.3.1).

:class:`EMResult` holds B fitted mixtures; :func:`dense_parameters` forms the ``d x d``
covariances of a fit that iterated in the span of the demos (eq. 13-15),
:func:`best_restart` keeps each problem's best restart, :func:`pooled_result` gives the
fitted components the pooled-covariance prior, and :func:`final_log_resp` returns the
demos' log-responsibilities (eq. 12). The iterations are :mod:`torchpromp.core.em`.

Shapes: ``B`` independent problems, ``M`` demos, ``K`` components, ``d = D * N``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from .linalg import symmetrize_
from .mixture import covariance_cholesky, e_step, estimate_gaussian_parameters, pool_covariances
from .threads import sized_threads

__all__ = ["EMResult", "best_restart", "dense_parameters", "final_log_resp", "pooled_result"]


@dataclass
class EMResult:
    """Fitted parameters of B independent mixtures (shapes with the batch dim B)."""

    weights: torch.Tensor       # (B, K)
    means: torch.Tensor         # (B, K, d)
    covariances: torch.Tensor   # (B, K, d, d)
    chol: torch.Tensor          # (B, K, d, d)
    converged: torch.Tensor     # (B,) bool
    n_iter: torch.Tensor        # (B,) long
    lower_bound: torch.Tensor   # (B,) mean log-likelihood at the last iteration
    lower_bounds: torch.Tensor  # (B, max_iter) history, NaN after convergence
    #: (B, M, K) responsibilities of the last M-step while ``covariances`` and ``chol`` are
    #: not formed yet (a fit in the span of the demos, see :func:`dense_parameters`)
    resp: torch.Tensor | None = None
    #: (B, M, K) log-responsibilities of every demo under the returned parameters (the
    #: E-step, eq. 12, on them) where the fit formed them cheaply (in the span of the
    #: demos); None: :func:`final_log_resp` computes them from ``chol``
    log_resp: torch.Tensor | None = None

    def select(self, index) -> EMResult:
        """The problems ``index`` (an int, slice or index tensor) of every field."""
        if isinstance(index, int):
            index = slice(index, index + 1)
        return EMResult(*(None if getattr(self, f.name) is None else getattr(self, f.name)[index]
                          for f in fields(self)))



@sized_threads(lambda res, X, *a, **kw: X.numel() * X.shape[-1] * (
    1 if res.resp is None else res.resp.shape[-1]))
def dense_parameters(res: EMResult, X, mask, reg, pooling: float = 0.0,
                     shrink=None, cholesky: bool = True) -> EMResult:
    """Form the means, ``d x d`` covariances and their Cholesky factors of a result that
    holds the responsibilities of its last M-step (eq. 13-15, as the dense loop).

    Args:
        res: :class:`EMResult` with ``resp`` ``(B, M, K)`` (else returned unchanged).
        X: ``(B, M, d)`` weight vectors.
        mask: ``(B, M)`` sample weights.
        reg: ``(B, d)`` diagonal regularizer.
        pooling: strength of :func:`pool_covariances`.
        shrink: the M-step's cross-DoF factor (None: full covariances).
        cholesky: also factor the covariances (``chol``); False leaves ``chol`` None for a
            caller that needs only the parameters and ``log_resp``.

    Returns:
        :class:`EMResult` with every parameter formed and ``resp`` None.
    """
    if res.resp is None:
        return res
    nk, means, cov = estimate_gaussian_parameters(X, res.resp, mask, reg, shrink=shrink,
                                                  symmetric=False)
    cov = pool_covariances(cov, nk, pooling)
    chol = covariance_cholesky(cov, nk) if cholesky else None
    return EMResult(nk / nk.sum(-1, keepdim=True), means, symmetrize_(cov), chol, res.converged,
                    res.n_iter, res.lower_bound, res.lower_bounds, None, res.log_resp)


def pooled_result(res: EMResult, n_demos: torch.Tensor, strength: float) -> EMResult:
    """A fitted result with its covariances shrunk toward their pooled within-component
    covariance (:func:`pool_covariances`, ``strength`` pseudo-demos), after EM.

    The pooled prior is applied to the mixture that recognition and conditioning use
    (regularized discriminant analysis, Friedman 1989), not inside the EM iterations:
    there a small component's broadened covariance lets its neighbours take its last
    demos (the component empties). ``log_resp`` stays that of the EM's own last E-step.

    Args:
        res: :class:`EMResult` with formed covariances (``resp`` None); its covariances
            are overwritten (no second ``(B, K, d, d)`` tensor; use the result returned).
        n_demos: ``(B,)`` number of (masked) demos of each problem.
        strength: pseudo-demos of the pooled prior (0: ``res`` unchanged).

    Returns:
        :class:`EMResult`; ``chol`` refactored when it was formed.
    """
    if float(strength) == 0.0 or res.covariances.shape[1] == 1:
        return res
    nk = res.weights * n_demos.to(res.weights.dtype)[:, None]
    cov = pool_covariances(res.covariances, nk, strength, inplace=True)
    chol = None if res.chol is None else covariance_cholesky(cov, nk)
    return EMResult(res.weights, res.means, cov, chol, res.converged, res.n_iter,
                    res.lower_bound, res.lower_bounds, None, res.log_resp)


def final_log_resp(res: EMResult, X, mask) -> torch.Tensor:
    """``(B, M, K)`` log-responsibilities of the demos under a result's parameters (eq. 12):
    ``res.log_resp`` where the fit formed them, else an E-step with ``res.chol``.

    Args:
        res: :class:`EMResult`.
        X: ``(B, M, d)`` weight vectors.
        mask: ``(B, M)`` sample weights.
    """
    if res.log_resp is not None:
        return res.log_resp
    return e_step(X, res.weights, res.means, res.chol, mask)[1]


def best_restart(res: EMResult, B: int, n_init: int) -> EMResult:
    """Keep, per problem, the restart with the largest lower bound (the first on ties).

    Lower bounds within ``1e-9`` (relative) of the largest are ties: restarts that found
    the same solution with their components in another order differ only by rounding, and
    the first of them is kept, so that rescaling a DoF does not permute the components."""
    if n_init == 1:
        return res
    lbs = res.lower_bound.reshape(B, n_init)
    top = lbs.max(-1, keepdim=True).values
    tie = lbs >= top - 1e-9 * top.abs().clamp_min(1.0)
    first = torch.arange(n_init, 0, -1, device=lbs.device)             # larger = earlier
    best = torch.arange(B, device=lbs.device) * n_init + (tie * first).argmax(-1)
    return res.select(best)
