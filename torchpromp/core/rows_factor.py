"""Where the compiled factorization of the row-table path runs, and its torch wrapper.

:func:`~torchpromp.core.conditioning.condition_observed_rows` hands the per-query work of
many queries on a row table to :func:`torchpromp.core.rows_kernel.factor_rows` where that
gives what its torch operators give: float64 CPU tensors, no gradient to record, every
entry observed and a diagonal noise (checked by the caller), at least :data:`MIN_MATRICES`
matrices (queries x components) of at most :data:`MAX_ENTRIES` entries. numba is imported
on the first such call only (``import torchpromp`` does not load it): it loads the kernel
from its on-disk cache (~0.25 s for numba's import and ~0.4 s for the cached kernel on
the 2-core machine; ~2 s to compile it the first time after an install).
"""

from __future__ import annotations

import torch

__all__ = ["COMPILED_ROWS", "MIN_MATRICES", "applies", "factor"]

#: many queries on a row table are factored by the compiled kernel where it applies;
#: False: always by torch operators
COMPILED_ROWS = True
#: fewer matrices than this are factored by torch operators (the kernel saves ~1 us per
#: matrix, its first load in a process ~0.7 s)
MIN_MATRICES = 64
#: queries with more entries than this are factored by torch operators (LAPACK's blocked
#: factorization; the kernel's buffer of 32 matrices stays below 4 MB)
MAX_ENTRIES = 128


def applies(n_matrices: int, n_entries: int, *tensors: torch.Tensor) -> bool:
    """Whether the kernel runs, and gives what the torch path gives, for these tensors.

    Args:
        n_matrices: the number of matrices to factor (queries x components).
        n_entries: the entries of one query (the matrices' size).
        *tensors: the inputs of the factorization.

    Returns:
        :data:`COMPILED_ROWS`, at least :data:`MIN_MATRICES` matrices of at most
        :data:`MAX_ENTRIES` entries, and every tensor float64 on the CPU with no gradient
        to record.
    """
    grad = torch.is_grad_enabled() and any(t.requires_grad for t in tensors)
    return COMPILED_ROWS and n_matrices >= MIN_MATRICES and n_entries <= MAX_ENTRIES and \
        not grad and all(
        t.dtype == torch.float64 and t.device.type == "cpu" for t in tensors)


def factor(G: torch.Tensor, hm: torch.Tensor, ap: torch.Tensor, y: torch.Tensor,
           noise: torch.Tensor):
    """:func:`~torchpromp.core.rows_kernel.factor_rows` on torch tensors (eq. 5, 18).

    Args:
        G: ``(K, W, W)`` table of ``H Sigma H^T`` entries.
        hm: ``(K, W)`` table of ``H mu`` entries.
        ap: ``(B, m)`` long, each entry's table index.
        y: ``(B, m)`` observed values.
        noise: ``(m,)`` noise variances.

    Returns:
        ``(U (B, K, m, m) upper factors, z (B, K, m), alpha (B, K, m), ll (B, K))``, or None
        when some matrix is not positive definite (the caller then runs the torch path).
    """
    from . import rows_kernel

    rows_kernel.warm_up()
    B, m = ap.shape
    K = G.shape[0]
    U = G.new_empty(B, K, m, m)
    z, alpha, ll = G.new_empty(B, K, m), G.new_empty(B, K, m), G.new_empty(B, K)
    bad = rows_kernel.factor_rows(G.contiguous().numpy(), hm.contiguous().numpy(),
                                  ap.contiguous().numpy(), y.contiguous().numpy(),
                                  noise.contiguous().numpy(), U.numpy(), z.numpy(),
                                  alpha.numpy(), ll.numpy())
    return None if bad >= 0 else (U, z, alpha, ll)
