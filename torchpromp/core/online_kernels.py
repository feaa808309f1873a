"""Compiled kernels of the streaming update of :class:`~torchpromp.OnlineConditioner`.

The online step is a rank-P Kalman update (eq. 5) of K small Gaussians over the observed
DoFs' weights, the per-component marginal likelihood of the observation (eq. 18), the
responsibilities (eq. 16) and the output DoFs' mean trajectory of the most probable
component (eq. 19-20). On the problem sizes of a controller (K = 3, P = 3, N = 20: a
``(3, 60, 61)`` state) each numpy or LAPACK call costs microseconds of dispatch, so the
numpy form of this step (about 20 calls) took 90-120 us per update on the 2-core machine
of ``bench/bench_core.py`` (b). Here the same math runs as two numba-compiled loops
(:func:`innovation` checks and scores an observation without touching the state,
:func:`commit` applies it and writes the mean), 15-25 us.

The loops are ordered so that every inner loop is an ``axpy`` over a contiguous row (no
floating-point reductions in the innermost loop: without ``fastmath`` those cannot be
vectorized). They hold the GIL released (``nogil``), so a controller thread does not block
the interpreter. They are compiled on first use and cached on disk (``cache=True``).

These functions are the *only* implementation of the streaming step; they are tested equal
to the batch torch kernel (:func:`torchpromp.core.conditioning.condition_gaussians`) and to
a dense numpy reference (1e-10).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .linalg import LOG_2PI

__all__ = ["commit", "innovation", "output_mean", "warm_up"]

_WARM = []


@numba.njit(cache=True, nogil=True)
def _rows_times_state(Zk, psi, seen, Wk):  # pragma: no cover (compiled)
    """``Wk = H Zk`` with ``H = I_P (x) psi^T`` (eq. 9); a row of an unseen DoF is 0."""
    N = psi.shape[0]
    PN1 = Zk.shape[1]
    for p in range(Wk.shape[0]):
        Wp = Wk[p]
        Wp[:] = 0.0
        if not seen[p]:                                       # its row of H is 0
            continue
        for n in range(N):
            a = psi[n]
            row = Zk[p * N + n]
            for j in range(PN1):
                Wp[j] += a * row[j]


@numba.njit(cache=True, nogil=True)
def _cholesky_logdet(L):  # pragma: no cover (compiled)
    """``L L^T = A`` in place from the lower part of ``A (P, P)`` (upper part zeroed);
    returns ``log det L``, or NaN where ``A`` is not positive definite."""
    P = L.shape[0]
    logdet = 0.0
    for j in range(P):
        d = L[j, j]
        for m in range(j):
            d -= L[j, m] * L[j, m]
        if not d > 0.0:                                       # NaN fails too
            return math.nan
        d = math.sqrt(d)
        L[j, j] = d
        logdet += math.log(d)
        for i in range(j + 1, P):
            s = L[i, j]
            for m in range(j):
                s -= L[i, m] * L[j, m]
            L[i, j] = s / d
            L[j, i] = 0.0
    return logdet


@numba.njit(cache=True, nogil=True)
def _forward_solve(L, Wk, Xk):  # pragma: no cover (compiled)
    """``Xk = L^{-1} Wk`` by forward substitution, ``L (P, P)`` lower triangular."""
    PN1 = Wk.shape[1]
    for p in range(L.shape[0]):
        Xp = Xk[p]
        Xp[:] = Wk[p]
        for m in range(p):
            a = L[p, m]
            Xm = Xk[m]
            for j in range(PN1):
                Xp[j] -= a * Xm[j]
        inv = 1.0 / L[p, p]
        for j in range(PN1):
            Xp[j] *= inv


@numba.njit(cache=True, nogil=True)
def innovation(Z, psi, y, r, ll, logw, W, X, ll_new, probs, chol,
               alpha):  # pragma: no cover (compiled)
    """Score one observation against every component; the state is not changed.

    For each component k, with ``H = I_P (x) psi^T`` (eq. 9) and the state
    ``Z[k] = [S_k | m_k]``: ``W = H Z[k]``, the innovation covariance
    ``S_y = H S_k H^T + diag(r)`` and its Cholesky factor ``L``, then
    ``X[k] = L^{-1} [H S_k | H m_k - y]`` and
    ``ll_new[k] = ll[k] + log N(y; H m_k, S_y)`` (eq. 18), and the responsibilities
    ``probs = softmax(ll_new + logw)`` (eq. 16).

    Args:
        Z: ``(K, PN, PN + 1)`` float64 state ``[S_oo | m_o]`` per component (read only).
        psi: ``(N,)`` basis row ``psi(z)`` (eq. 1).
        y: ``(P,)`` observed positions; a NaN entry is missing (its DoF is not observed at
            this step: the update and eq. (18) are those of the other entries, exactly).
        r: ``(P,)`` observation noise variances.
        ll: ``(K,)`` log-likelihood of the observations so far.
        logw: ``(K,)`` log mixture weights.
        W: ``(K, P, PN + 1)`` work buffer.
        X: ``(K, P, PN + 1)`` output, ``L^{-1} [H S | H m - y]`` per component.
        ll_new: ``(K,)`` output, the log-likelihood with this observation.
        probs: ``(K,)`` output, ``p(k | observations)``.
        chol: ``(K, P, P)`` output, the lower Cholesky factors ``L`` (upper part 0).
        alpha: ``(K, P)`` output, ``S_y^{-1} (y - H m_k) = L^{-T} z`` (eq. 5) with
            ``z = L^{-1} (y - H m_k)``.

    Returns:
        The most probable component C (>= 0); ``-(k + 1)`` when ``S_y`` of component k is
        not positive definite; ``-(K + 1)`` when the log-likelihood is not finite.
    """
    K, PN, _ = Z.shape
    N = psi.shape[0]
    P = PN // N
    seen = np.empty(P, dtype=np.bool_)                        # NaN = a missing entry
    n_seen = 0
    for p in range(P):
        seen[p] = y[p] == y[p]
        n_seen += seen[p]
    for k in range(K):
        L = chol[k]
        Wk = W[k]
        Zk = Z[k]
        _rows_times_state(Zk, psi, seen, Wk)                  # W = H [S | m]
        for p in range(P):                                    # S_y = W_S H^T + R
            for q in range(P):
                s = 0.0
                if seen[p] and seen[q]:
                    for n in range(N):
                        s += Wk[p, q * N + n] * psi[n]
                L[p, q] = s
            if seen[p]:
                L[p, p] += r[p]
                Wk[p, PN] -= y[p]                             # -residual: H m - y
            else:                  # a unit row of S_y: no gain, no term of eq. (18)
                L[p, p] = 1.0
        logdet = _cholesky_logdet(L)                          # S_y = L L^T in place
        if math.isnan(logdet):                                # not positive definite
            return -(k + 1)
        Xk = X[k]
        _forward_solve(L, Wk, Xk)                             # X = L^{-1} W
        q2 = 0.0
        for p in range(P):
            q2 += Xk[p, PN] * Xk[p, PN]
        ak = alpha[k]                                         # L^T ak = z = -X[:, PN]
        for p in range(P - 1, -1, -1):
            s = -Xk[p, PN]
            for m in range(p + 1, P):
                s -= L[m, p] * ak[m]
            ak[p] = s / L[p, p]
        ll_new[k] = ll[k] - 0.5 * (q2 + 2.0 * logdet + n_seen * LOG_2PI)
    amax = -np.inf
    for k in range(K):
        amax = max(amax, ll_new[k] + logw[k])
    total = 0.0
    C = 0
    for k in range(K):
        e = math.exp(ll_new[k] + logw[k] - amax)
        probs[k] = e
        total += e
        if e > probs[C]:
            C = k
    if not (math.isfinite(ll_new[C]) and math.isfinite(total)):
        return -(K + 1)
    for k in range(K):
        probs[k] /= total
    return C


@numba.njit(cache=True, nogil=True)
def output_mean(Z, k, mu_o, mu_q, Bt, phiT, out):  # pragma: no cover (compiled)
    """The output DoFs' mean trajectory of component k (eq. 19):
    ``psi(z_out)^T (mu_q + B (m_o - mu_o))``.

    Args:
        Z: ``(K, PN, PN + 1)`` state; its last column is ``m_o``.
        k: the component.
        mu_o: ``(K, PN)`` prior mean of the observed weights.
        mu_q: ``(K, N Q)`` prior mean of the output weights, basis-major (``n Q + q``).
        Bt: ``(K, PN, N Q)`` regression ``Sigma_qo Sigma_oo^{-1}``, transposed, its
            columns basis-major.
        phiT: ``(N, T)`` output basis ``psi(z_out)^T``.
        out: ``(T, Q)`` output.
    """
    PN = Z.shape[1]
    N, T = phiT.shape
    Q = out.shape[1]
    NQ = N * Q
    w = mu_q[k].copy()                                        # (N Q,), basis-major
    for i in range(PN):
        d = Z[k, i, PN] - mu_o[k, i]
        B = Bt[k, i]
        for a in range(NQ):
            w[a] += B[a] * d
    outT = np.zeros((Q, T))                                   # rows of T: long axpys
    for n in range(N):
        ph = phiT[n]
        for q in range(Q):
            a = w[n * Q + q]
            o = outT[q]
            for t in range(T):
                o[t] += a * ph[t]
    for t in range(T):
        for q in range(Q):
            out[t, q] = outT[q, t]


@numba.njit(cache=True, nogil=True)
def commit(Z, X, ll, ll_new, C, mu_o, mu_q, Bt, phiT, out):  # pragma: no cover (compiled)
    """Apply a scored observation: ``[S | m] -= V^T [V | L^{-1} (Hm - y)]`` with
    ``V = L^{-1} H S`` (eq. 5: ``S - V^T V`` and ``m + V^T L^{-1} (y - H m)``), take the
    new log-likelihood, and write the mean of component C (:func:`output_mean`).

    Args:
        Z: ``(K, PN, PN + 1)`` state, updated in place (stays exactly symmetric).
        X: ``(K, P, PN + 1)`` from :func:`innovation`.
        ll: ``(K,)`` log-likelihood, overwritten by ``ll_new``.
        ll_new: ``(K,)`` from :func:`innovation`.
        C: the component whose mean is written.
        mu_o: see :func:`output_mean`.
        mu_q: see :func:`output_mean`.
        Bt: see :func:`output_mean`.
        phiT: see :func:`output_mean`.
        out: ``(T, Q)`` output.
    """
    K, PN, PN1 = Z.shape
    P = X.shape[1]
    for k in range(K):
        Xk = X[k]
        for i in range(PN):
            row = Z[k, i]
            for p in range(P):
                a = Xk[p, i]
                Xp = Xk[p]
                for j in range(PN1):
                    row[j] -= a * Xp[j]
        ll[k] = ll_new[k]
    output_mean(Z, C, mu_o, mu_q, Bt, phiT, out)


def warm_up() -> None:
    """Compile (or load from the on-disk cache) the kernels once per process, on tiny
    arrays of the same types and layouts as the conditioner's buffers, so that no update
    pays for it (the first compilation takes seconds, a cached load a fraction of one)."""
    if _WARM:
        return
    K, P, N, T = 1, 1, 2, 3
    PN = P * N
    Z = np.concatenate([np.eye(PN)[None], np.zeros((K, PN, 1))], -1)
    psi, y, r, ll, logw = np.full(N, 0.5), np.zeros(P), np.ones(P), np.zeros(K), np.zeros(K)
    W, X = np.empty((K, P, PN + 1)), np.empty((K, P, PN + 1))
    ll_new, probs = np.empty(K), np.empty(K)
    C = innovation(Z, psi, y, r, ll, logw, W, X, ll_new, probs, np.empty((K, P, P)),
                   np.empty((K, P)))
    commit(Z, X, ll, ll_new, max(int(C), 0), np.zeros((K, PN)), np.zeros((K, N)),
           np.zeros((K, PN, N)), np.zeros((N, T)), np.empty((T, 1)))
    _WARM.append(True)
