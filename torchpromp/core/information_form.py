"""The likelihood of eq. (18) in information form, for many candidate phase rows at once.

Phase estimation (:mod:`~torchpromp.core.phase`) scores ``log N(y*; H mu_k, H Sigma_k H^T +
R)`` for C candidate timings x K components, each candidate with its own ``H`` (the basis
at its phases). The innovation form factors an ``m x m`` matrix per (candidate, component)
after two products with ``Sigma_k`` (``H Sigma_k`` and ``(H Sigma_k) H^T``). With noise
independent across entries (``R`` diagonal: the default, one variance per DoF), the matrix
determinant lemma and the Woodbury identity give the same density from the ``f x f``
information matrix of the observed weights (``f = P N``, P observed DoFs)::

    log |H Sigma H^T + R| = log |R| + log |Sigma| + log |Sigma^{-1} + H^T R^{-1} H|,
    r^T (H Sigma H^T + R)^{-1} r = r^T R^{-1} r - u^T (Sigma^{-1} + H^T R^{-1} H)^{-1} u,

with ``r = y* - H mu`` and ``u = H^T R^{-1} r``. ``Sigma_k^{-1}`` and ``log |Sigma_k|`` are
computed once per call; ``H^T R^{-1} H`` is block diagonal, one ``N x N`` Gram matrix of
the candidate's basis rows per observed DoF, shared by the components. A (candidate,
component) then costs one Cholesky factorization of ``Sigma_k^{-1} + H^T R^{-1} H`` and no
product with ``Sigma_k``: on ``tp.sim.two_agent`` (12 observed DoFs, N = 20, K = 4, 25
observed rows) the 1,479 candidates of the default grid took 2.4-2.6 s instead of 9.9 s
(one CPU thread), with log-likelihoods equal to 1.4e-10 (of values up to 6,300).
Missing entries get zero weight in ``R^{-1}``; the number of rows does not change the cost
beyond forming the Gram matrices, so no compression is needed.

It is computed in float64 whatever the model's dtype (``r^T R^{-1} r`` and ``u^T M^{-1} u``
nearly cancel when the noise is small against the prior). Where it does not apply,
:func:`grid_information_log_likelihood` returns None and the caller takes the innovation
form: noise correlated across entries, noise small enough to count as exact (the
exact-observation checks of the innovation form then decide, as in
:func:`~torchpromp.core.compression.may_be_exact`), or an observed covariance block whose
condition number is above :data:`MAX_CONDITION` (``Sigma^{-1}`` is formed explicitly; a
tiny numeric ``reg_covar`` makes the blocks nearly singular).
"""

from __future__ import annotations

import torch

from .compression import may_be_exact
from .linalg import LOG_2PI

__all__ = ["INFORMATION_FORM", "MAX_CONDITION", "grid_information_log_likelihood"]

#: score candidate timings in information form where it applies; False: always the
#: innovation form (the differential tests compare the two)
INFORMATION_FORM = True

#: observed covariance blocks of a larger condition number take the innovation form: the
#: error of ``log |Sigma| + log |Sigma^{-1} + H^T R^{-1} H|`` grows as ~5e-15 x the
#: condition number [nats] (a helper's audit: 0.019 at 3.6e12, 1.5 at 3.6e14 with numeric
#: ``reg_covar`` 1e-12 / 1e-14); the defaults' blocks stay below ~1e4
MAX_CONDITION = 1e8


