"""The one EM driver (Sect. 3.3.1): initial parameters -> iterations -> best restart.

Every fit of the library goes through :func:`initialize` and :func:`fit_from`: the model's
``fit``, Fabric training (whose ``reduce`` all-reduces the sufficient statistics across
processes) and batched cross-validation (``mask`` selects a subset of the demos per
problem). The E- and M-steps themselves are :mod:`torchpromp.core.mixture`; the result
and what is done to it after the iterations (dense parameters, best restart, pooled prior)
are :mod:`torchpromp.core.em_result`.

Shapes: ``B`` independent problems (folds, subsets), ``n_init`` restarts each, ``M`` demos,
``K`` components, ``d = D * N`` weight dimensions.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import torch

from . import span
from .em_result import EMResult, best_restart, dense_parameters
from .kmeans import kmeans_labels
from .linalg import symmetrize
from .mixture import (
    ComponentCollapseError,
    Reduce,
    covariance_cholesky,
    estimate_gaussian_parameters,
    estimate_log_gaussian_prob,
    estimate_weights_means,
    identity,
    pool_covariances,
    responsibilities,
)
from .threads import sized_threads

#: k-means++ starts screened per EM restart (:func:`initialize`): with fewer demos than
#: dimensions the responsibilities are hard and EM keeps the partition it starts from (2-4
#: iterations), so the start decides it; a screen costs one M-step and E-step per start.
#: With more demos EM moves, a start's first lower bound says little, nothing is screened
SCREENED_STARTS = 10


@dataclass
class EMInit:
    """Initial parameters of ``B * n_init`` EM problems (problem b's restarts at rows
    ``b*n_init .. b*n_init + n_init - 1``).

    From k-means labels, ``resp`` holds the hard responsibilities and the covariances are
    their M-step, formed on first use (:meth:`dense_covariances`): a fit in the span of the
    demos (:mod:`torchpromp.core.span`) starts from ``resp`` and never needs them.
    """

    weights: torch.Tensor       # (B*n_init, K)
    means: torch.Tensor         # (B*n_init, K, d)
    covariances: torch.Tensor | None   # (B*n_init, K, d, d), None until formed
    n_init: int
    resp: torch.Tensor | None = None   # (B*n_init, M, K) hard labels, or None
    m_step: Callable | None = field(default=None, repr=False)   # () -> covariances

    def dense_covariances(self) -> torch.Tensor:
        """``(B*n_init, K, d, d)`` initial covariances (the M-step of ``resp``, cached)."""
        if self.covariances is None:
            self.covariances = self.m_step()
        return self.covariances


def as_batch(X: torch.Tensor, mask=None, reg=None):
    """Bring ``X`` ``(M, d)`` or ``(B, M, d)``, ``mask`` (None, ``(M,)`` or ``(B, M)``) and
    ``reg`` (scalar, ``(d,)`` or ``(B, d)``) to ``(B, M, d)``, ``(B, M)``, ``(B, d)``."""
    if X.ndim == 2:
        X = X[None]
    B, M, d = X.shape
    if mask is None:
        mask = torch.ones(B, M, dtype=X.dtype, device=X.device)
    else:
        mask = torch.as_tensor(mask, dtype=X.dtype, device=X.device).expand(B, M)
    reg = torch.as_tensor(0.0 if reg is None else reg, dtype=X.dtype, device=X.device)
    reg = reg.expand(B, d) if reg.ndim < 2 else reg.reshape(B, d)
    return X, mask, reg


def initialize(X: torch.Tensor, mask, n_components: int, reg,
               generator: torch.Generator | Sequence[torch.Generator] | None = None,
               n_init: int = 1, init=None, shrink=None, pooling: float = 0.0,
               labels=None, screen: int = SCREENED_STARTS) -> EMInit:
    """Initial parameters for each of B problems and each of ``n_init`` restarts.

    Without ``init``: k-means++ labels (on the masked demos, in the metric of ``reg`` so
    that the initialization, like the rest of EM, does not depend on a DoF's units), then
    one M-step (eq. 13-15) from the hard labels. With fewer demos than dimensions (where
    :func:`run_em` iterates in their span, :func:`torchpromp.core.span.applicable`),
    ``n_init * screen`` k-means runs are drawn per problem and the ``n_init`` distinct
    partitions with the largest lower bound (eq. 11) after that M-step are the restarts
    (:data:`SCREENED_STARTS`; fewer distinct ones are repeated).

    Args:
        X: ``(M, d)`` or ``(B, M, d)`` weight vectors.
        mask: ``(B, M)`` sample weights in {0, 1}, or None (all demos).
        n_components: K.
        reg: scalar, ``(d,)`` or ``(B, d)`` regularizer added to the covariance diagonals.
        generator: one seeded CPU ``torch.Generator`` used in turn by all problems, or one
            per problem (then problem b starts exactly as a separate fit with that seed).
        n_init: restarts per problem.
        init: optional ``(weights (K,), means (K, d), covariances (K, d, d))`` (or with a
            leading B), scikit-learn's ``*_init``; then ``n_init`` is 1.
        shrink: optional ``(d, d)`` or ``(B, d, d)`` cross-DoF factor
            (:func:`~torchpromp.core.mixture.coupling_factor`).
        pooling: strength of :func:`pool_covariances` (0: none, scikit-learn's M-step).
        labels: optional ``(M,)`` or ``(B, M)`` hard labels in ``[0, K)``: the start (one
            M-step from them) instead of k-means; then ``n_init`` is 1.
        screen: k-means runs screened per restart (1: every run is a restart).

    Returns:
        :class:`EMInit` with ``B * n_init`` rows.
    """
    X, mask, reg = as_batch(X, mask, reg)
    B, M, _ = X.shape
    if init is not None:
        w0, m0, c0 = (torch.as_tensor(t, dtype=X.dtype, device=X.device) for t in init)
        w0, m0, c0 = (t.expand(B, *t.shape) if t.ndim < 2 + i else t
                      for i, t in enumerate((w0, m0, c0)))
        return EMInit(w0, m0, c0, 1)
    if int(n_init) < 1:
        raise ValueError(f"n_init must be >= 1, got {n_init}")
    if generator is None:
        generator = torch.Generator().manual_seed(0)
    gens = list(generator) if isinstance(generator, Sequence) else [generator] * B
    if len(gens) != B:
        raise ValueError(f"{len(gens)} generators for {B} problems")
    if labels is not None:
        lab = torch.as_tensor(labels, device=X.device).long().expand(B, M)
        n_init = 1
    hard = span.applicable(X, reg, shrink, identity)      # screened: see SCREENED_STARTS
    runs = n_init if labels is not None or int(screen) <= 1 or not hard else n_init * int(screen)
    resps = []
    for b in range(B):
        keep = mask[b] > 0
        if labels is not None:
            resps.append(torch.nn.functional.one_hot(lab[b], n_components).to(X.dtype)
                         * keep[:, None])
            continue
        s = reg[b].sqrt()
        s = torch.where(s > 0, s, torch.ones_like(s))
        for _ in range(runs):
            km = kmeans_labels(X[b][keep] / s, n_components, gens[b])
            r = torch.zeros(M, n_components, dtype=X.dtype, device=X.device)
            r[keep] = torch.nn.functional.one_hot(km, n_components).to(X.dtype)
            resps.append(r)
    resp = torch.stack(resps)
    if runs > n_init:
        resp = _screened(resp, X, mask, reg, n_init, runs, shrink, pooling)
    return _from_resp(resp, X, mask, reg, n_init, shrink, pooling)


def _partition_key(r: torch.Tensor) -> tuple:
    """A hashable key of the hard partition ``r`` ``(M, K)``, the same for every order of
    its components (labels renumbered by first appearance)."""
    lab, seen = r.argmax(-1).tolist(), {}
    return tuple(seen.setdefault(k, len(seen)) for k in lab)


def _screened(resp, X, mask, reg, n_init: int, runs: int, shrink, pooling):
    """``(B*n_init, M, K)``: per problem, the ``n_init`` distinct partitions of its
    ``runs`` k-means runs with the largest lower bound after their M-step (the earliest
    run of equal ones; repeated when fewer are distinct). Only the distinct partitions are
    scored (k-means runs on well-separated tasks mostly find the same one)."""
    B = X.shape[0]
    rows, owner, groups = [], [], []      # the first run of each distinct partition
    for b in range(B):
        seen, groups_b = set(), []
        for i in range(runs):
            key = _partition_key(resp[b * runs + i])
            if key not in seen:
                seen.add(key)
                groups_b.append(len(rows))
                rows.append(b * runs + i)
                owner.append(b)
        groups.append(groups_b)
    rows_t = torch.as_tensor(rows, device=resp.device)
    own = torch.as_tensor(owner, device=X.device)
    r = resp[rows_t]
    if B == 1:                  # one data set: stride-0 rows, its span computed once
        Xr, mr, rr = (t.expand(len(rows), *t.shape[1:]) for t in (X, mask, reg))
    else:
        Xr, mr, rr = X[own], mask[own], reg[own]
    sh = shrink[own] if isinstance(shrink, torch.Tensor) and shrink.ndim == 3 else shrink
    # the first E-step of run_em from these labels (its span M-step, then eq. 12), without
    # the M-step that would follow it
    coords = span.coordinates(Xr, rr, sh)
    params = span.m_step(coords, r, mr, lambda C, n: pool_covariances(C, n, pooling))
    nk = estimate_weights_means(Xr, r, mr)[0]
    lb = responsibilities(span.log_prob(coords, params, X.shape[-1]),
                          nk / mr.sum(-1, keepdim=True), mr, identity)[0]
    lb = torch.nan_to_num(lb, nan=-math.inf).tolist()
    chosen = []
    for mine in groups:
        mine.sort(key=lambda j: (-lb[j], rows[j]))
        picked = [rows[j] for j in mine[:n_init]]
        picked += [picked[j % len(picked)] for j in range(n_init - len(picked))]
        chosen.extend(picked)
    return resp[torch.as_tensor(chosen, device=resp.device)]


def _from_resp(resp, X, mask, reg, n_init: int, shrink, pooling) -> EMInit:
    """:class:`EMInit` of the hard responsibilities ``resp`` ``(B*n_init, M, K)``."""
    Xr, mr, rr = (t.repeat_interleave(n_init, 0) for t in (X, mask, reg))
    sh = shrink.repeat_interleave(n_init, 0) if isinstance(shrink, torch.Tensor) and \
        shrink.ndim == 3 else shrink
    nk, means = estimate_weights_means(Xr, resp, mr)

    def m_step():
        return pool_covariances(estimate_gaussian_parameters(Xr, resp, mr, rr, shrink=sh)[2],
                                nk, pooling)
    return EMInit(nk / mr.sum(-1, keepdim=True), means, None, int(n_init), resp, m_step)


def _check_finite(lb, active, it) -> None:
    """A :class:`ComponentCollapseError` where an active problem's log-likelihood is not
    finite."""
    if not bool(torch.isfinite(lb[active]).all()):
        b = int((~torch.isfinite(lb) & active).nonzero()[0])
        raise ComponentCollapseError(
            f"EM (batch {b}, iteration {it + 1}): the log-likelihood is not finite; "
            "check the data for NaN/inf or increase reg_covar")


def _check_nonempty(nk, active, it) -> None:
    """A :class:`ComponentCollapseError` naming a component of an active problem that lost
    all its demonstrations (``nk (B, K)`` effective counts)."""
    raw_nk = nk - 10 * torch.finfo(nk.dtype).eps
    empty = (raw_nk < 1e-6) & active[:, None]
    if bool(empty.any()):
        b, k = empty.nonzero()[0].tolist()
        raise ComponentCollapseError(
            f"mixture component {k} (batch {b}) lost all its demonstrations at EM "
            f"iteration {it + 1} (effective count {raw_nk[b, k].item():.2e}); use fewer "
            "components or more demonstrations")


def _keep_frozen_span(active, new, old):
    """``(weights, span parameters, responsibilities)``: ``new`` for the active problems,
    ``old`` for the converged ones (whose parameters freeze)."""
    (w_new, p_new, r_new), (weights, params, resp) = new, old
    a1, a3 = active[:, None], active[:, None, None]
    a4 = a3[..., None]
    params = span.SpanParams(
        torch.where(a1, p_new.nk, params.nk),
        torch.where(a3, p_new.means, params.means),
        torch.where(a4, p_new.chol, params.chol),
        None if p_new.proj is None else torch.where(a4, p_new.proj, params.proj),
        torch.where(a1, p_new.logdet, params.logdet))
    return torch.where(a1, w_new, weights), params, torch.where(a3, r_new, resp)


@sized_threads(lambda X, weights, *a, **kw: X.numel() * weights.shape[-1] * X.shape[-1])
def run_em(X, weights, means, cov, mask, reg, max_iter: int, tol: float,
           reduce: Reduce = identity, callback=None, shrink=None,
           pooling: float = 0.0, in_span: bool | None = None, resp=None,
           dense: bool = True) -> EMResult:
    """EM iterations from given initial parameters, the loop of scikit-learn's ``fit``.

    Each iteration: E-step (eq. 12) with the current parameters, M-step (eq. 13-15), and
    the lower bound is the E-step's mean log-likelihood; a problem stops when its change
    is below ``tol`` (its parameters then freeze while others continue).

    With fewer demos than dimensions the iterations after the first run in the span of the
    demos (:mod:`torchpromp.core.span`, ``O(K M^3)`` instead of ``O(K d^3)`` each) and the
    ``d x d`` covariances are formed once, from the last M-step's responsibilities. The
    first E-step reads the given covariances; when all B problems start from the same
    parameters on the same data (warm-started folds, stride-0 batch dims) it is computed
    once. Started from k-means labels (``resp``), the span iterations start with their
    M-step and ``cov`` (a callable then) is formed only for the dense loop.

    Args:
        X: ``(B, M, d)`` weight vectors.
        weights: ``(B, K)`` initial mixture weights.
        means: ``(B, K, d)`` initial means.
        cov: ``(B, K, d, d)`` initial covariances, or a callable returning them.
        mask: ``(B, M)`` sample weights.
        reg: ``(B, d)`` diagonal regularizer.
        max_iter: the most iterations.
        tol: convergence threshold on the change of the mean log-likelihood.
        reduce: all-reduce of the sufficient statistics (identity on one process).
        callback: optional ``callback(iteration, lower_bound (B,), weights (B, K),
            log_resp (B, M, K))`` after each iteration.
        shrink: optional ``(d, d)`` or ``(B, d, d)`` cross-DoF factor of the M-step.
        pooling: strength of :func:`pool_covariances` in every M-step (0: none).
        in_span: iterate in the span of the demos; None (default) where
            :func:`torchpromp.core.span.applicable`, False for the dense loop throughout.
        resp: optional ``(B, M, K)`` responsibilities whose M-step gave the initial
            parameters (k-means labels).
        dense: form the ``d x d`` covariances of a span fit; False leaves them to
            :func:`dense_parameters` (after choosing among restarts, as :func:`fit_from`).

    Returns:
        :class:`EMResult` of the B problems.
    """
    B, _, d = X.shape
    use_span = span.applicable(X, reg, shrink, reduce) if in_span is None else bool(in_span)
    if use_span:
        coords = span.coordinates(X, reg, shrink)
        resp_used = params = None

        def pool(C, nk):
            return pool_covariances(C, nk, pooling)
    if use_span and resp is not None:            # the span M-step of the initial labels
        params, resp_used = span.m_step(coords, resp, mask, pool), resp
        shared, chol = False, None
    else:
        cov = cov() if callable(cov) else cov
        shared = all(t.stride(0) == 0 for t in (X, means, cov)) and B > 1
        chol = (covariance_cholesky(cov[:1]).expand_as(cov) if shared
                else covariance_cholesky(cov))
    active = torch.ones(B, dtype=torch.bool, device=X.device)
    converged = torch.zeros(B, dtype=torch.bool, device=X.device)
    n_iter = torch.zeros(B, dtype=torch.long, device=X.device)
    lb = torch.full((B,), -math.inf, dtype=X.dtype, device=X.device)
    history = torch.full((B, max(max_iter, 1)), math.nan, dtype=X.dtype, device=X.device)
    for it in range(max_iter):
        prev = lb
        if use_span and params is not None:
            log_prob = span.log_prob(coords, params, d)
        elif shared and it == 0:
            log_prob = estimate_log_gaussian_prob(X[:1], means[:1], chol[:1]).expand(B, -1, -1)
        else:
            log_prob = estimate_log_gaussian_prob(X, means, chol)
        lb_new, log_resp = responsibilities(log_prob, weights, mask, reduce)
        _check_finite(lb_new, active, it)
        r_it = log_resp.exp()
        if use_span:
            p_new = span.m_step(coords, r_it, mask, pool)
            nk = p_new.nk
        else:
            nk, m_new, c_new = estimate_gaussian_parameters(X, r_it, mask, reg, reduce,
                                                            shrink, symmetric=False)
            c_new = pool_covariances(c_new, nk, pooling)
        _check_nonempty(nk, active, it)
        w_new = nk / nk.sum(-1, keepdim=True)
        if use_span:
            if params is None or bool(active.all()):
                weights, params, resp_used = w_new, p_new, r_it
            else:
                weights, params, resp_used = _keep_frozen_span(
                    active, (w_new, p_new, r_it), (weights, params, resp_used))
        elif bool(active.all()):              # no copy of the (B, K, d, d) tensors
            ch_new = covariance_cholesky(c_new, nk)
            weights, means, cov, chol = w_new, m_new, c_new, ch_new
        else:
            ch_new = covariance_cholesky(c_new, nk)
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
    if use_span and resp_used is not None:      # the d x d parameters of the last M-steps
        log_resp = responsibilities(span.log_prob(coords, params, d), weights, mask,
                                    reduce)[1]
        res = EMResult(weights, None, None, None, converged, n_iter, lb, history, resp_used,
                       log_resp)
        return dense_parameters(res, X, mask, reg, pooling, shrink) if dense else res
    return EMResult(weights, means, symmetrize(cov), chol, converged, n_iter, lb, history)


def fit_from(init: EMInit, X: torch.Tensor, mask, reg, *, max_iter: int = 100,
             tol: float = 1e-6, reduce: Reduce | None = None,
             callback: Callable | None = None, shrink=None,
             pooling: float = 0.0, in_span: bool | None = None,
             cholesky: bool = True) -> EMResult:
    """Run EM (eq. 11-15: E-step eq. 12, M-step eq. 13-15) from :func:`initialize`'s
    parameters and keep the best restart per problem.

    Args:
        init: :class:`EMInit` with ``B * n_init`` rows.
        X: ``(M, d)`` or ``(B, M, d)`` weight vectors (on this process: its shard).
        mask: ``(B, M)`` or None.
        reg: scalar, ``(d,)`` or ``(B, d)``.
        max_iter: the most EM iterations.
        tol: convergence threshold on the change of the mean log-likelihood.
        reduce: all-reduce of sums across processes (Fabric); None on one process.
        callback: see :func:`run_em`.
        shrink: optional ``(d, d)`` or ``(B, d, d)`` cross-DoF factor of the M-step.
        pooling: strength of :func:`pool_covariances` (0: none).
        in_span: see :func:`run_em` (None: automatic).
        cholesky: see :func:`dense_parameters` (False: ``chol`` may be None; use
            :func:`final_log_resp` for the responsibilities).

    Returns:
        :class:`EMResult` with batch dim B.
    """
    X, mask, reg = as_batch(X, mask, reg)
    B = X.shape[0]
    n = init.n_init
    if init.weights.shape[0] != B * n:
        raise ValueError(f"init has {init.weights.shape[0]} rows for {B} problems x {n} "
                         "restarts")
    rep = (lambda t: t) if n == 1 else (lambda t: t.repeat_interleave(n, 0))
    sh = rep(shrink) if isinstance(shrink, torch.Tensor) and shrink.ndim == 3 else shrink
    cov = init.dense_covariances if init.covariances is None else init.covariances
    res = run_em(rep(X), init.weights, init.means, cov, rep(mask), rep(reg),
                 int(max_iter), float(tol), reduce or identity, callback, sh, pooling, in_span,
                 init.resp if init.resp is not None and init.resp.shape[1] == X.shape[1]
                 else None, dense=False)
    # the d x d covariances of a span fit only for the restart kept
    return dense_parameters(best_restart(res, B, n), X, mask, reg, pooling, shrink, cholesky)


def fit_em(X, n_components: int, *, mask=None, reg=1e-6, max_iter: int = 100,
           tol: float = 1e-6, n_init: int = 1, generator=None, init=None,
           reduce: Reduce | None = None, callback=None) -> EMResult:
    """:func:`initialize` then :func:`fit_from`: B Gaussian mixtures (eq. 11) fitted by EM
    (eq. 12-15) in one call.

    Args:
        X: ``(M, d)`` or ``(B, M, d)`` weight vectors.
        n_components: K.
        mask: ``(B, M)`` sample weights in {0, 1} (LOOCV folds); default all ones.
        reg: scalar, ``(d,)`` or ``(B, d)`` added to the covariance diagonals.
        max_iter: the most EM iterations.
        tol: convergence threshold.
        n_init: k-means++ restarts per problem (ignored with ``init``).
        generator: seeded ``torch.Generator`` (or one per problem) for the seeding.
        init: optional ``(weights, means, covariances)`` initial parameters.
        reduce: all-reduce across processes, or None.
        callback: see :func:`run_em`.

    Returns:
        :class:`EMResult` with batch dim B (a leading 1 when X was 2-D).
    """
    X, mask, reg = as_batch(X, mask, reg)
    n_eff = mask.sum(-1)
    if bool((n_eff < n_components).any()):
        raise ValueError(
            f"fewer demonstrations ({int(n_eff.min())}) than mixture components "
            f"({n_components})")
    start = initialize(X, mask, n_components, reg, generator, n_init, init)
    return fit_from(start, X, mask, reg, max_iter=max_iter, tol=tol, reduce=reduce,
                    callback=callback)
