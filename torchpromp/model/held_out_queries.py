"""Held-out queries of the ``"auto"`` selection (:mod:`.selection`): each held-out demo
observed in a prefix at common phases and scored over its whole movement
(:func:`held_out_queries`, :func:`held_out_prefix_queries`), the folds padded to one batch
(:func:`stack_folds`) for :func:`~.selection_scoring.batched_scores`.
"""

from __future__ import annotations

import math

import torch

from ..core.interpolation import interpolate
from .layout import Layout

__all__ = ["held_out_prefix_queries", "held_out_queries", "stack_folds"]


def held_out_queries(layout: Layout, demos, idx, n_points: int, prefix: float = 1.0):
    """Held-out queries of demos ``idx``: observe a prefix, score the whole demo.

    Every demo is observed at the same ``ceil(prefix * n_points)`` evenly spaced phases of
    ``[0, prefix]`` (the density of ``n_points`` per demo) and scored at ``n_points``
    evenly spaced phases of ``[0, 1]``, its values linearly interpolated between its
    samples (:func:`interpolate`): queries at common phases share the products with the
    observation rows (:func:`batched_scores` computes them once per fold). Returns
    ``(Zo (B, n_o), V (B, n_o, P), Zs (B, n_s), truth (B, n_s, Q))``, ``B = len(idx)``.
    """
    return held_out_prefix_queries(layout, demos, idx, n_points, (prefix,))[0]


def held_out_prefix_queries(layout: Layout, demos, idx, n_points: int, prefixes) -> list:
    """:func:`held_out_queries` of demos ``idx`` for each of several ``prefixes``; the
    demos' phases and scored values (the same for every prefix) are computed once.

    Args:
        layout: the model's layout (observed and inferred DoFs, dtype).
        demos: the demonstrations.
        idx: the B held-out demo indices.
        n_points: observed density and scored samples per demo.
        prefixes: the observed fractions of each demo, in (0, 1].

    Returns:
        one ``(Zo (B, n_o), V (B, n_o, P), Zs (B, n_s), truth (B, n_s, Q))`` per prefix.
    """
    obs, inf = layout.observed, layout.inferred
    dt = layout.basis.centers.dtype
    every = demos.phases()
    phases = [every[i].to(dt) for i in idx]
    ys = [demos.trajectories[i].to(dt) for i in idx]
    zs = torch.linspace(0, 1, n_points, dtype=dt)
    B = len(idx)
    truth = torch.stack([interpolate(z, y[:, inf], zs) for z, y in zip(phases, ys)])
    Zs = zs.expand(B, -1).clone()
    out = []
    for prefix in prefixes:
        zo = torch.linspace(0, float(prefix), max(1, math.ceil(prefix * n_points)), dtype=dt)
        V = torch.stack([interpolate(z, y[:, obs], zo) for z, y in zip(phases, ys)])
        out.append((zo.expand(B, -1).clone(), V, Zs.clone(), truth.clone()))
    return out


def stack_folds(queries: list) -> tuple:
    """Pad the per-fold queries of :func:`held_out_queries` to one ``(F, B, n, ...)`` batch.

    Args:
        queries: F tuples ``(Zo (B_f, n_o), V (B_f, n_o, P), Zs (B_f, n_s),
            truth (B_f, n_s, Q))``.

    Returns:
        ``(Zo (F, B, n_o), V (F, B, n_o, P), Zs (F, B, n_s), truth (F, B, n_s, Q))``
        with the largest ``B_f``, ``n_o`` and ``n_s`` of the folds; padded entries are
        never scored (missing truth).
    """
    F = len(queries)
    B = max(q[0].shape[0] for q in queries)
    no = max(q[0].shape[1] for q in queries)
    ns = max(q[2].shape[1] for q in queries)
    Z0, V0, _, T0 = queries[0]
    Zo, Zs = torch.ones(F, B, no, dtype=Z0.dtype), torch.ones(F, B, ns, dtype=Z0.dtype)
    V = torch.full((F, B, no, V0.shape[-1]), math.nan, dtype=V0.dtype)
    truth = torch.full((F, B, ns, T0.shape[-1]), math.nan, dtype=T0.dtype)
    for f, (zo, v, zs, t) in enumerate(queries):
        b, k, j = zo.shape[0], zo.shape[1], zs.shape[1]
        Zo[f, :b, :k], V[f, :b, :k], Zs[f, :b, :j], truth[f, :b, :j] = zo, v, zs, t
        # rows beyond B_f repeat the fold's first query, unscored: common phases stay common
        Zo[f, b:, :k], V[f, b:, :k], Zs[f, b:, :j] = zo[:1], v[:1], zs[:1]
    return Zo, V, Zs, truth