def grid_information_log_likelihood(basis, means: torch.Tensor, covariances: torch.Tensor,
                                    phases: torch.Tensor, values: torch.Tensor,
                                    variances: torch.Tensor, dof_list: list, bound: float,
                                    max_bytes: int) -> torch.Tensor | None:
    """``log p(y* | k, candidate)`` (eq. 18) for every candidate phase row, in information
    form (module notes), or None where it does not apply.

    Args:
        basis: the model's :class:`~torchpromp.core.basis.RBFBasis` (eq. 1).
        means: ``(K, D*N)`` component weight means.
        covariances: ``(K, D*N, D*N)`` component weight covariances.
        phases: ``(C, n)`` phases of the n observations under each of C candidates.
        values: ``(n, P)`` observed positions of the DoFs ``dof_list`` (NaN = missing),
            checked by the caller.
        variances: ``(n, P)`` noise variance of each entry (independent entries).
        dof_list: the P observed DoF indices (distinct, any order).
        bound: :func:`~torchpromp.core.compression.predicted_var_bound` of the prior.
        max_bytes: memory budget of one chunk of candidates.

    Returns:
        ``(C, K)`` in the dtype of ``means``, or None.
    """
    if not INFORMATION_FORM:
        return None
    f64 = torch.float64
    mask = ~torch.isnan(values)
    var = variances.to(f64)
    if bool(mask.any()) and may_be_exact(var[mask], bound):
        return None
    K, d = means.shape
    N = basis.n_basis
    D = d // N
    P = len(dof_list)
    order = sorted(range(P), key=lambda p: dof_list[p])              # the blocks, sorted
    dofs = torch.tensor([dof_list[p] for p in order], device=means.device)
    idx = (dofs[:, None] * N + torch.arange(N, device=means.device)).reshape(-1)
    cov = covariances.to(f64).index_select(-1, idx).index_select(-2, idx)   # (K, f, f)
    eig = torch.linalg.eigvalsh(cov)                                  # (K, f) ascending
    if not bool((eig[:, 0] > eig[:, -1] / MAX_CONDITION).all()):
        return None              # Sigma^{-1} would lose the digits the terms differ by
    L, info = torch.linalg.cholesky_ex(cov)
    if bool(info.any()):
        return None
    prec = torch.cholesky_inverse(L)                                  # Sigma_k^{-1}
    log_det = 2.0 * L.diagonal(dim1=-2, dim2=-1).log().sum(-1)        # (K,)
    mu = means.to(f64).reshape(K, D, N).index_select(1, dofs)         # (K, P, N)
    keep = mask[:, order]
    w = torch.where(keep, 1.0 / var[:, order], torch.zeros((), dtype=f64, device=var.device))
    y = torch.nan_to_num(values.to(f64)[:, order])
    const = (-0.5 * float(torch.where(keep, var[:, order].log(), 0.0).sum())
             - 0.5 * LOG_2PI * float(keep.sum()))
    C, n = phases.shape
    fdim = P * N
    # per candidate: K information matrices and their factors (2 K f^2), the residuals and
    # weighted residuals (2 K n P), the basis rows and the Gram blocks
    per = 8 * (2 * K * fdim * fdim + 2 * K * n * P + n * N + P * N * N + 2 * K * fdim) + 1
    step = max(1, min(C, int(max_bytes) // per))
    out = []
    for s in range(0, C, step):
        phi = basis(phases[s:s + step]).to(f64)                       # (c, n, N)
        c = phi.shape[0]
        gram = torch.einsum("cin,ip,cim->cpnm", phi, w, phi)          # (c, P, N, N)
        r = y - torch.einsum("cin,kpn->ckip", phi, mu)                # (c, K, n, P)
        wr = r * w
        quad = (wr * r).sum((-1, -2))                                 # r^T R^{-1} r
        u = torch.einsum("cin,ckip->ckpn", phi, wr).reshape(c, K, fdim, 1)
        M = prec.expand(c, K, fdim, fdim).clone()
        M.view(c, K, P, N, P, N).diagonal(dim1=2, dim2=4).add_(gram.permute(0, 2, 3, 1)[:, None])
        Lm, info = torch.linalg.cholesky_ex(M)
        if bool(info.any()):
            return None
        x = torch.linalg.solve_triangular(Lm, u, upper=False).squeeze(-1)
        log_det_m = 2.0 * Lm.diagonal(dim1=-2, dim2=-1).log().sum(-1)
        out.append(-0.5 * (quad - (x * x).sum(-1) + log_det + log_det_m) + const)
    return torch.cat(out, 0).to(means.dtype)
