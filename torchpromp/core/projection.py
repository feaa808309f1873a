"""Per-demo ProMP weights by ridge regression on the basis (Sect. 3.1, eq. 1-3, 8).

Each DoF of each demo is regressed on the basis evaluated at that demo's own phase, so
ragged lengths are allowed. Demos are solved in batched Cholesky solves over *buckets* of
similar length (sorted by length; a bucket's longest demo is at most twice its shortest)
and bounded size (``max_bytes``): within a bucket shorter demos are padded with zero rows,
which add nothing to ``Phi^T Phi`` or ``Phi^T y``. One 200,000-sample demo among short
ones is therefore solved on its own instead of padding every demo to its length, and
48,000 demos stream through in chunks of bounded memory.
"""

from __future__ import annotations

import torch

from .basis import RBFBasis
from .linalg import cholesky

__all__ = ["PROJECTION_BYTES", "fitted_trajectories", "project_trajectories"]

#: memory budget [bytes] of one bucket's padded ``(B, T, N + D)`` arrays
PROJECTION_BYTES = 64 * 2 ** 20


def _project_padded(basis: RBFBasis, trajectories, phases, ridge: float, dtype,
                    device) -> torch.Tensor:
    """The batched solve of one bucket: ``(B, D*N)`` (see :func:`project_trajectories`)."""
    M = len(trajectories)
    D = trajectories[0].shape[1]
    N = basis.n_basis
    lengths = torch.tensor([t.shape[0] for t in trajectories], device=device)
    pad = torch.nn.utils.rnn.pad_sequence
    Y = pad([y.to(dtype=dtype, device=device) for y in trajectories], batch_first=True)
    Z = pad([z.to(dtype=dtype, device=device) for z in phases], batch_first=True)
    valid = (torch.arange(Y.shape[1], device=device) < lengths[:, None]).to(dtype)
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


def length_buckets(lengths, width: int, max_bytes: int = PROJECTION_BYTES) -> list:
    """Group demos of similar length: lists of indices, each sorted by length, whose
    longest demo is at most ``2 x`` the shortest (or ``<= 16`` samples) and whose padded
    arrays ``(B, T_max, width)`` in float64 fit in ``max_bytes`` (at least one demo).

    Args:
        lengths: M sample counts ``T_i``.
        width: numbers per padded sample (``N + D + 2``).
        max_bytes: memory budget of one bucket.

    Returns:
        list of index lists covering ``range(M)`` once.
    """
    order = sorted(range(len(lengths)), key=lambda i: lengths[i])
    buckets, cur = [], []
    for i in order:
        if cur:
            t0, t = lengths[cur[0]], lengths[i]
            too_long = t > max(2 * t0, 16)
            too_big = (len(cur) + 1) * t * width * 8 > max_bytes
            if too_long or too_big:
                buckets.append(cur)
                cur = []
        cur.append(i)
    if cur:
        buckets.append(cur)
    return buckets


def project_trajectories(basis: RBFBasis, trajectories, phases, ridge: float = 1e-8,
                         dtype=torch.float64, device=None,
                         max_bytes: int = PROJECTION_BYTES) -> torch.Tensor:
    """Ridge-regression weights of M demos.

    Solves ``(Phi_i^T Phi_i / T_i + ridge I) (W_i - c_i) = Phi_i^T (Y_i - c_i) / T_i`` per
    demo, ``c_i`` the demo's mean per DoF (for a normalized basis; else ``c_i = 0``).

    Args:
        basis: the N-function basis.
        trajectories: M tensors ``(T_i, D)``.
        phases: M tensors ``(T_i,)`` in [0, 1].
        ridge: Tikhonov regularizer, relative to the per-sample normalisation above.
        dtype: dtype of the computation and the result.
        device: device (default the basis').
        max_bytes: memory budget of one bucket (:func:`length_buckets`); the result does
            not depend on it.

    Returns:
        ``(M, D*N)`` weights in the DoF-major layout of eq. (8):
        ``[w_1 (N,), ..., w_D (N,)]``.
    """
    device = device if device is not None else basis.centers.device
    M = len(trajectories)
    if M == 0:
        raise ValueError("project_trajectories: no demonstrations")
    if len(phases) != M:
        raise ValueError(f"project_trajectories: {M} trajectories but {len(phases)} phases")
    D = trajectories[0].shape[1]
    N = basis.n_basis
    lengths = [int(t.shape[0]) for t in trajectories]
    buckets = length_buckets(lengths, N + D + 2, max_bytes)
    if len(buckets) == 1:
        return _project_padded(basis, trajectories, phases, ridge, dtype, device)
    W = torch.empty(M, D * N, dtype=dtype, device=device)
    for idx in buckets:
        rows = torch.as_tensor(idx, device=device)
        W[rows] = _project_padded(basis, [trajectories[i] for i in idx],
                                  [phases[i] for i in idx], ridge, dtype, device)
    return W


def fitted_trajectories(basis: RBFBasis, phases, W: torch.Tensor,
                        max_bytes: int = PROJECTION_BYTES) -> list:
    """Each demo's own ProMP fit ``psi(z_i)^T w_i`` (eq. 1, 8), in buckets of similar
    length (:func:`length_buckets`): one basis evaluation and one batched product per
    bucket instead of one per demo.

    Args:
        basis: the N-function basis.
        phases: M tensors ``(T_i,)`` in [0, 1].
        W: ``(M, D*N)`` weights (DoF-major, eq. 8).
        max_bytes: memory budget of one bucket; the result does not depend on it.

    Returns:
        M tensors ``(T_i, D)``.
    """
    M, N = W.shape[0], basis.n_basis
    D = W.shape[1] // N
    Wr = W.reshape(M, D, N)
    lengths = [int(z.shape[0]) for z in phases]
    out = [None] * M
    for idx in length_buckets(lengths, N + D, max_bytes):
        zs = [phases[i].to(dtype=W.dtype, device=W.device) for i in idx]
        Z = torch.nn.utils.rnn.pad_sequence(zs, batch_first=True)          # (B, T, ) zeros
        rows = torch.as_tensor(idx, device=W.device)
        Y = torch.matmul(basis(Z).to(W.dtype), Wr.index_select(0, rows).transpose(-1, -2))
        for j, i in enumerate(idx):
            out[i] = Y[j, :lengths[i]]
    return out
