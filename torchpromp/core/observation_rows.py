"""The rows of the observation matrix ``H`` (eq. 9) and the products with them.

``H`` is never built densely: an observation entry ``j`` (a phase, a DoF ``d_j`` and a
kind, position or velocity) is a basis row ``phi_j`` (N,) acting on the N weights of DoF
``d_j`` (the DoF-major layout of eq. 8), so every product with ``H`` is a gather over DoF
blocks followed by an einsum over the N basis functions. All functions accept leading
batch dimensions ``...`` and a component dimension ``K``; ``d = D * N``.
"""

from __future__ import annotations

import torch

from .cache_keys import version


# --------------------------------------------------------------------------- H products
class _EntryInfo:
    """What the H products need to know of a ``dof_idx`` (cached per distinct tuple)."""

    def __init__(self, idx: torch.Tensor):
        vals = idx.tolist()
        uniq = sorted(set(vals))
        P, m = len(uniq), len(vals)
        where = {d: i for i, d in enumerate(uniq)}
        dev = idx.device
        self.blocks = torch.tensor(uniq, dtype=torch.long, device=dev)
        self.pos = torch.tensor([where[d] for d in vals], dtype=torch.long, device=dev)
        self.n_distinct = P
        # entries time-major over the same P DoFs (the usual case)?
        self.time_major = m % P == 0 and all(vals[i] == vals[i % P] for i in range(m))
        self.first = idx[:P].clone()
        self.identity = vals[:P] == list(range(P))
        self.onehot = {}
        self.tensors = (self.blocks, self.pos, self.first)
        self.versions = tuple(version(t) for t in self.tensors)

    def valid(self) -> bool:
        return tuple(version(t) for t in self.tensors) == self.versions


_ENTRY_CACHE: dict = {}
#: id(tensor) -> (tensor, its version, info): the same (cached) index tensor is looked up
#: without reading its values; the tensor is held, so its id is not reused while cached
_ENTRY_BY_ID: dict = {}


def _entry_info(idx: torch.Tensor) -> _EntryInfo:
    hit = _ENTRY_BY_ID.get(id(idx))
    if hit is not None and hit[0] is idx and hit[1] == version(idx) and hit[2].valid():
        return hit[2]
    key = (tuple(idx.tolist()), str(idx.device))
    info = _ENTRY_CACHE.get(key)
    if info is None or not info.valid():
        if len(_ENTRY_CACHE) > 256:
            _ENTRY_CACHE.clear()
        info = _ENTRY_CACHE[key] = _EntryInfo(idx)
    if len(_ENTRY_BY_ID) > 256:
        _ENTRY_BY_ID.clear()
    _ENTRY_BY_ID[id(idx)] = (idx, version(idx), info)
    return info


def is_range(idx: torch.Tensor, n: int) -> bool:
    """True when the long index ``idx`` is ``0, 1, ..., n-1`` (cached per index tensor):
    selecting with it is the identity, so the caller can skip the copy."""
    if idx.shape[0] != n:
        return False
    info = _entry_info(idx)
    return info.identity and info.n_distinct == n


