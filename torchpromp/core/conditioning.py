"""Conditioning of Gaussian weight distributions on partial observations (eq. 5, 16-19).

The torch Gaussian conditioning kernel of the library: the batch :class:`Posterior`, its
recursive ``condition``, phase estimation and evaluation go through :func:`innovation` (the
log-likelihood of eq. 18 from the innovation covariance) and the products below. Two
compiled loops do the same math where torch's per-operator cost dominates, each tested equal
to this kernel (1e-10): :mod:`.online_kernels` (one observation vector at a time: the
:class:`OnlineConditioner` and the single-observation path of ``condition``) and
:mod:`.rows_kernel` (many small queries on a row table, :func:`condition_observed_rows`).

``H`` products (eq. 9): :mod:`.observation_rows`; trajectories (eq. 10, 19): :mod:`.trajectory`.

All functions accept leading batch dimensions ``...`` (independent queries) and a component
dimension ``K``; weight vectors have length ``d = D * N``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import torch

from . import rows_factor
from .linalg import LOG_2PI, cholesky, log_det_from_cholesky, symmetrize
from .observation_rows import (
    h_rows,
    h_times,
    h_vec,
    is_range,
    observed_blocks,
    row_table,
    times_h_t,
)
from .trajectory import select_component


# --------------------------------------------------------------------------- conditioning
@dataclass
class Conditioned:
    """Result of :func:`condition_gaussians`: the factors of eq. (5) and eq. (18).

    With ``S = H Sigma H^T + Sigma_y = L L^T``, ``z = L^{-1} (y* - H mu)`` and ``alpha =
    S^{-1} (y* - H mu) = L^{-T} z``: posterior mean ``mu + Sigma H^T alpha``, covariance
    ``Sigma - (L^{-1} H Sigma)^T (L^{-1} H Sigma)``. Both are formed lazily, and only for
    the DoFs a caller asks for; ``alpha`` too (on first access, or for one component per
    query by :meth:`component_alpha`).

    Attributes:
        phi: ``(..., m, N)`` basis rows (zero where missing).
        dof_idx: ``(m,)`` DoF of each entry.
        blocks: ``(C,)`` the distinct observed DoFs.
        pos: ``(m,)`` position of each entry's DoF in ``blocks``.
        chol: ``(..., K, m, m)`` L (possibly a view of a larger buffer).
        z: ``(..., K, m)`` the whitened innovation ``L^{-1} r`` (eq. 18).
        log_likelihood: ``(..., K)`` log p(y* | k), eq. (18).
        alpha: ``(..., K, m)`` ``S^{-1} r`` (computed on first access).
        h_cov: ``(..., K, m, C*N)`` ``H Sigma[:, O]`` on the observed blocks, kept only
            when asked for (``keep_products``), else None.
    """

    phi: torch.Tensor
    dof_idx: torch.Tensor
    blocks: torch.Tensor
    pos: torch.Tensor
    chol: torch.Tensor
    z: torch.Tensor | None
    log_likelihood: torch.Tensor | None
    h_cov: torch.Tensor | None = None

    @functools.cached_property
    def alpha(self) -> torch.Tensor:
        """``(..., K, m)`` ``S^{-1} r = L^{-T} z`` of every component (eq. 5)."""
        return back_solve(self.chol, self.z)

    def known_alpha(self, alpha: torch.Tensor) -> Conditioned:
        """Give ``alpha`` ``(..., K, m)`` computed elsewhere from the same factors (the
        streaming kernel's back substitution); returns ``self``."""
        self.__dict__["alpha"] = alpha
        return self

    def component_alpha(self, component: torch.Tensor) -> torch.Tensor:
        """``alpha`` of one component per query, ``(..., m)``: ``component`` ``(...,)``
        long; only those components' back substitutions are run (unless ``alpha`` is
        already known)."""
        if "alpha" in self.__dict__:
            if component.ndim == 0 and self.alpha.ndim == 2:    # one query: a view
                return self.alpha[int(component)]
            return select_component(component, self.alpha)
        if component.ndim == 0 and self.z.ndim == 2:          # one query: views, no gathers
            k = int(component)
            return back_solve(self.chol[k], self.z[k])
        return back_solve(select_component(component, self.chol),
                          select_component(component, self.z))


def back_solve(L: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """``alpha = L^{-T} z`` (so ``S^{-1} r`` for ``z = L^{-1} r``, eq. 5).

    Args:
        L: ``(..., m, m)`` lower Cholesky factors.
        z: ``(..., m)``.

    Returns:
        ``(..., m)``.
    """
    return torch.linalg.solve_triangular(L.transpose(-1, -2), z.unsqueeze(-1),
                                         upper=True).squeeze(-1)


def condition_gaussians(mean, cov, phi, dof_idx, y, mask, noise, D: int, N: int,
                        keep_products: bool = False) -> Conditioned:
    """Condition K Gaussians over weights on observations ``y* = H w + eps`` (eq. 5, 9, 18).

    Args:
        mean: ``(..., K, d)`` prior means; cov ``(..., K, d, d)`` prior covariances.
        phi: ``(..., m, N)`` basis row of each observation entry (``psi(z)`` for a
            position, ``psi'(z) / duration`` for a velocity).
        dof_idx: ``(m,)`` long, the DoF of each entry.
        y: ``(..., m)`` observed values (anything where ``mask`` is False).
        mask: ``(..., m)`` bool, True where an entry is observed.
        noise: ``(..., m, m)`` observation noise covariance ``Sigma_y*``.
        keep_products: keep ``H Sigma[:, O]`` in ``h_cov`` (for a caller that updates the
            covariance next, :func:`~.posterior_update.update_factor`).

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
                              y, mask, noise, N, keep_products)


#: a single query with ``C * m`` at most this (C observed DoFs, m entries) conditions by
#: dense products with ``H`` on the observed blocks (:func:`condition_observed`)
DENSE_MAX = 64


def condition_observed(mean_o, cov_oo, phi, dof_idx, y, mask, noise, N: int,
                       keep_products: bool = False) -> Conditioned:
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
        keep_products: keep ``H Sigma[:, O]`` in ``h_cov``.

    Returns:
        :class:`Conditioned` (as :func:`condition_gaussians`).
    """
    full = bool(mask.all())
    maskf = None if full else mask.to(mean_o.dtype)
    if not full:
        phi = phi * maskf[..., None]
    blocks, pos = observed_blocks(dof_idx)
    C = blocks.shape[0]
    if phi.ndim == 2 and cov_oo.ndim == 3 and mean_o.ndim == 2 and C * phi.shape[0] <= DENSE_MAX:
        # one query with few entries on a shared prior: H restricted to the observed
        # blocks (m, C*N) times the prior, two GEMMs instead of per-block gathers
        h = h_rows(phi, pos, C)                                         # (m, C*N)
        A_o = torch.matmul(h, cov_oo)
        out = _condition_tail(innovation_cov(A_o, h), torch.matmul(mean_o, h.transpose(0, 1)),
                              phi, dof_idx, blocks, pos, y, mask, maskf, noise)
    else:
        A_o = h_times(phi, cov_oo, pos, C, N)                           # (..., K, m, C*N)
        # batched queries: one GEMM per observed block; H's one-hot rows only where the
        # entries are not time-major
        S = times_h_t(A_o, phi, pos, C, N) if phi.ndim > 2 else None
        if S is None:
            S = innovation_cov(A_o, h_rows(phi, pos, C))
        out = _condition_tail(S, h_vec(phi, mean_o, pos, C, N), phi, dof_idx, blocks, pos, y,
                              mask, maskf, noise)
    if keep_products:
        out.h_cov = A_o
    return out


def condition_observed_rows(mean_o, cov_oo, phi, rows, row_idx, dof_idx, y, mask, noise,
                            N: int) -> Conditioned:
    """:func:`condition_observed` for many queries whose entries share few basis rows.

    ``H Sigma H^T`` and ``H mu`` (eq. 5, 18) of every query are gathered from the table
    of all distinct (basis row, observed DoF) pairs (:func:`~.observation_rows.row_table`),
    computed once, instead of per query: with U distinct rows and C observed DoFs the
    table has ``K (U C)^2`` entries, the per-query products ``B K m^2`` (times ``C N``).
    One gather (component-major, in LAPACK's column-major layout) builds each query's
    bordered innovation matrix ``[[S, r], [r^T, c]]`` ``(K, m+1, m+1)`` (``r = y* - H
    mu``, ``c`` a quarter of the dtype's largest number), the noise is added in place, and
    one in-place Cholesky factorization of it yields both ``L`` and, in its last row, ``z
    = L^{-1} r`` (eq. 18): the forward substitution of the factorization is the triangular
    solve, and ``c`` only enters the discarded ``L[m, m]``. ``alpha`` (eq. 5) is left to
    :class:`Conditioned` (for the components a caller asks for). Equal to
    :func:`condition_observed` (tested to 1e-10), with the same errors and jitter (the
    fallback factors ``S`` alone, as :func:`condition_observed` does). Where
    :func:`~.rows_factor.applies` (float64 CPU, every entry observed, a diagonal noise,
    enough matrices), the compiled :func:`~.rows_kernel.factor_rows` does the per-query
    work instead, reading the table directly, and gives ``alpha`` of every component too.

    Args:
        mean_o: ``(K, C*N)`` prior means of the C observed DoFs' weights.
        cov_oo: ``(K, C*N, C*N)`` their prior covariances.
        phi: ``(..., m, N)`` basis row of each entry, ``rows[row_idx]``.
        rows: ``(U, N)`` the distinct basis rows.
        row_idx: ``(..., m)`` long, each entry's row in ``rows``.
        dof_idx: ``(m,)`` long, the (model) DoF of each entry.
        y: ``(..., m)`` values.
        mask: ``(..., m)`` bool, True where observed.
        noise: ``(m, m)`` or ``(..., m, m)`` noise covariance ``Sigma_y*``.
        N: basis functions per DoF.

    Returns:
        :class:`Conditioned` (as :func:`condition_gaussians`); ``chol`` and ``z`` are
        views of the bordered factor.
    """
    full = bool(mask.all())
    blocks, pos = observed_blocks(dof_idx)
    C, U, K = blocks.shape[0], rows.shape[0] + 1, mean_o.shape[-2]
    # the table of the U-1 rows and a zero row, whose entry e on block 0 becomes the border
    # of the bordered matrix: H mu in its row, c in the corner (its column stays 0)
    G, hm = row_table(torch.nn.functional.pad(rows, (0, 0, 0, 1)), cov_oo, mean_o, C)
    e, W = U - 1, C * U                                 # (K, W, W), (K, W)
    G[:, e] = hm
    G[:, e, e] = torch.finfo(G.dtype).max / 4           # only L[m, m] reads it (discarded)
    batch, m = row_idx.shape[:-1], row_idx.shape[-1]
    # each query's entries and its border, (B, m+1); the flat index of entry (b, i, j)
    ap = torch.nn.functional.pad((pos * U + row_idx).reshape(-1, m), (0, 1), value=e)
    B = ap.shape[0]
    flat_y, flat_mask = y.expand(*batch, m).reshape(B, m), mask.expand(*batch, m).reshape(B, m)
    maskf = None if full else flat_mask.to(mean_o.dtype)
    R = _effective_noise(noise if noise.ndim == 2 else
                         noise.expand(*batch, m, m).reshape(B, m, m), maskf)
    diagonal = full and R.ndim == 2 and torch.equal(R, torch.diag(R.diagonal()))
    if not diagonal and (R.ndim > 2 or not torch.equal(R, R.transpose(-1, -2))):
        R = symmetrize(R)
    if diagonal and rows_factor.applies(B * K, m, G, hm, flat_y, R):
        fac = rows_factor.factor(G, hm, ap[:, :m], flat_y, R.diagonal())
        if fac is not None:                 # else not positive definite: the torch path
            Uc, z, alpha, ll = fac
            return Conditioned(phi, dof_idx, blocks, pos, Uc.mT.reshape(*batch, K, m, m),
                               z.reshape(*batch, K, m), ll.reshape(*batch, K)).known_alpha(
                                   alpha.reshape(*batch, K, m))
    if G.numel() < 2**31:                                # int32 indices: half the traffic
        ap = ap.to(torch.int32)
    idx = ((ap * W).unsqueeze(-1) + ap.unsqueeze(-2)).view(-1)   # (B (m+1)^2,) in a table

    def gather():
        """The bordered matrices ``(K, B, m+1, m+1)``: column-major views of the gather,
        one component's table at a time (LAPACK's layout; the table is symmetric up to
        rounding, and a factorization reads one triangle)."""
        out = G.new_empty(K, B * (m + 1) ** 2)
        for k in range(K):
            torch.index_select(G[k].view(-1), 0, idx, out=out[k])
        return out.view(K, B, m + 1, m + 1).mT

    def add_noise(S):                          # H Sigma H^T + Sigma_y, in place
        if diagonal:
            S.diagonal(dim1=-2, dim2=-1).add_(R.diagonal())
            return S
        if not full:                           # missing entries: rows of H are zero
            S.mul_(maskf[:, :, None] * maskf[:, None, :])
        return S.add_(R)

    Sa = gather()
    border = Sa[..., :m, m]                    # H mu, then r: contiguous in memory
    r, n_obs = _residual(border.transpose(0, 1), flat_y, flat_mask, maskf)  # (B, K, m)
    add_noise(Sa[..., :m, :m])
    border.copy_(r.transpose(0, 1))
    # factored in place (out= the input): no copy of the K B matrices; the upper factor
    # U = L^T, whose last column z is contiguous in LAPACK's layout
    Ua, info = torch.linalg.cholesky_ex(
        Sa, upper=True, out=(Sa, torch.empty(K, B, dtype=torch.int32, device=Sa.device)))
    La, info = Ua.mT.transpose(0, 1), info.transpose(0, 1)             # (B, K, ...)
    if bool(info.any()):            # exact entries (the clear error), else jitter where needed
        S = add_noise(gather()[..., :m, :m]).transpose(0, 1).reshape(*batch, K, m, m)
        check_exact_observations(S, R if R.ndim == 2 else R.reshape(*batch, m, m),
                                 flat_mask.reshape(*batch, m))
        L = cholesky(S, what=INNOVATION_WHAT)
        z, ll = _score(L, r.reshape(*batch, K, m),
                       None if n_obs is None else n_obs.reshape(*batch, 1))
    else:
        L, z = La[..., :m, :m], La[..., m, :m]
        ll = _log_density(L, z, n_obs)
    if not full:
        phi = phi * mask.to(mean_o.dtype)[..., None]
    return Conditioned(phi, dof_idx, blocks, pos, L.reshape(*batch, K, m, m),
                       z.reshape(*batch, K, m), ll.reshape(*batch, K))


def _effective_noise(noise, maskf):
    """The noise covariance of eq. (18) with missing entries (``maskf`` 0) decoupled from
    the rest at unit variance; ``noise`` itself when ``maskf`` is None (all observed)."""
    if maskf is None:
        return noise
    return noise * (maskf[..., :, None] * maskf[..., None, :]) + torch.diag_embed(1.0 - maskf)


def _residual(hmu, y, mask, maskf):
    """``(r, n_obs)``: the innovation ``y* - H mu`` ``(..., K, m)`` of eq. (18), 0 where
    missing, and the number of observed entries (None when ``maskf`` is None: all)."""
    if maskf is None:
        return y.unsqueeze(-2) - hmu, None
    r = torch.where(mask.unsqueeze(-2), y.unsqueeze(-2) - hmu,
                    torch.zeros((), dtype=hmu.dtype, device=hmu.device))
    return r, maskf.sum(-1, keepdim=True)


def _condition_tail(S, hmu, phi, dof_idx, blocks, pos, y, mask, maskf, noise) -> Conditioned:
    """Noise, residual, factorization and scores of eq. (5, 18) from ``H Sigma H^T``
    ``(..., K, m, m)`` and ``H mu`` ``(..., K, m)`` (of the masked rows); ``maskf`` None
    when every entry is observed."""
    R = _effective_noise(noise, maskf)
    r, n_obs = _residual(hmu, y, mask, maskf)
    S = symmetrize(S + R.unsqueeze(-3))
    L, info = torch.linalg.cholesky_ex(S)
    if bool(info.any()):            # exact entries (the clear error), else jitter where needed
        check_exact_observations(S, R, mask)
        L = cholesky(S, what=INNOVATION_WHAT)
    z, ll = _score(L, r, n_obs)
    return Conditioned(phi, dof_idx, blocks, pos, L, z, ll)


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


#: noise variances <= this x eps x the mean predicted variance count as zero (cholesky's jitter)
EXACT_NOISE_EPS = 1e6


def check_exact_observations(S: torch.Tensor, noise: torch.Tensor, mask: torch.Tensor) -> None:
    """Refuse exact (zero-noise) observations that make the innovation covariance singular.

    With zero noise an observation is an exact constraint ``y* = H w`` (eq. 9). More exact
    entries of a DoF than its N basis weights, a repeated phase, or phases so close that the
    basis rows are numerically dependent make ``S = H Sigma H^T + Sigma_y`` singular; the
    Cholesky jitter would then decide ``log p(y* | k)`` (eq. 18) and the component. Noise
    variances up to ``EXACT_NOISE_EPS * eps * mean(diag S)`` count as zero (one
    factorization, only when such entries exist).

    Args:
        S: ``(..., K, m, m)`` innovation covariance.
        noise: ``(..., m, m)`` (or ``(m, m)``) noise covariance of the entries.
        mask: ``(..., m)`` bool, True where an entry is observed.

    Raises:
        ValueError: some query has (numerically) zero-noise entries and a singular ``S``.
    """
    limit = EXACT_NOISE_EPS * torch.finfo(S.dtype).eps
    nd, sd = noise.diagonal(dim1=-2, dim2=-1), S.diagonal(dim1=-2, dim2=-1).abs()
    if float(nd.amin()) > limit * float(sd.amax()):
        return                          # every noise variance is above every query's tolerance
    tol = limit * sd.mean(-1, keepdim=True)                                   # (..., K, 1)
    exact = mask.unsqueeze(-2) & (nd.unsqueeze(-2) <= tol)
    if not bool(exact.any()):
        return
    info = torch.linalg.cholesky_ex(S)[1]                                     # (..., K)
    bad = (info > 0) & exact.any(-1)
    if bool(bad.any()):
        where = bad.nonzero()[0].tolist()
        n_exact = int(exact[tuple(where)].sum())
        q = f"query {tuple(where[:-1])}, " if len(where) > 1 else ""
        f64 = ", use float64 for noise this small" if S.dtype == torch.float32 else ""
        raise ValueError(
            f"noise: {n_exact} observed entries have zero noise (variance <= "
            f"{float(tol[tuple(where)]):.3g}: {EXACT_NOISE_EPS:g} x the {S.dtype} epsilon x "
            f"the predicted variance{f64}) and the innovation covariance H Sigma H^T + "
            f"Sigma_y is then singular ({q}component {where[-1]}): exact observations cannot "
            "outnumber the basis weights of a DoF, repeat a phase or lie so close that their "
            "basis rows are numerically dependent, and the Cholesky jitter would decide "
            "p(k | y*). Give a noise variance > 0 (e.g. the model's obs_noise_, the default)")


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
    return z, _log_density(L, z, n_obs)


def _log_density(L: torch.Tensor, z: torch.Tensor, n_obs=None) -> torch.Tensor:
    """``log N(r; 0, L L^T)`` from ``z = L^{-1} r`` (eq. 18): ``-z.z / 2 - sum log diag L
    - n_obs log(2 pi) / 2`` (``n_obs`` default m)."""
    half_logdet = 0.5 * log_det_from_cholesky(L)          # exactly sum log diag L
    ll = torch.linalg.vecdot(z, z).mul_(-0.5).sub_(half_logdet)
    if n_obs is None:
        return ll.sub_(0.5 * z.shape[-1] * LOG_2PI)
    return ll - (0.5 * LOG_2PI) * n_obs


def mixture_probs(log_weights: torch.Tensor, log_likelihood: torch.Tensor) -> torch.Tensor:
    """``p(k | y*)`` (eq. 16) by log-sum-exp: ``(K,)`` and ``(..., K)`` -> ``(..., K)``."""
    return torch.softmax(log_likelihood + log_weights, -1)            # exp(a - logsumexp a)


def cov_block(cov, rows, cols, D: int, N: int) -> torch.Tensor:
    """``Sigma[rows blocks, cols blocks]``: ``(..., K, R*N, C*N)``."""
    c = cov.reshape(*cov.shape[:-2], D, N, D, N)
    if not is_range(rows, D):                       # all blocks in order: no copy
        c = c.index_select(-4, rows)
    if not is_range(cols, D):
        c = c.index_select(-2, cols)
    return c.reshape(*cov.shape[:-2], rows.shape[0] * N, cols.shape[0] * N)
