"""The fast paths of the auto-selection's scoring: candidates scored in chunks (one
eigendecomposition call and one pass of the mixture moments per chunk) equal the
per-candidate loop of predictive_score, and the noise grid with a leading candidate batch
dim equals one call per candidate."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchpromp as tp
from tests.conftest import human_robot_traces
from torchpromp.core.noise_grid import condition_noise_grid
from torchpromp.model import selection_scoring
from torchpromp.model.selection import candidate_covariances, noise_layout
from torchpromp.model.selection_scoring import (
    batched_scores,
    held_out_prefix_queries,
    held_out_queries,
    interpolate,
    predictive_score,
    stack_folds,
)

pytestmark = pytest.mark.usefixtures("one_thread")

F64 = torch.float64


def test_noise_grid_candidate_dims_equal_one_call_per_candidate():
    g = torch.Generator().manual_seed(0)
    C, F, B, K, m, f = 3, 2, 4, 2, 6, 5
    H = torch.randn(C, F, 1, K, m, m + 2, generator=g, dtype=F64)
    A = H @ H.transpose(-1, -2)                                   # shared by the B queries
    X = torch.randn(F, 1, K, m, f, generator=g, dtype=F64)
    r = torch.randn(F, B, K, m, generator=g, dtype=F64)
    noise = 0.1 + torch.rand(m, generator=g, dtype=F64)
    for mask in (torch.ones(F, B, K, m, dtype=torch.bool),
                 torch.rand(F, B, K, m, generator=g) > 0.3):
        rm = torch.where(mask, r, torch.zeros((), dtype=F64))
        Am = A * (mask[..., :, None] & mask[..., None, :]).any(-3, keepdim=True)
        scales = [0.5, 2.0, 9.0]
        got = condition_noise_grid(Am, X, rm, noise, mask, scales)
        for c in range(C):
            ref = condition_noise_grid(Am[c], X, rm, noise, mask, scales)
            for name in ("log_likelihood", "gain", "reduction"):
                a, b = getattr(got, name)[:, c], getattr(ref, name)
                assert torch.allclose(a, b.expand_as(a), rtol=1e-12, atol=1e-12), name


def demos_for_scoring(n=10):
    trajs = human_robot_traces(n)
    return tp.Demonstrations(trajs, [torch.linspace(0, 2, y.shape[0], dtype=F64)
                                     for y in trajs], observed=[0, 1])


def fold_statistics(W, K, F, D):
    """Per-fold ``(log weights (F, K), means (F, K, d), scatters (F, K, d, d), weight_var
    (d,), residual (D,))`` of a scoring problem on the weights ``W`` (M, d)."""
    g = torch.Generator().manual_seed(1)
    logw = torch.log(torch.softmax(torch.randn(F, K, generator=g, dtype=F64), -1))
    means = W[:F * K].reshape(F, K, -1) + 0.01
    diff = W[None, None] - means[:, :, None]                           # (F, K, M, d)
    scatter = torch.einsum("fkmi,fkmj->fkij", diff, diff) / W.shape[0]
    return logw, means, scatter, W.var(0) + 1e-3, torch.full((D,), 1e-3, dtype=F64)


@pytest.mark.parametrize("K,prefix,ragged", [(1, 1.0, False), (2, 0.5, True), (2, 0.25, False)])
def test_chunked_candidates_equal_the_per_candidate_loop(K, prefix, ragged, monkeypatch):
    demos = demos_for_scoring()
    model = tp.InteractionProMP(n_components=K, n_basis=6, random_state=0,
                                reg_covar=1e-2, obs_noise=1e-3).fit(demos)
    lay = model.layout()
    W = model.project(demos)
    D, N, F = model.n_dofs, model.n_basis, 3
    folds = [[0, 3, 6, 9], [1, 4, 7], [2, 5, 8]] if ragged else [[0, 3, 6], [1, 4, 7],
                                                                 [2, 5, 8]]
    logw, means, scatter, weight_var, residual = fold_statistics(W, K, F, D)
    unit = noise_layout(lay, 1.0, residual)
    queries = [held_out_queries(lay, demos, f, 8, prefix) for f in folds]
    grid = [(r, s) for s in (0.0, 0.5, 1.0) for r in (1e-3, 1e-1)]
    noise_grid, scale_grid = (1.0, 5.0, 20.0), (1.0, 2.0)
    results = []
    for chunk in (1, 20000, 2 ** 40):              # one, two, all candidates per chunk
        monkeypatch.setattr(selection_scoring, "SCORE_CHUNK_BYTES", chunk)
        results.append(batched_scores(unit, logw, means, scatter, weight_var, grid,
                                      *stack_folds(queries), noise_grid, scale_grid))
    for res in results[1:]:
        assert torch.allclose(res, results[0], rtol=1e-12, atol=1e-12)
    for c, (r, s) in enumerate(grid):
        covs = candidate_covariances(scatter, s, r, weight_var, D, N)
        for i, scale in enumerate(scale_grid):
            for j, v in enumerate(noise_grid):
                lay_v = noise_layout(lay, v, residual, scale)
                ref = sum(predictive_score(lay_v, logw[f], means[f], covs[f], *queries[f])
                          for f in range(F))
                assert float(results[0][i, j, c]) == pytest.approx(ref, rel=1e-9, abs=1e-9)


#: ``selected_values()`` of ``InteractionProMP(n_components=K, random_state=0)`` on the
#: bundled toolbox demos, recorded before the scoring was batched over candidates
TOOLBOX_SELECTED = {1: (0.001, 0.0, 5.0, None, 2.0), 2: (0.001, 0.0, 50.0, None, 2.0),
                    3: (0.001, 0.9, 1.0, None, 2.0)}


@pytest.mark.parametrize("K", sorted(TOOLBOX_SELECTED))
def test_toolbox_selection_unchanged(K):
    from torchpromp.pipeline.experiments.common import toolbox

    model = tp.InteractionProMP(n_components=K, random_state=0).fit(toolbox(0, (15, 20, 13)))
    # the grid's choice (the bands' noise and c are chosen apart where the prior is pooled)
    assert model.selection_.grid_best == pytest.approx(TOOLBOX_SELECTED[K])


def reference_queries(layout, demos, idx, n_points, prefix):
    """The held-out queries as first written, one prefix per call."""
    phases = demos.phases()
    zo = torch.linspace(0, float(prefix), max(1, math.ceil(prefix * n_points)), dtype=F64)
    zs = torch.linspace(0, 1, n_points, dtype=F64)
    V, truth = [], []
    for i in idx:
        y, z = demos.trajectories[i].to(F64), phases[i].to(F64)
        V.append(interpolate(z, y[:, layout.observed], zo))
        truth.append(interpolate(z, y[:, layout.inferred], zs))
    B = len(idx)
    return (zo.expand(B, -1).clone(), torch.stack(V), zs.expand(B, -1).clone(),
            torch.stack(truth))


def test_prefix_queries_equal_one_call_per_prefix():
    demos = demos_for_scoring()
    lay = tp.InteractionProMP(n_components=1, n_basis=6, reg_covar=1e-2,
                              obs_noise=1e-3).fit(demos).layout()
    prefixes = (0.25, 0.5, 0.75, 1.0)
    got = held_out_prefix_queries(lay, demos, [1, 4, 7], 15, prefixes)
    for a, q in zip(prefixes, got):
        for x, y, z in zip(q, held_out_queries(lay, demos, [1, 4, 7], 15, a),
                           reference_queries(lay, demos, [1, 4, 7], 15, a)):
            assert torch.equal(x, y) and torch.equal(x, z)


def dense_observed_density(lay, logw, means, covs, Z, V, noise_var):
    """``log sum_k w_k N(y*; H mu_k, H Sigma_k H^T + R)`` of one query, with a dense H."""
    phi = lay.basis(Z).numpy()                                            # (n, N)
    obs, N, D = list(lay.observed), lay.n_basis, lay.n_dofs
    n, P = phi.shape[0], len(obs)
    H = np.zeros((n * P, D * N))
    for j in range(n):
        for p, d in enumerate(obs):
            H[j * P + p, d * N:(d + 1) * N] = phi[j]
    y = V.numpy().reshape(-1)
    R = np.diag(np.tile(noise_var.numpy()[obs], n))
    terms = []
    for k in range(means.shape[0]):
        S = H @ covs[k].numpy() @ H.T + R
        r = y - H @ means[k].numpy()
        _, logdet = np.linalg.slogdet(S)
        terms.append(float(logw[k]) - 0.5 * (r @ np.linalg.solve(S, r) + logdet
                                            + len(y) * math.log(2 * math.pi)))
    return float(np.logaddexp.reduce(terms))


@pytest.mark.parametrize("K,prefix", [(1, 1.0), (2, 0.5)])
def test_observed_density_table_equals_a_dense_reference(K, prefix):
    """The held-out density of the observed entries (the timing model's criterion,
    ``density=`` of batched_scores) equals a dense computation per query."""
    demos = demos_for_scoring()
    model = tp.InteractionProMP(n_components=K, n_basis=6, random_state=0, reg_covar=1e-2,
                                obs_noise=1e-3).fit(demos)
    lay = model.layout()
    W = model.project(demos)
    D, N, F = model.n_dofs, model.n_basis, 3
    folds = [[0, 3, 6], [1, 4, 7], [2, 5, 8]]
    logw, means, scatter, weight_var, residual = fold_statistics(W, K, F, D)
    unit = noise_layout(lay, 1.0, residual)
    queries = [held_out_queries(lay, demos, f, 8, prefix) for f in folds]
    grid = [(r, s) for s in (0.0, 0.5, 1.0) for r in (1e-3, 1e-1)]
    noise_grid = (1.0, 5.0, 20.0)
    density = torch.zeros(len(noise_grid), len(grid), dtype=F64)
    batched_scores(unit, logw, means, scatter, weight_var, grid, *stack_folds(queries),
                   noise_grid, (1.0,), None, density)
    for c, (r, s) in enumerate(grid):
        covs = candidate_covariances(scatter, s, r, weight_var, D, N)
        for j, v in enumerate(noise_grid):
            ref = sum(dense_observed_density(lay, logw[f], means[f], covs[f], Z, Vq,
                                             v * residual)
                      for f in range(F) for Z, Vq in zip(queries[f][0], queries[f][1]))
            assert float(density[j, c]) == pytest.approx(ref, rel=1e-9, abs=1e-8)


def test_chunks_bound_the_candidates_decompositions(monkeypatch):
    """With many observed entries the candidates' ``H Sigma H^T`` (c, F, B, K, m, m), not
    the outputs, is the largest intermediate: a chunk holds no more of them than the bound
    allows (one candidate at least). Before, only the outputs were counted and a 37-DoF
    fit decomposed 11 candidates of 19 MB each at once (peak 1.13 GiB, now 0.67 GiB)."""
    demos = demos_for_scoring()
    model = tp.InteractionProMP(n_components=2, n_basis=6, random_state=0,
                                reg_covar=1e-2, obs_noise=1e-3).fit(demos)
    lay = model.layout()
    W = model.project(demos)
    logw, means, scatter, weight_var, residual = fold_statistics(W, 2, 3, model.n_dofs)
    queries = [held_out_queries(lay, demos, f, 30) for f in ([0, 3, 6], [1, 4, 7],
                                                              [2, 5, 8])]
    grid = [(r, 0.0) for r in (1e-3, 1e-2, 1e-1, 1.0)]
    seen, factor = [], selection_scoring.noise_grid_factor

    def recording(A, noise, mask):
        seen.append((A.shape[0], A[0].numel() * A.element_size()))
        return factor(A, noise, mask)

    monkeypatch.setattr(selection_scoring, "noise_grid_factor", recording)
    one = 3 * 1 * 2 * 60 * 60 * 8                   # F B K m^2 doubles: m = 30 x 2 DoFs
    for bound, per_chunk in ((one, 1), (2 * one + 1, 2), (2 ** 40, len(grid))):
        seen.clear()
        monkeypatch.setattr(selection_scoring, "SCORE_CHUNK_BYTES", bound)
        batched_scores(noise_layout(lay, 1.0, residual), logw, means, scatter, weight_var,
                       grid, *stack_folds(queries), (1.0, 10.0))
        assert [c for c, _ in seen] == [per_chunk] * (len(grid) // per_chunk) + (
            [len(grid) % per_chunk] if len(grid) % per_chunk else []), bound
        assert all(nbytes == one for _, nbytes in seen)
