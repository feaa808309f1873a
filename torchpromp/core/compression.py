"""Long observation sequences compressed to their sufficient statistics (eq. 5, 9, 18).

A recording observed at a high rate gives many more entries than weights: 480 samples of
12 DoFs (4 s at 120 Hz) are m = 5,760 entries of ``y*``, against 12 x 20 observed
weights. Conditioning in the innovation form of eq. (5) then factors an ``m x m`` matrix
per component (O(m^3): tens of seconds, gigabytes). But with noise that is independent
across entries (the default: one variance per DoF), what the entries of DoF p say about
its weights ``w_p`` is exactly contained in N numbers. Whitened by the noise,
``y~_p = Phi~_p w_p + e`` with ``e ~ N(0, I)``; with the thin QR factorization
``Phi~_p = Q_p R_p`` (``Q_p`` ``(n_p, N)`` orthonormal) and ``U_p = [Q_p, Q_perp]``
orthogonal,

* ``Q_p^T y~_p = R_p w_p + Q_p^T e``: N pseudo-observations with rows ``R_p`` and unit,
  independent noise (``Q_p^T Q_p = I``);
* ``Q_perp^T y~_p = Q_perp^T e`` does not depend on the weights (``Q_perp^T Phi~_p = 0``)
  and is independent of the rest: it contributes the same constant
  ``log N(Q_perp^T y~_p; 0, I)`` to ``log p(y* | k)`` of every component.

So conditioning on the ``N P`` pseudo-observations gives *exactly* the posterior of eq. (5)
and, with the constant and the whitening's Jacobian ``-sum log sigma_j`` added, exactly
the log-likelihood of eq. (18): the joint density of all m entries, at O(P n N^2) for the
QR factorizations plus the conditioning of ``N P`` entries. Missing entries (NaN) are left
out of their DoF's rows (moved below the observed ones, so that the factorization never
mixes them in). Tested equal to the uncompressed conditioning (1e-10).
"""

from __future__ import annotations

import torch

from .conditioning import EXACT_NOISE_EPS
from .linalg import LOG_2PI
from .shapes import broadcast_shapes

__all__ = ["MIN_STEPS_PER_BASIS", "compress_positions", "may_be_exact", "predicted_var_bound"]

#: sequences of more than this many time steps per basis function are compressed
#: (:func:`compress_positions`): the innovation of n P entries costs (n P)^3 per
#: component, that of the N P pseudo-observations (N P)^3 plus the factorizations. 1
#: since 2026-12-24 (2 before): with N = 20, ``tp.estimate_phase`` on 39 rows took 1.10 s
#: uncompressed against 0.46 s compressed (3 DoFs) and 26.7 s against 7.6 s (12 DoFs;
#: 28 rows: 0.57 / 0.43 s and 12.1 / 7.7 s), the same estimates; one ``condition`` call
#: was within 0.0005 s (3 DoFs) and 0.0217 -> 0.0069 s (12 DoFs). Thinned dense streams
#: (:mod:`~torchpromp.core.phase_thinning`) land in that range: ~28 rows per half movement.
MIN_STEPS_PER_BASIS = 1



def predicted_var_bound(basis, cov: torch.Tensor, dofs=None) -> float:
    """A bound on every ``phi^T Sigma_k phi`` (an entry's predicted variance before noise,
    eq. 18) of the observed DoFs: ``max diag(Sigma_oo) |phi|_1^2``, with ``|phi|_1 = 1``
    for a normalized basis (<= N otherwise). Passed as ``compress=`` to
    :func:`~torchpromp.core.observations.build_observations`, it lets long sequences be
    compressed only where no entry can count as exact.

    Args:
        basis: the :class:`~torchpromp.core.basis.RBFBasis`.
        cov: ``(..., d, d)`` prior covariances (DoF-major blocks of N weights).
        dofs: the observed DoFs whose entries are bounded; None: every DoF of ``cov``.
            Only they enter the innovation whose exact entries
            :func:`~torchpromp.core.conditioning.check_exact_observations` looks for: a
            DoF that is not observed, in large units (a frame counter, joints in 0.01 deg),
            must not make ordinary noise of the observed ones look exact (before
            2026-12-25 it did, and a whole recording was conditioned uncompressed: 511
            samples of 10 DoFs took 22 s and 5 GB instead of 0.03 s).

    Returns:
        the bound (a float).
    """
    rows = 1.0 if basis.normalize else float(basis.n_basis) ** 2
    diag = cov.detach().diagonal(dim1=-2, dim2=-1)
    if dofs is not None:
        N = basis.n_basis
        idx = torch.as_tensor([int(p) * N + j for p in dofs for j in range(N)],
                              dtype=torch.long, device=diag.device)
        diag = diag.index_select(-1, idx)
    return float(diag.amax()) * rows


