"""Ragged projection (issue 10): length buckets instead of padding every demo to the
longest, tested equal to a padded numpy reference; bounded-memory chunks."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import torchpromp as tp
from torchpromp.core.projection import length_buckets, project_trajectories


def padded_reference(trajs, phases, N, ridge):
    """All demos padded to the longest, one batched numpy solve (the old path)."""
    basis = tp.RBFBasis(N)
    c, h = basis.centers.numpy(), basis.width
    M, D, T = len(trajs), trajs[0].shape[1], max(len(t) for t in trajs)
    Y, Phi, V = np.zeros((M, T, D)), np.zeros((M, T, N)), np.zeros((M, T))
    for i, (y, z) in enumerate(zip(trajs, phases)):
        e = np.exp(-(z[:, None] - c) ** 2 / (2 * h))
        Phi[i, :len(z)] = e / e.sum(1, keepdims=True)
        Y[i, :len(z)] = y
        V[i, :len(z)] = 1
    n = V.sum(1)[:, None, None]
    off = Y.sum(1, keepdims=True) / n
    Yc = (Y - off) * V[..., None]
    G = np.einsum("mtn,mtk->mnk", Phi, Phi) / n + ridge * np.eye(N)
    W = np.linalg.solve(G, np.einsum("mtn,mtd->mnd", Phi, Yc) / n) + off
    return W.transpose(0, 2, 1).reshape(M, D * N)


def ragged(lengths, D=3, seed=0):
    rng = np.random.default_rng(seed)
    trajs, phases = [], []
    for T in lengths:
        z = np.linspace(0, 1, T)
        trajs.append(np.stack([np.sin(2 * np.pi * z + j) + 0.1 * rng.normal(size=T)
                               for j in range(D)], 1))
        phases.append(z)
    return trajs, phases


def test_one_long_demo_is_solved_alone_and_equals_padded():
    lengths = [150 + (i % 7) for i in range(47)] + [20_000]
    trajs, phases = ragged(lengths)
    buckets = length_buckets(lengths, 10 + 3 + 2)
    assert [47] in buckets and len(buckets) == 2
    W = project_trajectories(tp.RBFBasis(10), [torch.tensor(t) for t in trajs],
                             [torch.tensor(z) for z in phases], ridge=1e-8)
    ref = padded_reference(trajs, phases, 10, 1e-8)
    np.testing.assert_allclose(W.numpy(), ref, rtol=1e-10, atol=1e-10)


def test_buckets_respect_the_memory_budget():
    lengths = [100] * 50
    buckets = length_buckets(lengths, 20, max_bytes=100 * 20 * 8 * 7)
    assert sorted(i for b in buckets for i in b) == list(range(50))
    assert max(len(b) for b in buckets) == 7
    assert length_buckets([5, 3000], 20, max_bytes=1) == [[0], [1]]


@settings(max_examples=15, deadline=None)
@given(st.lists(st.integers(2, 400), min_size=1, max_size=12),
       st.integers(1, 200_000), st.integers(0, 2 ** 16))
def test_bucketed_equals_padded(lengths, max_bytes, seed):
    trajs, phases = ragged(lengths, D=2, seed=seed)
    W = project_trajectories(tp.RBFBasis(6), [torch.tensor(t) for t in trajs],
                             [torch.tensor(z) for z in phases], ridge=1e-6,
                             max_bytes=max_bytes)
    np.testing.assert_allclose(W.numpy(), padded_reference(trajs, phases, 6, 1e-6),
                               rtol=1e-10, atol=1e-10)
