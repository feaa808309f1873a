"""EM for a Gaussian mixture over weight vectors (Sect. 3.3.1, eq. 11-15), batched.

Pure functions in the style of scikit-learn's ``_gaussian_mixture.py``; the driver
:func:`fit_em` only orchestrates. Every function takes a leading batch dimension ``B``
(independent problems: ``n_init`` restarts, LOOCV folds) and a ``mask`` ``(B, M)`` of
sample weights in {0, 1} so that B subsets of one data set are fitted in one call.

Sufficient statistics are formed as sums over demos, which a ``reduce`` callable (an
all-reduce across processes; identity by default) turns into global sums. The covariance
is a second, centred pass with the *final* means of the iteration, never ``E[ww^T] - mu mu^T``
(catastrophic cancellation) and never a mean taken mid-pass.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from .linalg import NotPositiveDefiniteError, cholesky, symmetrize

Reduce = Callable[[torch.Tensor], torch.Tensor]


class ComponentCollapseError(RuntimeError):
    """A mixture component lost all its demos or its covariance became singular."""


def _identity(x: torch.Tensor) -> torch.Tensor:
    return x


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
    d = X.shape[-1]
    diff = X[:, None, :, :] - means[:, :, None, :]                     # (B, K, M, d)
    z = torch.linalg.solve_triangular(chol, diff.transpose(-1, -2), upper=False)
    maha = z.pow(2).sum(-2)                                              # (B, K, M)
    logdet = 2.0 * torch.log(chol.diagonal(dim1=-2, dim2=-1)).sum(-1)   # (B, K)
    return (-0.5 * (maha + logdet[..., None] + d * math.log(2 * math.pi))).transpose(-1, -2)


def e_step(X, weights, means, chol, mask, reduce: Reduce = _identity):
    """Responsibilities (eq. 12) by log-sum-exp and the mean log-likelihood.

    Args:
        X ``(B, M, d)``; weights ``(B, K)``; means ``(B, K, d)``; chol ``(B, K, d, d)``;
        mask ``(B, M)`` sample weights.

    Returns:
        ``(mean_log_likelihood (B,), log_resp (B, M, K))``; the mean is over the masked
        demos (of all processes when ``reduce`` all-reduces).
    """
    weighted = estimate_log_gaussian_prob(X, means, chol) + torch.log(weights)[:, None, :]
    log_norm = torch.logsumexp(weighted, dim=-1)                         # (B, M)
    log_resp = weighted - log_norm[..., None]
    total = reduce(torch.stack([(log_norm * mask).sum(-1), mask.sum(-1)], -1))
    return total[..., 0] / total[..., 1], log_resp


# --------------------------------------------------------------------------- M-step
def estimate_gaussian_parameters(X, resp, mask, reg, reduce: Reduce = _identity):
    """M-step (eq. 13-15) with ``reg`` added to every covariance diagonal.

    Args:
        X ``(B, M, d)``; resp ``(B, M, K)``; mask ``(B, M)``; reg ``(B, d)`` diagonal
        regularizer (scikit-learn's ``reg_covar``, per dimension).

    Returns:
        ``(nk (B, K), means (B, K, d), covariances (B, K, d, d))``. ``nk`` includes the
        ``10 * eps`` scikit-learn adds so that an empty component does not divide by zero.
    """
    r = resp * mask[..., None]
    first = reduce(torch.cat([r.sum(1)[..., None], torch.einsum("bmk,bmd->bkd", r, X)], -1))
    nk = first[..., 0] + 10 * torch.finfo(X.dtype).eps
    means = first[..., 1:] / nk[..., None]
    diff = X[:, None, :, :] - means[:, :, None, :]                       # (B, K, M, d)
    scatter = reduce(torch.einsum("bmk,bkmd,bkme->bkde", r, diff, diff))
    cov = scatter / nk[..., None, None]
    cov = symmetrize(cov) + torch.diag_embed(reg)[:, None]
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


# --------------------------------------------------------------------------- init
def kmeans_labels(X: torch.Tensor, n_clusters: int, generator: torch.Generator,
                  max_iter: int = 300) -> torch.Tensor:
    """k-means (greedy k-means++ seeding, then Lloyd iterations) on ``X`` ``(M, d)``.

    Returns:
        ``(M,)`` long cluster labels. Seeding samples with ``generator`` (CPU).
    """
    M = X.shape[0]
    n_local = 2 + int(math.log(n_clusters))
    X = X - X.mean(0)  # labels are translation invariant; d2 below cancels badly far from 0
    sq = X.pow(2).sum(-1)

    def d2(c):  # squared distances from all points to rows c: (len(c), M)
        return (sq[None] + c.pow(2).sum(-1)[:, None] - 2 * c @ X.T).clamp_min(0)

    first = int(torch.randint(M, (1,), generator=generator))
    centers = [X[first]]
    closest = d2(X[first][None])[0]
    for _ in range(1, n_clusters):
        pot = closest.sum()
        if pot <= 0:
            idx = torch.randint(M, (n_local,), generator=generator)
        else:
            u = torch.rand(n_local, generator=generator, dtype=X.dtype) * pot
            idx = torch.searchsorted(torch.cumsum(closest.cpu(), 0), u.cpu()).clamp_max(M - 1)
        cand = d2(X[idx.to(X.device)])                                  # (n_local, M)
        new_closest = torch.minimum(closest[None], cand)
        best = int(new_closest.sum(-1).argmin())
        centers.append(X[idx[best]])
        closest = new_closest[best]
    C = torch.stack(centers)
    labels = d2(C).argmin(0)
    for _ in range(max_iter):
        onehot = torch.nn.functional.one_hot(labels, n_clusters).to(X.dtype)
        counts = onehot.sum(0)
        newC = torch.where(counts[:, None] > 0, (onehot.T @ X) / counts.clamp_min(1)[:, None], C)
        new_labels = d2(newC).argmin(0)
        C = newC
        if torch.equal(new_labels, labels):
            break
        labels = new_labels
    return labels


# --------------------------------------------------------------------------- driver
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


def run_em(X, weights, means, cov, mask, reg, max_iter: int, tol: float,
           reduce: Reduce = _identity, callback=None) -> EMResult:
    """EM iterations from given initial parameters, the loop of scikit-learn's ``fit``.

    Each iteration: E-step (eq. 12) with the current parameters, M-step (eq. 13-15), and
    the lower bound is the E-step's mean log-likelihood; a problem stops when its change
    is below ``tol`` (its parameters then freeze while others continue).

    Args:
        X ``(B, M, d)``; weights ``(B, K)``; means ``(B, K, d)``; cov ``(B, K, d, d)``;
        mask ``(B, M)``; reg ``(B, d)``.
        callback: optional ``callback(iteration, lower_bound (B,), weights (B, K),
            log_resp (B, M, K))`` after each iteration.
    """
    B = X.shape[0]
    chol = covariance_cholesky(cov)
    active = torch.ones(B, dtype=torch.bool, device=X.device)
    converged = torch.zeros(B, dtype=torch.bool, device=X.device)
    n_iter = torch.zeros(B, dtype=torch.long, device=X.device)
    lb = torch.full((B,), -math.inf, dtype=X.dtype, device=X.device)
    history = torch.full((B, max(max_iter, 1)), math.nan, dtype=X.dtype, device=X.device)
    for it in range(max_iter):
        prev = lb
        lb_new, log_resp = e_step(X, weights, means, chol, mask, reduce)
        if not bool(torch.isfinite(lb_new[active]).all()):
            b = int((~torch.isfinite(lb_new) & active).nonzero()[0])
            raise ComponentCollapseError(
                f"EM (batch {b}, iteration {it + 1}): the log-likelihood is not finite; "
                "check the data for NaN/inf or increase reg_covar")
        nk, m_new, c_new = estimate_gaussian_parameters(X, log_resp.exp(), mask, reg, reduce)
        raw_nk = nk - 10 * torch.finfo(X.dtype).eps
        empty = (raw_nk < 1e-6) & active[:, None]
        if bool(empty.any()):
            b, k = empty.nonzero()[0].tolist()
            raise ComponentCollapseError(
                f"mixture component {k} (batch {b}) lost all its demonstrations at EM "
                f"iteration {it + 1} (effective count {raw_nk[b, k].item():.2e}); use fewer "
                "components or more demonstrations")
        ch_new = covariance_cholesky(c_new, nk)
        w_new = nk / nk.sum(-1, keepdim=True)
        a1, a2, a3 = active[:, None], active[:, None, None], active[:, None, None, None]
        weights = torch.where(a1, w_new, weights)
        means = torch.where(a2, m_new, means)
        cov = torch.where(a3, c_new, cov)
        chol = torch.where(a3, ch_new, chol)
        lb = torch.where(active, lb_new, lb)
        history[:, it] = torch.where(active, lb_new, history[:, it])
        n_iter = n_iter + active.long()
        done = active & ((lb - prev).abs() < tol)
        converged = converged | done
        active = active & ~done
        if callback is not None:
            callback(it + 1, lb, weights, log_resp)
        if not bool(active.any()):
            break
    return EMResult(weights, means, cov, chol, converged, n_iter, lb, history)


def initial_parameters(X, mask, n_components: int, reg, generator: torch.Generator,
                       n_init: int = 1):
    """k-means initial parameters for each of B problems and each of ``n_init`` restarts.

    Args:
        X ``(B, M, d)``; mask ``(B, M)``; reg ``(B, d)``.

    Returns:
        ``(weights (B*n_init, K), means (B*n_init, K, d), cov (B*n_init, K, d, d))``, problem
        b's restarts at rows ``b*n_init .. b*n_init + n_init - 1``.
    """
    B, M, _ = X.shape
    resps = []
    for b in range(B):
        keep = mask[b] > 0
        # k-means in the metric of reg (per-DoF relative under scaling="dof"), so that the
        # init, like the rest of EM, does not depend on the units of a DoF
        s = reg[b].sqrt()
        s = torch.where(s > 0, s, torch.ones_like(s))
        for _ in range(n_init):
            labels = kmeans_labels(X[b][keep] / s, n_components, generator)
            r = torch.zeros(M, n_components, dtype=X.dtype, device=X.device)
            r[keep] = torch.nn.functional.one_hot(labels, n_components).to(X.dtype)
            resps.append(r)
    resp = torch.stack(resps)
    Xr, mr, rr = (t.repeat_interleave(n_init, 0) for t in (X, mask, reg))
    nk, means, cov = estimate_gaussian_parameters(Xr, resp, mr, rr)
    return nk / mr.sum(-1, keepdim=True), means, cov


def fit_em(X, n_components: int, *, mask=None, reg=1e-6, max_iter: int = 100,
           tol: float = 1e-6, n_init: int = 1, generator: torch.Generator | None = None,
           init=None, reduce: Reduce = _identity, callback=None) -> EMResult:
    """Fit B Gaussian mixtures, keeping the best of ``n_init`` restarts for each.

    Args:
        X: ``(M, d)`` or ``(B, M, d)`` weight vectors.
        n_components: K.
        mask: ``(B, M)`` sample weights in {0, 1} (LOOCV folds); default all ones.
        reg: scalar, ``(d,)`` or ``(B, d)`` added to the covariance diagonals.
        init: optional ``(weights (K,), means (K, d), covariances (K, d, d))`` initial
            parameters (then ``n_init`` is 1), as scikit-learn's ``*_init`` arguments.
        generator: seeded ``torch.Generator`` for the k-means++ seeding.

    Returns:
        :class:`EMResult` with batch dim B (a leading 1 when X was 2-D).
    """
    if X.ndim == 2:
        X = X[None]
    B, M, d = X.shape
    mask = torch.ones(B, M, dtype=X.dtype, device=X.device) if mask is None else \
        torch.as_tensor(mask, dtype=X.dtype, device=X.device).reshape(B, M)
    n_eff = mask.sum(-1)
    if bool((n_eff < n_components).any()):
        raise ValueError(
            f"fewer demonstrations ({int(n_eff.min())}) than mixture components "
            f"({n_components})")
    reg = torch.as_tensor(reg, dtype=X.dtype, device=X.device)
    reg = reg.expand(B, d) if reg.ndim < 2 else reg.reshape(B, d)
    if init is not None:
        w0, m0, c0 = (torch.as_tensor(t, dtype=X.dtype, device=X.device) for t in init)
        w0, m0, c0 = (t.expand(B, *t.shape) if t.ndim < 2 + i else t
                      for i, t in enumerate((w0, m0, c0)))
        n_init = 1
    else:
        if generator is None:
            generator = torch.Generator().manual_seed(0)
        w0, m0, c0 = initial_parameters(X, mask, n_components, reg, generator, n_init)
    rep = (lambda t: t.repeat_interleave(n_init, 0))
    res = run_em(rep(X), w0, m0, c0, rep(mask), rep(reg), max_iter, tol, reduce, callback)
    return best_restart(res, B, n_init)


def best_restart(res: EMResult, B: int, n_init: int) -> EMResult:
    """Keep, per problem, the restart with the largest lower bound (the first on ties)."""
    if n_init == 1:
        return res
    lbs = res.lower_bound.reshape(B, n_init)
    best = torch.arange(B, device=lbs.device) * n_init + lbs.argmax(-1)
    return EMResult(*(getattr(res, f)[best] for f in EMResult.__dataclass_fields__))