def h_times(phi: torch.Tensor, cov: torch.Tensor, dof_idx, D: int, N: int,
            cols=None) -> torch.Tensor:
    """``H Sigma[:, cols]``: phi ``(..., m, N)``, cov ``(..., K, d, d)`` -> ``(..., K, m, C*N)``.

    ``cols`` (``(C,)`` DoF indices, default all D) restricts the columns to those DoFs'
    blocks. Only the DoF rows of the m entries are gathered; H itself is never built.
    """
    m = dof_idx.shape[0]
    info = _entry_info(dof_idx)
    P = info.n_distinct
    if info.time_major:
        # entries are time-major over the same P DoFs (the usual case): gather P blocks,
        # not one block per entry
        c = cov.reshape(*cov.shape[:-2], D, N, D, N)
        if not (info.identity and P == D):
            c = c.index_select(-4, info.first)
        if cols is not None and not is_range(cols, D):
            c = c.index_select(-2, cols)
        c = c.flatten(-2)                                                # (..., K, P, N, f)
        ph = phi.reshape(*phi.shape[:-2], m // P, P, N)
        if c.ndim == 4 and ph.ndim == 3:                        # one query: P matmuls
            out = torch.matmul(ph.transpose(0, 1), c).transpose(-2, -3)  # (K, n, P, f)
        elif c.ndim == 4:                                                # a shared prior
            out = torch.einsum("...npa,kpaf->...knpf", ph, c)
        else:
            # per-query priors: one GEMM per (query, component, DoF) on the covariance as
            # it lies in memory (the einsum copied the whole covariance into its layout)
            out = torch.matmul(ph.transpose(-2, -3).unsqueeze(-4), c).transpose(-2, -3)
        return out.reshape(*out.shape[:-3], m, out.shape[-1])
    c = cov.reshape(*cov.shape[:-2], D, N, D, N).index_select(-4, dof_idx)  # (..., K, m, N, D, N)
    if cols is not None and not is_range(cols, D):
        c = c.index_select(-2, cols)
    rows = c.flatten(-2)                                                 # (..., K, m, N, C*N)
    if rows.ndim != 4:
        return torch.einsum("...mn,...kmnf->...kmf", phi, rows)
    # a prior shared by all queries: one batched matmul per entry, (m, B, N) @ (m, N, K*CN)
    K, m, _, f = rows.shape
    batch = phi.shape[:-2]
    ph = phi.reshape(-1, m, N).transpose(0, 1)
    out = torch.bmm(ph, rows.permute(1, 2, 0, 3).reshape(m, N, K * f))
    return out.reshape(m, -1, K, f).permute(1, 2, 0, 3).reshape(*batch, K, m, f)


def times_h_t(A: torch.Tensor, phi: torch.Tensor, pos: torch.Tensor, n_blocks: int, N: int):
    """``A H^T`` for entries time-major over the same blocks, else None (eq. 5, 18).

    ``H`` holds entry ``j``'s basis row ``phi_j`` in block ``pos[j]``, so ``(A H^T)[i, j] =
    sum_a A[i, pos[j] N + a] phi_j[a]``: one GEMM per block over its N basis functions
    instead of a product with all ``n_blocks`` blocks of the one-hot rows
    (:func:`h_rows`), ``n_blocks`` times fewer operations.

    Args:
        A: ``(..., K, m', n_blocks*N)``, e.g. ``H Sigma[:, O]`` (:func:`h_times`).
        phi: ``(..., m, N)`` basis rows (leading dims broadcast with A's).
        pos: ``(m,)`` long, each entry's block.
        n_blocks: the number of blocks.
        N: basis functions per block.

    Returns:
        ``(..., K, m', m)``, or None when the entries are not time-major (the caller then
        multiplies by :func:`h_rows`).
    """
    info = _entry_info(pos)
    if not info.time_major:
        return None
    P, m = info.n_distinct, pos.shape[0]
    a = A.reshape(*A.shape[:-1], n_blocks, N)
    if not (info.identity and P == n_blocks):
        a = a.index_select(-2, info.first)                              # (..., K, m', P, N)
    ph = phi.reshape(*phi.shape[:-2], m // P, P, N)
    out = torch.einsum("...kipa,...tpa->...kitp", a, ph)
    return out.reshape(*out.shape[:-2], m)


def h_vec(phi: torch.Tensor, vec: torch.Tensor, dof_idx, D: int, N: int) -> torch.Tensor:
    """``H v``: phi ``(..., m, N)``, vec ``(..., K, d)`` -> ``(..., K, m)``."""
    v = vec.reshape(*vec.shape[:-1], D, N).index_select(-2, dof_idx)   # (..., K, m, N)
    if phi.ndim == 2:                                                   # one query
        return (v * phi).sum(-1)
    return torch.einsum("...mn,...kmn->...km", phi, v)


def h_rows(phi: torch.Tensor, pos: torch.Tensor, n_blocks: int) -> torch.Tensor:
    """The m rows of ``H`` restricted to ``n_blocks`` DoF blocks: ``(..., m, n_blocks*N)``;
    entry j holds ``phi_j`` in block ``pos[j]`` (only observed entries, never all steps)."""
    cache = _entry_info(pos).onehot
    key = (int(n_blocks), phi.dtype)
    onehot = cache.get(key)
    if onehot is None:
        onehot = cache[key] = torch.nn.functional.one_hot(pos, n_blocks).to(phi.dtype)
    return (phi.unsqueeze(-2) * onehot.unsqueeze(-1)).flatten(-2)


def observed_blocks(dof_idx: torch.Tensor):
    """The distinct DoFs ``O`` of the entries and each entry's position in ``O``.

    Args:
        dof_idx: ``(m,)`` long DoF of each entry.

    Returns:
        ``(blocks (C,) sorted, pos (m,))`` with ``blocks[pos] == dof_idx``; cached per
        distinct ``dof_idx`` (treat them as read-only).
    """
    info = _entry_info(dof_idx)
    return info.blocks, info.pos


def row_table(rows: torch.Tensor, cov_oo: torch.Tensor, mean_o: torch.Tensor, n_blocks: int):
    """``H Sigma H^T`` and ``H mu`` (eq. 5, 18) for the table of all (basis row, block) pairs.

    Entry ``(c, u)`` of the table is the row of ``H`` that holds ``rows[u]`` in DoF block
    ``c``, at table index ``c * U + u``; one query's entries are gathered from it
    (``condition_observed_rows``). Per block pair ``(c, c')`` the table is
    ``rows Sigma[c, c'] rows^T``: two GEMMs over the N basis functions, never the one-hot
    rows of all C blocks.

    Args:
        rows: ``(U, N)`` the distinct basis rows.
        cov_oo: ``(K, C*N, C*N)`` prior covariances of the C observed DoFs' weights.
        mean_o: ``(K, C*N)`` their prior means.
        n_blocks: C.

    Returns:
        ``(G (K, C*U, C*U), hm (K, C*U))``. ``G`` is symmetric up to rounding (the
        factorizations read its lower triangle only).
    """
    U, N = rows.shape
    K, C = cov_oo.shape[0], int(n_blocks)
    # Y[k, c, n, (c', u')] = sum_n' Sigma_k[c n, c' n'] rows[u', n']
    Y = torch.matmul(cov_oo.reshape(K, C * N * C, N), rows.transpose(0, 1))
    Y = Y.reshape(K, C, N, C * U)
    G = torch.matmul(rows, Y)                                  # (K, C, U, C*U)
    hm = torch.matmul(mean_o.reshape(K, C, N), rows.transpose(0, 1))   # (K, C, U)
    return G.reshape(K, C * U, C * U), hm.reshape(K, C * U)