def may_be_exact(var: torch.Tensor, bound: float) -> bool:
    """Whether some noise variance of ``var`` could count as zero for
    :func:`~torchpromp.core.conditioning.check_exact_observations` in float64, whose
    tolerance is ``EXACT_NOISE_EPS eps`` times a mean of the predicted variances plus noise
    (at most ``bound + max(var)``; twice that is used). Such sequences are not compressed:
    the exact-observation checks of the full form decide (in a float32 model those count
    noise up to ~0.1 of the predicted variance as zero only for short sequences).

    Args:
        var: ``(...)`` noise variances.
        bound: :func:`predicted_var_bound` of the prior.
    """
    # the float64 tolerance whatever the dtype: a float32 model compresses where a float64
    # one does (in float64 arithmetic, :func:`compress_positions`), instead of treating
    # ordinary noise (below ~0.1 of the predicted variance) as possibly exact and
    # factoring an n x n innovation per query and component
    v = var.detach()                                   # a decision, not part of a graph
    tol = 2.0 * EXACT_NOISE_EPS * torch.finfo(torch.float64).eps * (bound + float(v.max()))
    return not float(v.min()) > tol


def compress_positions(phi: torch.Tensor, y: torch.Tensor, mask: torch.Tensor,
                       var: torch.Tensor):
    """The N pseudo-observations per DoF that carry all a position sequence says (eq. 9).

    Args:
        phi: ``(..., n, N)`` basis rows ``psi(z_t)`` of the n time steps.
        y: ``(..., n, P)`` observed positions (anything where ``mask`` is False).
        mask: ``(..., n, P)`` bool, True where observed.
        var: ``(P,)`` (or ``(..., P)`` per query) noise variance of each DoF's entries
            (> 0).

    Returns:
        ``(phi_c (..., N*P, N), y_c (..., N*P), log_constant (...,))``, time-major like
        the entries of :func:`~torchpromp.core.observations.build_observations` (pseudo
        step j, then DoF p: rows ``R_p[j]``) with unit noise, and the term to add to the
        log-likelihood of the compressed entries (eq. 18); or None when some query has
        fewer than N observed entries of some DoF (nothing to compress). Computed in float64
        and returned in ``phi``'s dtype.
    """
    n, N = phi.shape[-2], phi.shape[-1]
    P = y.shape[-1]
    batch = broadcast_shapes(phi.shape[:-2], y.shape[:-2], mask.shape[:-2])
    counts = mask.sum(-2)                                                 # (..., P)
    if bool((counts < N).any()):
        return None
    out_dt = phi.dtype                       # computed in float64, returned in the model's
    phi, y, var = (t.to(torch.float64) for t in (phi, y, var))
    dt = phi.dtype
    inv_sd = var.rsqrt().unsqueeze(-1)                                    # (..., P, 1)
    keep = mask.expand(*batch, n, P).transpose(-1, -2)                    # (..., P, n)
    vals = torch.where(mask, y, torch.zeros((), dtype=dt, device=y.device))
    yt = vals.expand(*batch, n, P).transpose(-1, -2) * inv_sd              # (..., P, n)
    pt = (phi.expand(*batch, n, N).unsqueeze(-3)
          * (keep.to(dt) * inv_sd).unsqueeze(-1))                          # (..., P, n, N)
    if not bool(keep.all()):
        # the observed rows first (stable), the zero rows of missing entries last: the
        # factorization's reflections then never reach them
        order = torch.argsort((~keep).to(torch.int8), dim=-1, stable=True)
        yt = yt.gather(-1, order)
        pt = pt.gather(-2, order.unsqueeze(-1).expand(*order.shape, N))
    Q, R = torch.linalg.qr(pt)                                   # (..., P, n, N), (..., P, N, N)
    yc = (Q.transpose(-1, -2) @ yt.unsqueeze(-1)).squeeze(-1)              # (..., P, N)
    resid = yt - (Q @ yc.unsqueeze(-1)).squeeze(-1)                       # (..., P, n)
    n_obs = counts.sum(-1).to(dt)                                         # (...,)
    log_sd = 0.5 * (counts.to(dt) * var.log()).sum(-1)                    # sum log sigma_j
    const = (-0.5 * resid.pow(2).sum((-2, -1)) - 0.5 * (n_obs - N * P) * LOG_2PI
             - log_sd)
    phi_c = R.permute(*range(R.ndim - 3), -2, -3, -1).reshape(*batch, N * P, N)
    y_c = yc.transpose(-1, -2).reshape(*batch, N * P)
    return phi_c.to(out_dt), y_c.to(out_dt), const.to(out_dt)
