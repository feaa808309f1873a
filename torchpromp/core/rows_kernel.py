"""Compiled factorization of many small innovation matrices gathered from a row table.

:func:`~torchpromp.core.conditioning.condition_observed_rows` conditions B queries of m
entries each on K components whose ``H Sigma H^T`` and ``H mu`` (eq. 5, 18) are gathered
from the table of all distinct (basis row, observed DoF) pairs
(:func:`~torchpromp.core.observation_rows.row_table`). On the sizes of a batch of
controller queries (B = 1,000, K = 3, m = 15) the torch form of the per-query work -- the
gather, the noise, a batched LAPACK factorization, the zeroing of the other triangle, the
triangular solve and the log-determinant -- is a dozen operators over ``B K (m + 1)^2``
entries, several milliseconds. :func:`factor_rows` does the same per ``(query,
component)`` in one compiled loop that reads the table directly: the upper Cholesky factor
``U`` (``S = U^T U``) by right-looking row updates (every inner loop an ``axpy`` over a
contiguous row, as in :mod:`torchpromp.core.online_kernels`), ``z = U^{-T} r`` and
``log N(r; 0, S)`` (eq. 18).

It is taken only where it gives what the torch path gives (:mod:`~.rows_factor`: float64
CPU tensors without gradients, every entry observed, a diagonal noise) and is tested equal
to it (1e-10, ``tests/unit/test_batched_fast_path.py``). A matrix that is not positive definite is
reported, and the caller then runs the torch path, with its clear error or jitter.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .linalg import LOG_2PI

__all__ = ["CHUNK", "factor_rows", "warm_up"]

_WARM = []


#: matrices factored together, the innermost (vectorized) dimension of the work buffer
CHUNK = 32


@numba.njit(cache=True, nogil=True)
def factor_rows(G, hm, ap, y, noise, U, z, alpha, ll):  # pragma: no cover (compiled)
    """Factor every query's innovation covariance under every component.

    For query b and component k, ``S[i, j] = G[k, ap[b, i], ap[b, j]] + noise[i] [i = j]``
    (its lower triangle is read, ``j <= i``), ``r[i] = y[b, i] - hm[k, ap[b, i]]``; then
    ``S = U^T U`` (U upper triangular, zero below its diagonal), ``z = U^{-T} r``,
    ``alpha = U^{-1} z = S^{-1} r`` (eq. 5) and ``ll[b, k] = -z.z / 2 - sum log U_ii -
    m log(2 pi) / 2`` (eq. 18).

    :data:`CHUNK` matrices are gathered into one ``(m, m, CHUNK)`` buffer and factored
    together, right-looking: every operation of one factorization is a loop over the
    matrices of the chunk (contiguous, vectorized), and the buffer stays in cache.

    Args:
        G: ``(K, W, W)`` float64 table of ``H Sigma H^T`` entries.
        hm: ``(K, W)`` float64 table of ``H mu`` entries.
        ap: ``(B, m)`` int64 table index of each entry.
        y: ``(B, m)`` float64 observed values.
        noise: ``(m,)`` float64 noise variances (shared by the queries).
        U: ``(B, K, m, m)`` float64 output factors.
        z: ``(B, K, m)`` float64 output ``U^{-T} r``.
        alpha: ``(B, K, m)`` float64 output ``S^{-1} r``.
        ll: ``(B, K)`` float64 output log-likelihoods.

    Returns:
        -1, or the flat index ``b * K + k`` of a matrix that is not positive definite
        (the outputs are then undefined).
    """
    B, m = ap.shape
    K, W = G.shape[0], G.shape[2]
    Gf = G.reshape(-1)
    CH = CHUNK
    work = np.empty((m, m, CH))
    zw = np.empty((m, CH))
    idx = np.empty((m, CH), np.int64)
    base = np.empty(CH, np.int64)
    inv = np.empty(CH)
    prod = np.empty(CH)
    logs = np.empty(CH)
    for c0 in range(0, B * K, CH):
        n = min(CH, B * K - c0)
        for t in range(n):
            b, k = divmod(c0 + t, K)
            base[t] = k * W * W
            for i in range(m):
                idx[i, t] = ap[b, i]
                zw[i, t] = y[b, i] - hm[k, ap[b, i]]
            prod[t] = 1.0
            logs[t] = 0.0
        for i in range(m):                            # the upper triangles of S
            for j in range(i, m):
                for t in range(n):                    # S[j, i]: the lower triangle
                    work[i, j, t] = Gf[base[t] + idx[j, t] * W + idx[i, t]]
            for t in range(n):
                work[i, i, t] += noise[i]
        for p in range(m):                            # right-looking: row p is final
            for t in range(n):
                d = work[p, p, t]
                if not d > 0.0:
                    return c0 + t
                d = math.sqrt(d)
                inv[t] = 1.0 / d
                q = prod[t] * d                       # sum log U_ii, one log per matrix
                if q > 1e150 or q < 1e-150:
                    logs[t] += math.log(q)
                    q = 1.0
                prod[t] = q
            for j in range(p, m):
                for t in range(n):
                    work[p, j, t] *= inv[t]
            for t in range(n):
                zw[p, t] *= inv[t]
            for q in range(p + 1, m):                 # S[q, q:] -= U[p, q] U[p, q:]
                for j in range(q, m):
                    for t in range(n):
                        work[q, j, t] -= work[p, q, t] * work[p, j, t]
                for t in range(n):
                    zw[q, t] -= work[p, q, t] * zw[p, t]
        for t in range(n):
            b, k = divmod(c0 + t, K)
            Uk = U[b, k]
            zk = z[b, k]
            s = 0.0
            for i in range(m):
                for j in range(i):
                    Uk[i, j] = 0.0
                for j in range(i, m):
                    Uk[i, j] = work[i, j, t]
                zk[i] = zw[i, t]
                s += zw[i, t] * zw[i, t]
            ll[b, k] = -0.5 * s - (logs[t] + math.log(prod[t])) - 0.5 * m * LOG_2PI
        for p in range(m - 1, -1, -1):                # alpha = U^{-1} z, in zw
            for t in range(n):
                zw[p, t] /= work[p, p, t]
            for q in range(p):
                for t in range(n):
                    zw[q, t] -= work[q, p, t] * zw[p, t]
        for t in range(n):
            b, k = divmod(c0 + t, K)
            ak = alpha[b, k]
            for i in range(m):
                ak[i] = zw[i, t]
    return -1


def warm_up() -> None:
    """Compile (or load from the on-disk cache) :func:`factor_rows` once per process."""
    if _WARM:
        return
    G, hm = np.eye(2)[None].copy(), np.zeros((1, 2))
    ap, y, noise = np.zeros((1, 1), dtype=np.int64), np.zeros((1, 1)), np.ones(1)
    factor_rows(G, hm, ap, y, noise, np.empty((1, 1, 1, 1)), np.empty((1, 1, 1)),
                np.empty((1, 1, 1)), np.empty((1, 1)))
    _WARM.append(True)
