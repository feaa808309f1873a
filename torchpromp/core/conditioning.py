"""Conditioning of Gaussian weight distributions on partial observations (eq. 5, 16-19).

The one Gaussian conditioning kernel of the library: the batch :class:`Posterior`, its
recursive ``condition``, the :class:`OnlineConditioner` and evaluation all go through
:func:`innovation` (the log-likelihood of eq. 18 from the innovation covariance) and the
products below.

The products with the observation matrix ``H`` of eq. (9) are in
:mod:`.observation_rows`; the trajectory marginals of eq. (10, 19) in :mod:`.trajectory`.

All functions accept leading batch dimensions ``...`` (independent queries) and a component
dimension ``K``; weight vectors have length ``d = D * N``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .linalg import LOG_2PI, cholesky, symmetrize
from .observation_rows import h_rows, h_times, h_vec, observed_blocks
from .trajectory import select_component


# --------------------------------------------------------------------------- conditioning
@dataclass
class Conditioned:
    """Result of :func:`condition_gaussians`: the factors of eq. (5) and eq. (18).

    With ``S = H Sigma H^T + Sigma_y = L L^T`` and ``alpha = S^{-1} (y* - H mu)``:
    posterior mean ``mu + Sigma H^T alpha``, covariance ``Sigma - (L^{-1} H Sigma)^T
    (L^{-1} H Sigma)``. Both are formed lazily, and only for the DoFs a caller asks for.
    """

    phi: torch.Tensor             # (..., m, N) basis rows (zero where missing)
    dof_idx: torch.Tensor         # (m,) DoF of each entry
    blocks: torch.Tensor          # (C,) the distinct observed DoFs
    pos: torch.Tensor             # (m,) position of each entry's DoF in blocks
    chol: torch.Tensor            # (..., K, m, m) L
    alpha: torch.Tensor           # (..., K, m) S^{-1} r
    log_likelihood: torch.Tensor  # (..., K) log p(y* | k), eq. (18)


def condition_gaussians(mean, cov, phi, dof_idx, y, mask, noise, D: int, N: int) -> Conditioned:
    """Condition K Gaussians over weights on observations ``y* = H w + eps`` (eq. 5, 9, 18).

    Args:
        mean: ``(..., K, d)`` prior means; cov ``(..., K, d, d)`` prior covariances.
        phi: ``(..., m, N)`` basis row of each observation entry (``psi(z)`` for a
            position, ``psi'(z) / duration`` for a velocity).
        dof_idx: ``(m,)`` long, the DoF of each entry.
        y: ``(..., m)`` observed values (anything where ``mask`` is False).
        mask: ``(..., m)`` bool, True where an entry is observed.
        noise: ``(..., m, m)`` observation noise covariance ``Sigma_y*``.

    Missing entries get a zero row in ``H``, a zero residual and unit noise decoupled from
    the rest, which leaves the posterior and the log-likelihood exactly as if the entry were
    absent (its constant ``-log(2 pi)/2`` is removed). Only the covariance blocks between
    observed DoFs are touched here (:func:`condition_observed` on them).

    Returns:
        :class:`Conditioned`; ``log_likelihood`` is the joint Gaussian density of the whole
        sequence, ``N(y*; H mu_k, H Sigma_k H^T + Sigma_y*)`` (eq. 18).
    """
    blocks, _ = observed_blocks(dof_idx)
    mean_o = mean.reshape(*mean.shape[:-1], D, N).index_select(-2, blocks).flatten(-2)
    return condition_observed(mean_o, cov_block(cov, blocks, blocks, D, N), phi, dof_idx,
                              y, mask, noise, N)


#: a single query with ``C * m`` at most this (C observed DoFs, m entries) conditions by
#: dense products with ``H`` on the observed blocks (:func:`condition_observed`)
DENSE_MAX = 64


def condition_observed(mean_o, cov_oo, phi, dof_idx, y, mask, noise, N: int) -> Conditioned:
    """:func:`condition_gaussians` on the prior restricted to the observed DoFs (eq. 5, 18).

    Observations see only the weights of the distinct observed DoFs ``O`` (sorted), so the
    innovation and the log-likelihood need only their Gaussian; callers that condition
    the same prior often pass these blocks cached (:class:`~torchpromp.model.posterior.
    PriorBlocks`).

    Args:
        mean_o: ``(..., K, C*N)`` prior means of the C observed DoFs' weights.
        cov_oo: ``(..., K, C*N, C*N)`` their prior covariances.
        phi: ``(..., m, N)`` basis row of each entry.
        dof_idx: ``(m,)`` long, the (model) DoF of each entry; its distinct values are O.
        y: ``(..., m)`` values.
        mask: ``(..., m)`` bool, True where observed.
        noise: ``(..., m, m)`` noise covariance ``Sigma_y*``.
        N: basis functions per DoF.

    Returns:
        :class:`Conditioned` (as :func:`condition_gaussians`).
    """
    full = bool(mask.all())
    maskf = None if full else mask.to(mean_o.dtype)
    if not full:
        phi = phi * maskf[..., None]
    blocks, pos = observed_blocks(dof_idx)
    C = blocks.shape[0]
    h = h_rows(phi, pos, C)                                             # (..., m, C*N)
    if h.ndim == 2 and cov_oo.ndim == 3 and mean_o.ndim == 2 and C * h.shape[0] <= DENSE_MAX:
        # one query with few entries on a shared prior: H restricted to the observed
        # blocks (m, C*N) times the prior, two GEMMs instead of per-block gathers
        ht = h.transpose(0, 1)
        S = innovation_cov(torch.matmul(h, cov_oo), h)
        return _condition_tail(S, torch.matmul(mean_o, ht), phi, dof_idx, blocks, pos, y,
                               mask, maskf, noise)
    A_o = h_times(phi, cov_oo, pos, C, N)                               # (..., K, m, C*N)
    S = innovation_cov(A_o, h)
    return _condition_tail(S, h_vec(phi, mean_o, pos, C, N), phi, dof_idx, blocks, pos, y,
                           mask, maskf, noise)


def condition_observed_rows(mean_o, cov_oo, phi, rows, row_idx, dof_idx, y, mask, noise,
                            N: int) -> Conditioned:
    """:func:`condition_observed` for many queries whose entries share few basis rows.

    ``H Sigma H^T`` and ``H mu`` (eq. 5, 18) of every query are gathered from the table
    of all distinct (basis row, observed DoF) pairs, computed once with the same
    kernels (:func:`h_times`, :func:`innovation_cov`, :func:`h_vec`), instead of per query:
    with U distinct rows and C observed DoFs the table has ``K (U C)^2`` entries, the
    per-query products ``B K m^2`` (times ``C N``). Equal to :func:`condition_observed`
    (tested to 1e-10).

    Args:
        mean_o: ``(K, C*N)`` prior means of the C observed DoFs' weights.
        cov_oo: ``(K, C*N, C*N)`` their prior covariances.
        phi: ``(..., m, N)`` basis row of each entry, ``rows[row_idx]``.
        rows: ``(U, N)`` the distinct basis rows.
        row_idx: ``(..., m)`` long, each entry's row in ``rows``.
        dof_idx: ``(m,)`` long, the (model) DoF of each entry.
        y: ``(..., m)`` values.
        mask: ``(..., m)`` bool, True where observed.
        noise: ``(..., m, m)`` noise covariance ``Sigma_y*``.
        N: basis functions per DoF.

    Returns:
        :class:`Conditioned` (as :func:`condition_gaussians`).
    """
    full = bool(mask.all())
    maskf = None if full else mask.to(mean_o.dtype)
    blocks, pos = observed_blocks(dof_idx)
    C, U, K = blocks.shape[0], rows.shape[0], mean_o.shape[-2]
    # the table: entry (u, c) is row u on block c, time-major over the C blocks
    pos_u = torch.arange(C, device=rows.device).repeat(U)
    phi_u = rows.repeat_interleave(C, 0)                                # (U*C, N)
    G = symmetrize(innovation_cov(h_times(phi_u, cov_oo, pos_u, C, N),
                                  h_rows(phi_u, pos_u, C)))             # (K, U*C, U*C)
    hm = h_vec(phi_u, mean_o, pos_u, C, N)                              # (K, U*C)
    a = row_idx * C + pos                                               # (..., m)
    batch, m, UC = a.shape[:-1], a.shape[-1], U * C
    lin = (a.unsqueeze(-1) * UC + a.unsqueeze(-2)).reshape(-1)           # (B*m*m,)
    S = G.reshape(K, UC * UC).index_select(1, lin)                      # (K, B*m*m)
    S = S.reshape(K, -1, m, m).transpose(0, 1).reshape(*batch, K, m, m)
    hmu = hm.index_select(1, a.reshape(-1)).reshape(K, -1, m).transpose(0, 1)
    hmu = hmu.reshape(*batch, K, m)
    if not full:
        phi = phi * maskf[..., None]
        keep = maskf[..., :, None] * maskf[..., None, :]
        S = S * keep.unsqueeze(-3)
        hmu = hmu * maskf.unsqueeze(-2)
    return _condition_tail(S, hmu, phi, dof_idx, blocks, pos, y, mask, maskf, noise, True)


def _condition_tail(S, hmu, phi, dof_idx, blocks, pos, y, mask, maskf, noise,
                    symmetric: bool = False) -> Conditioned:
    """Noise, residual, factorization and scores of eq. (5, 18) from ``H Sigma H^T``
    ``(..., K, m, m)`` and ``H mu`` ``(..., K, m)`` (of the masked rows); ``maskf`` None
    when every entry is observed; ``symmetric``: S is exactly symmetric (then only a
    non-symmetric noise matrix is symmetrized)."""
    if maskf is None:
        R = noise
        r = y.unsqueeze(-2) - hmu
        n_obs = None
    else:
        R = noise * (maskf[..., :, None] * maskf[..., None, :]) + torch.diag_embed(1.0 - maskf)
        r = torch.where(mask.unsqueeze(-2), y.unsqueeze(-2) - hmu,
                        torch.zeros((), dtype=hmu.dtype, device=hmu.device))
        n_obs = maskf.sum(-1, keepdim=True)
    if symmetric:
        if R.ndim > 2 or not torch.equal(R, R.transpose(-1, -2)):
            R = symmetrize(R)
        S = S + R.unsqueeze(-3)
    else:
        S = symmetrize(S + R.unsqueeze(-3))
    L, info = torch.linalg.cholesky_ex(S)
    if bool(info.any()):            # exact entries (the clear error), else jitter where needed
        check_exact_observations(S, R, mask)
        L = cholesky(S, what=INNOVATION_WHAT)
    z, ll = _score(L, r, n_obs)
    alpha = torch.linalg.solve_triangular(L.transpose(-1, -2), z.unsqueeze(-1),
                                          upper=True).squeeze(-1)
    return Conditioned(phi, dof_idx, blocks, pos, L, alpha, ll)


def innovation_cov(A_o: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """``H Sigma H^T`` from ``A_o = H Sigma[:, O]`` ``(..., K, m, C*N)`` and the rows of ``H``
    on the observed blocks ``h`` ``(..., m, C*N)`` (:func:`h_rows`): ``(..., K, m, m)``."""
    K, m, f = A_o.shape[-3:]
    if h.ndim > 2 and A_o.shape[:-3] == h.shape[:-2]:
        # one bmm per query over its K components: (B, K*m, f) @ (B, f, m)
        out = torch.bmm(A_o.reshape(-1, K * m, f), h.reshape(-1, m, f).transpose(-1, -2))
        return out.reshape(*A_o.shape[:-3], K, m, m)
    if h.ndim == 2 and A_o.ndim == 3:                                   # one query
        return torch.matmul(A_o, h.transpose(0, 1))
    return torch.einsum("...kif,...jf->...kij", A_o, h)


#: noise variances at most this fraction (times the dtype's machine epsilon) of the mean
#: predicted variance count as zero: it is the largest jitter :func:`~.linalg.cholesky` adds
EXACT_NOISE_EPS = 1e6


def check_exact_observations(S: torch.Tensor, noise: torch.Tensor, mask: torch.Tensor) -> None:
    """Refuse exact (zero-noise) observations that make the innovation covariance singular.

    With zero noise an observation is an exact constraint ``y* = H w`` (eq. 9). More exact
    entries of a DoF than its N basis weights (e.g. 600 observations, N = 20), or a repeated
    phase, make ``S = H Sigma H^T + Sigma_y`` singular; the Cholesky jitter would then decide
    ``log p(y* | k)`` (eq. 18) and the component. Exact observations that keep ``S``
    positive definite are conditioned on exactly. Noise variances up to
    ``EXACT_NOISE_EPS * eps * mean(diag S)`` count as zero. Costs one factorization, and
    only when such entries exist.

    Args:
        S: ``(..., K, m, m)`` innovation covariance.
        noise: ``(..., m, m)`` (or ``(m, m)``) noise covariance of the entries.
        mask: ``(..., m)`` bool, True where an entry is observed.

    Raises:
        ValueError: some query has (numerically) zero-noise entries and a singular ``S``.
    """
    limit = EXACT_NOISE_EPS * torch.finfo(S.dtype).eps
    nd = noise.diagonal(dim1=-2, dim2=-1)
    if float(nd.amin()) > limit * float(S.diagonal(dim1=-2, dim2=-1).abs().amax()):
        return                          # every noise variance is above every query's tolerance
    scale = S.diagonal(dim1=-2, dim2=-1).abs().mean(-1, keepdim=True)         # (..., K, 1)
    tol = limit * scale
    exact = mask.unsqueeze(-2) & (noise.diagonal(dim1=-2, dim2=-1).unsqueeze(-2) <= tol)
    if not bool(exact.any()):
        return
    info = torch.linalg.cholesky_ex(S)[1]                                     # (..., K)
    bad = (info > 0) & exact.any(-1)
    if bool(bad.any()):
        where = bad.nonzero()[0].tolist()
        n_exact = int(exact[tuple(where)].sum())
        raise ValueError(
            f"noise: {n_exact} observed entries have zero noise (variance <= "
            f"{EXACT_NOISE_EPS:g} eps of the predicted variance) and the innovation "
            f"covariance H Sigma H^T + Sigma_y is then singular (query..., component "
            f"{where}): exact observations cannot outnumber the basis weights of a DoF or "
            "repeat a phase, and the Cholesky jitter would decide p(k | y*). Give a noise "
            "variance > 0 (e.g. the model's obs_noise_, the default)")


def innovation(S: torch.Tensor, r: torch.Tensor, n_obs=None, checked: bool = True):
    """Factor the innovation covariance and score the innovation (eq. 18).

    Args:
        S: ``(..., m, m)`` innovation covariance ``H Sigma H^T + Sigma_y``.
        r: ``(..., m)`` innovation ``y* - H mu``.
        n_obs: number of real (unmasked) entries, broadcastable to ``(...)``; default m.
        checked: factor with jitter and a clear error (:func:`~.linalg.cholesky`); False
            for the streaming hot path (its caller checks the result).

    Returns:
        ``(L (..., m, m), z = L^{-1} r (..., m), log N(r; 0, S) (...))``.
    """
    L, info = torch.linalg.cholesky_ex(S)
    if checked and bool(info.any()):                      # jitter where needed, or the error
        L = cholesky(S, what=INNOVATION_WHAT)
    return (L, *_score(L, r, n_obs))


INNOVATION_WHAT = "innovation covariance H Sigma H^T + Sigma_y"


def _score(L: torch.Tensor, r: torch.Tensor, n_obs=None):
    """``(z = L^{-1} r, log N(r; 0, L L^T))`` (eq. 18) for :func:`innovation`."""
    z = torch.linalg.solve_triangular(L, r.unsqueeze(-1), upper=False).squeeze(-1)
    # log N(r; 0, S) = -z.z / 2 - sum log diag L - m log(2 pi) / 2
    half_logdet = torch.log(L.diagonal(dim1=-2, dim2=-1)).sum(-1)
    ll = torch.linalg.vecdot(z, z).mul_(-0.5).sub_(half_logdet)
    if n_obs is None:
        return z, ll.sub_(0.5 * r.shape[-1] * LOG_2PI)
    return z, ll - (0.5 * LOG_2PI) * n_obs


def mixture_probs(log_weights: torch.Tensor, log_likelihood: torch.Tensor) -> torch.Tensor:
    """``p(k | y*)`` (eq. 16) by log-sum-exp: ``(K,)`` and ``(..., K)`` -> ``(..., K)``."""
    return torch.softmax(log_likelihood + log_weights, -1)            # exp(a - logsumexp a)


def gain_vector(c: Conditioned, n_blocks: int) -> torch.Tensor:
    """``H^T alpha`` restricted to the observed blocks: ``(..., K, C*N)``."""
    if c.phi.ndim == 2 and c.alpha.ndim == 2:                           # one query
        return torch.matmul(c.alpha, h_rows(c.phi, c.pos, n_blocks))
    return scatter_blocks(c.alpha.unsqueeze(-1) * c.phi.unsqueeze(-3), c.pos, n_blocks)


def scatter_blocks(w: torch.Tensor, pos: torch.Tensor, n_blocks: int) -> torch.Tensor:
    """``H^T``-style sum of entry rows into their DoF blocks: ``sum_{j: pos_j = b} w_j``.

    Args:
        w: ``(..., m, N)`` one weighted basis row per entry (``alpha_j phi_j``).
        pos: ``(m,)`` long, each entry's block.
        n_blocks: the number of blocks.

    Returns:
        ``(..., n_blocks*N)``.
    """
    out = w.new_zeros(*w.shape[:-2], n_blocks, w.shape[-1])
    return out.index_add_(-2, pos, w).flatten(-2)


def cov_block(cov, rows, cols, D: int, N: int) -> torch.Tensor:
    """``Sigma[rows blocks, cols blocks]``: ``(..., K, R*N, C*N)``."""
    c = cov.reshape(*cov.shape[:-2], D, N, D, N).index_select(-4, rows).index_select(-2, cols)
    return c.reshape(*cov.shape[:-2], rows.shape[0] * N, cols.shape[0] * N)


def posterior_mean(mean, cov, c: Conditioned, rows, D: int, N: int) -> torch.Tensor:
    """Posterior mean (eq. 5) of the weights of DoFs ``rows``: ``(..., K, R*N)``."""
    mq = mean.reshape(*mean.shape[:-1], D, N).index_select(-2, rows).flatten(-2)
    return posterior_mean_rows(mq, cov_block(cov, rows, c.blocks, D, N), c)


def posterior_mean_rows(mean_rows, cov_rows_o, c: Conditioned) -> torch.Tensor:
    """Posterior mean (eq. 5) ``mu_R + Sigma[R, O] H_O^T alpha`` from the prior blocks.

    Args:
        mean_rows: ``(..., K, R*N)`` prior means of the weights of R DoFs.
        cov_rows_o: ``(..., K, R*N, C*N)`` their prior covariance with the observed DoFs
            ``c.blocks``; ``(K, R*N, C*N)`` when shared by all queries.
        c: the :class:`Conditioned` factors.

    Returns:
        ``(..., K, R*N)``.
    """
    u = gain_vector(c, c.blocks.shape[0])                                # (..., K, C*N)
    if cov_rows_o.ndim == 3 and u.ndim > 2:
        # a prior shared by all queries: K GEMMs, (K, B, C*N) @ (K, C*N, R*N)
        K, f = u.shape[-2:]
        gain = torch.bmm(u.reshape(-1, K, f).transpose(0, 1), cov_rows_o.transpose(-1, -2))
        gain = gain.transpose(0, 1).reshape(*u.shape[:-2], K, cov_rows_o.shape[-2])
    elif cov_rows_o.ndim == 3 and u.ndim == 2:                          # one query
        gain = torch.matmul(cov_rows_o, u.unsqueeze(-1)).squeeze(-1)
    else:
        gain = torch.einsum("...kfg,...kg->...kf", cov_rows_o, u)
    return mean_rows + gain


#: batches of at least this many queries form the posterior mean of their chosen
#: components by one GEMM per component over its queries (fewer multiply-adds than all K)
GROUP_MIN_QUERIES = 32


def component_mean_rows(mean_rows, cov_rows_o, c: Conditioned, component) -> torch.Tensor:
    """Posterior mean (eq. 5) of one component per query, ``C``, from the prior blocks.

    ``select_component(component, posterior_mean_rows(mean_rows, cov_rows_o, c))`` without
    the means of the other components: the gain ``Sigma_C[R, O] H_O^T alpha_C`` of each
    query is formed for its component only (eq. 19-20 read nothing else).

    Args:
        mean_rows: ``(K, R*N)`` prior means of the weights of R DoFs, shared by all queries,
            or ``(..., K, R*N)``.
        cov_rows_o: ``(K, R*N, C*N)`` their prior covariance with the observed DoFs
            ``c.blocks``, shared, or ``(..., K, R*N, C*N)``.
        c: the :class:`Conditioned` factors, batch ``...``.
        component: ``(...,)`` long, the component of each query.

    Returns:
        ``(..., R*N)``.
    """
    if cov_rows_o.ndim != 3 or mean_rows.ndim != 2:                     # per-query priors
        return select_component(component, posterior_mean_rows(mean_rows, cov_rows_o, c))
    alpha = select_component(component, c.alpha)                        # (..., m)
    if component.ndim == 0 and c.phi.ndim == 2:                         # one query
        k = int(component)
        h = h_rows(c.phi, c.pos, c.blocks.shape[0])                     # (m, C*N)
        return mean_rows[k] + torch.mv(cov_rows_o[k], torch.mv(h.transpose(0, 1), alpha))
    batch = component.shape
    u = scatter_blocks(alpha.unsqueeze(-1) * c.phi, c.pos, c.blocks.shape[0])  # (..., C*N)
    u = u.expand(*batch, u.shape[-1]).reshape(-1, u.shape[-1])          # (B, C*N)
    comp = component.reshape(-1)
    K = cov_rows_o.shape[0]
    if comp.shape[0] < GROUP_MIN_QUERIES or K == 1:
        gain = torch.bmm(u.unsqueeze(0).expand(K, *u.shape), cov_rows_o.transpose(-1, -2))
        out = mean_rows.index_select(0, comp) + gain.gather(
            0, comp.view(1, -1, 1).expand(1, -1, gain.shape[-1])).squeeze(0)
        return out.reshape(*batch, -1)
    out = mean_rows.index_select(0, comp)                               # (B, R*N)
    for k in range(K):                                 # one GEMM over each component's queries
        idx = (comp == k).nonzero().squeeze(-1)
        if idx.shape[0]:
            out.index_add_(0, idx, torch.mm(u.index_select(0, idx), cov_rows_o[k].transpose(0, 1)))
    return out.reshape(*batch, -1)


def update_factor(cov, c: Conditioned, cols, D: int, N: int) -> torch.Tensor:
    """``V = L^{-1} H Sigma[:, cols]`` so that ``Sigma+ = Sigma - V^T V``: ``(..., K, m, C*N)``."""
    A = h_times(c.phi, cov, c.dof_idx, D, N, cols)
    return torch.linalg.solve_triangular(c.chol, A, upper=False)
