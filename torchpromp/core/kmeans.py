"""k-means with greedy k-means++ seeding: the initialization of EM (as scikit-learn's)."""

from __future__ import annotations

import math

import torch


def kmeans_labels(X: torch.Tensor, n_clusters: int, generator: torch.Generator,
                  max_iter: int = 300) -> torch.Tensor:
    """k-means (greedy k-means++ seeding, then Lloyd iterations) on ``X`` ``(M, d)``.

    Returns:
        ``(M,)`` long cluster labels. Seeding samples with ``generator`` (CPU).
    """
    M = X.shape[0]
    n_local = 2 + int(math.log(n_clusters))
    X = X - X.mean(0)  # labels are translation invariant; d2 below cancels badly far from 0
    sq = X.pow(2).sum(-1)

    def d2(c):  # squared distances from all points to rows c: (len(c), M)
        return (sq[None] + c.pow(2).sum(-1)[:, None] - 2 * c @ X.T).clamp_min(0)

    first = int(torch.randint(M, (1,), generator=generator))
    centers = [X[first]]
    closest = d2(X[first][None])[0]
    for _ in range(1, n_clusters):
        pot = closest.sum()
        if pot <= 0:
            idx = torch.randint(M, (n_local,), generator=generator)
        else:
            # drawn and compared in float64 whatever X's dtype: a float32 fit seeds like a
            # float64 fit of the same data (the same components, in the same order)
            u = torch.rand(n_local, generator=generator, dtype=torch.float64) * float(pot)
            idx = torch.searchsorted(torch.cumsum(closest.cpu().double(), 0), u).clamp_max(M - 1)
        cand = d2(X[idx.to(X.device)])                                  # (n_local, M)
        new_closest = torch.minimum(closest[None], cand)
        best = int(new_closest.sum(-1).argmin())
        centers.append(X[idx[best]])
        closest = new_closest[best]
    C = torch.stack(centers)
    labels = d2(C).argmin(0)
    for _ in range(max_iter):
        onehot = torch.nn.functional.one_hot(labels, n_clusters).to(X.dtype)
        counts = onehot.sum(0)
        newC = torch.where(counts[:, None] > 0, (onehot.T @ X) / counts.clamp_min(1)[:, None], C)
        new_labels = d2(newC).argmin(0)
        C = newC
        if torch.equal(new_labels, labels):
            break
        labels = new_labels
    return labels
