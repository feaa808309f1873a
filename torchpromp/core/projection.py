"""Per-demo ProMP weights by ridge regression on the basis (Sect. 3.1, eq. 1-3, 8).

Each DoF of each demo is regressed on the basis evaluated at that demo's own phase, so
ragged lengths are allowed. All demos are solved in one batched Cholesky solve: shorter
demos are padded with zero rows, which add nothing to ``Phi^T Phi`` or ``Phi^T y``.
"""

from __future__ import annotations

import torch

from .basis import RBFBasis
from .linalg import cholesky


def project_trajectories(basis: RBFBasis, trajectories, phases, ridge: float = 1e-8,
                         dtype=torch.float64, device=None) -> torch.Tensor:
    """Ridge-regression weights of M demos.

    Solves ``(Phi_i^T Phi_i / T_i + ridge I) (W_i - c_i) = Phi_i^T (Y_i - c_i) / T_i`` per
    demo, ``c_i`` the demo's mean per DoF (for a normalized basis; else ``c_i = 0``).

    Args:
        basis: the N-function basis.
        trajectories: M tensors ``(T_i, D)``.
        phases: M tensors ``(T_i,)`` in [0, 1].
        ridge: Tikhonov regularizer, relative to the per-sample normalisation above.

    Returns:
        ``(M, D*N)`` weights in the DoF-major layout of eq. (8):
        ``[w_1 (N,), ..., w_D (N,)]``.
    """
    device = device if device is not None else basis.centers.device
    M = len(trajectories)
    D = trajectories[0].shape[1]
    N = basis.n_basis
    Tmax = max(t.shape[0] for t in trajectories)
    Y = torch.zeros(M, Tmax, D, dtype=dtype, device=device)
    Z = torch.zeros(M, Tmax, dtype=dtype, device=device)
    valid = torch.zeros(M, Tmax, dtype=dtype, device=device)
    for i, (y, z) in enumerate(zip(trajectories, phases)):
        n = y.shape[0]
        Y[i, :n] = y.to(dtype=dtype, device=device)
        Z[i, :n] = z.to(dtype=dtype, device=device)
        valid[i, :n] = 1.0
    phi = basis(Z).to(dtype) * valid[..., None]                          # (M, Tmax, N)
    counts = valid.sum(-1)[:, None, None]
    # Normalized bases sum to 1, so a constant c is represented exactly by w = c * 1: the
    # ridge then shrinks towards each demo's mean instead of towards 0, which keeps the
    # weights equivariant to offsets (data at 1e6 is regressed like data at 0).
    offset = (Y.sum(1, keepdim=True) / counts) if basis.normalize else torch.zeros_like(Y[:, :1])
    Y = (Y - offset) * valid[..., None]
    gram = phi.transpose(-1, -2) @ phi / counts
    gram = gram + ridge * torch.eye(N, dtype=dtype, device=device)
    rhs = phi.transpose(-1, -2) @ Y / counts                             # (M, N, D)
    L = cholesky(gram, what="basis Gram matrix (increase ridge)")
    W = torch.cholesky_solve(rhs, L) + offset                            # (M, N, D)
    return W.transpose(-1, -2).reshape(M, D * N)
