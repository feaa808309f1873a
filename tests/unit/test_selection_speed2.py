"""The second round of fast paths of the auto-selection's scoring: the mixture moments by
per-component accumulation, the uncoupled (s = 1) candidates from per-DoF blocks, the
scored outputs shared by the prefixes and the held-out queries shared by the fits of one
data set all equal the straightforward computation."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

import torchpromp as tp
from tests.conftest import human_robot_traces
from torchpromp.core.trajectory import mixture_moments, moment_match
from torchpromp.model import selection, selection_scoring
from torchpromp.model.selection import candidate_covariances, noise_layout
from torchpromp.model.selection_scoring import (
    batched_scores,
    block_index,
    held_out_queries,
    mixture_log_density,
    predictive_score,
    scored_outputs,
    stack_folds,
)

pytestmark = pytest.mark.usefixtures("one_thread")

F64 = torch.float64


def test_mixture_moments_equal_moment_match():
    g = torch.Generator().manual_seed(0)
    probs = torch.softmax(torch.randn(3, 4, 5, generator=g, dtype=F64), -1)   # (.., K)
    T, Q = 6, 2
    for means in (torch.randn(3, 4, 5, T * Q, generator=g, dtype=F64),
                  torch.randn(4, 5, T * Q, generator=g, dtype=F64),           # broadcast
                  torch.randn(3, 4, T * Q, 5, generator=g, dtype=F64).transpose(-1, -2)):
        mean, spread = mixture_moments(probs, means)
        full = means.expand(3, 4, 5, T * Q).reshape(3, 4, 5, T, Q)
        ref_mean, ref_var = moment_match(probs, full, torch.zeros((), dtype=F64))
        assert torch.allclose(mean, ref_mean.flatten(-2), rtol=1e-13, atol=1e-13)
        assert torch.allclose(spread, ref_var.flatten(-2), rtol=1e-11, atol=1e-13)


def test_block_index():
    pos = torch.tensor([0, 1, 2, 0, 1, 2, 0, 1, 2])
    idx = block_index(pos)
    assert idx.tolist() == [[0, 3, 6], [1, 4, 7], [2, 5, 8]]
    assert block_index(torch.tensor([0, 1, 0, 1, 0])).tolist() == [[0, 1, 2, 3, 4]]


def demos_for_scoring(n=10, P=2):
    trajs = human_robot_traces(n, P=P)
    return tp.Demonstrations(trajs, [torch.linspace(0, 2, y.shape[0], dtype=F64)
                                     for y in trajs], observed=list(range(P)))


def scoring_problem(K, P, prefix, ragged):
    demos = demos_for_scoring(P=P)
    model = tp.InteractionProMP(n_components=K, n_basis=6, random_state=0,
                                reg_covar=1e-2, obs_noise=1e-3).fit(demos)
    lay = model.layout()
    W = model.project(demos)
    F = 3
    folds = [[0, 3, 6, 9], [1, 4, 7], [2, 5, 8]] if ragged else [[0, 3, 6], [1, 4, 7],
                                                                 [2, 5, 8]]
    g = torch.Generator().manual_seed(1)
    logw = torch.log(torch.softmax(torch.randn(F, K, generator=g, dtype=F64), -1))
    means = W[:F * K].reshape(F, K, -1) + 0.01
    diff = W[None, None] - means[:, :, None]                           # (F, K, M, d)
    scatter = torch.einsum("fkmi,fkmj->fkij", diff, diff) / W.shape[0]
    weight_var = W.var(0) + 1e-3
    residual = torch.full((model.n_dofs,), 1e-3, dtype=F64)
    queries = [held_out_queries(lay, demos, f, 8, prefix) for f in folds]
    return model, lay, logw, means, scatter, weight_var, residual, queries


@pytest.mark.parametrize("K,P,prefix,ragged,common", [
    (1, 3, 1.0, False, True), (2, 3, 0.5, True, True), (2, 1, 0.25, False, True),
    (2, 2, 0.5, True, False)])
def test_uncoupled_candidates_equal_the_per_candidate_loop(K, P, prefix, ragged, common):
    """s = 1 candidates come from per-DoF eigendecompositions (P blocks), the others from
    the full one; both equal one predictive_score per candidate (also when the folds
    score at different phases)."""
    model, lay, logw, means, scatter, weight_var, residual, queries = scoring_problem(
        K, P, prefix, ragged)
    if not common:
        zo, v, zs, t = queries[1]
        queries[1] = (zo, v, 0.9 * zs, t)
    unit = noise_layout(lay, 1.0, residual)
    grid = [(r, s) for s in (0.0, 1.0) for r in (1e-3, 1e-1)]
    noise_grid, scale_grid = (1.0, 5.0, 20.0), (1.0, 2.0)
    got = batched_scores(unit, logw, means, scatter, weight_var, grid, *stack_folds(queries),
                         noise_grid, scale_grid)
    for c, (r, s) in enumerate(grid):
        covs = candidate_covariances(scatter, s, r, weight_var, model.n_dofs, model.n_basis)
        for i, scale in enumerate(scale_grid):
            for j, v in enumerate(noise_grid):
                lay_v = noise_layout(lay, v, residual, scale)
                ref = sum(predictive_score(lay_v, logw[f], means[f], covs[f], *queries[f])
                          for f in range(len(queries)))
                assert float(got[i, j, c]) == pytest.approx(ref, rel=1e-9, abs=1e-9)


def test_shared_scored_outputs_equal_recomputed():
    _, lay, logw, means, scatter, weight_var, residual, queries = scoring_problem(
        2, 2, 0.5, True)
    unit = noise_layout(lay, 1.0, residual)
    grid = [(1e-2, 0.0), (1e-2, 0.5), (1e-1, 1.0)]
    Z, V, Zs, truth = stack_folds(queries)
    args = (unit, logw, means, scatter, weight_var, grid, Z, V, Zs, truth, (1.0, 10.0),
            (1.0, 5.0))
    plain = batched_scores(*args)
    shared = batched_scores(*args, scored_outputs(unit, means, scatter, weight_var, Zs))
    assert torch.equal(plain, shared)
    other = scored_outputs(unit, means, scatter, weight_var, Zs * 0.5)   # other phases
    assert torch.equal(plain, batched_scores(*args, other))


def mixture_inputs(seed: int, K: int) -> tuple:
    """Random arguments of :func:`mixture_log_density` (G=2, c=3, F=2, B=4, X=5): probs,
    means, prior, cond, corrected, recording, target, ok."""
    g = torch.Generator().manual_seed(seed)
    G, c, F, B, X = 2, 3, 2, 4, 5
    probs = torch.softmax(torch.randn(G, c, F, B, K, generator=g, dtype=F64), -1)
    means = torch.randn(G, c, F, B, K, X, generator=g, dtype=F64)
    prior = 1.0 + torch.rand(c, F, 1, K, X, generator=g, dtype=F64)
    cond = prior * torch.rand(G, c, F, 1, K, X, generator=g, dtype=F64)
    lay = tp.InteractionProMP(n_components=1, n_basis=4, reg_covar=1e-2,
                              obs_noise=1e-3).fit(demos_for_scoring()).layout()
    corrected = [dataclasses.replace(lay, conditional_scale=s) for s in (1.0, 2.0)]
    recording = 0.1 * torch.ones(G, 1, 1, 1, X, dtype=F64)
    target = torch.randn(F, B, X, generator=g, dtype=F64)
    ok = torch.ones(F, B, X, dtype=torch.bool)
    return probs, means, prior, cond, corrected, recording, target, ok


def test_unscored_nonfinite_entries_are_left_out():
    probs, means, prior, cond, corrected, recording, target, ok = mixture_inputs(2, 2)
    ok[1, 2, 3] = False
    ref = mixture_log_density(probs, means, prior, cond, corrected, recording, target, ok)
    bad = means.clone()
    bad[..., 1, 2, :, 3] = math.inf                   # only the unscored entry
    got = mixture_log_density(probs, bad, prior, cond, corrected, recording, target, ok)
    assert torch.isfinite(ref).all()
    assert torch.allclose(got, ref, rtol=1e-13, atol=0)


def test_fold_queries_shared_until_a_demo_changes():
    demos = demos_for_scoring()
    lay = tp.InteractionProMP(n_components=1, n_basis=6, reg_covar=1e-2,
                              obs_noise=1e-3).fit(demos).layout()
    folds = [[0, 3, 6, 9], [1, 4, 7], [2, 5, 8]]
    first = selection.fold_queries(lay, demos, folds, 8)
    assert selection.fold_queries(lay, demos, folds, 8) is first
    for a, qs in first[0].items():
        for q, f in zip(qs, folds):
            for x, y in zip(q, selection_scoring.held_out_prefix_queries(
                    lay, demos, f, 8, (a,))[0]):
                assert torch.equal(x, y)
    demos.trajectories[3].add_(1.0)                      # in place: rebuilt
    again = selection.fold_queries(lay, demos, folds, 8)
    assert again is not first
    assert not torch.equal(again[1][1.0][1], first[1][1.0][1])


def test_diag_type_selection_equals_the_per_candidate_loop(monkeypatch):
    """covariance_type="diag": every candidate is uncoupled (s = 1)."""
    demos = demos_for_scoring(n=11)
    batched = tp.InteractionProMP(n_components=2, n_basis=8, random_state=0,
                                  covariance_type="diag").fit(demos)

    def fail(*a, **k):
        raise torch.linalg.LinAlgError("forced: score one candidate at a time")

    monkeypatch.setattr(selection, "batched_scores", fail)
    loop = tp.InteractionProMP(n_components=2, n_basis=8, random_state=0,
                               covariance_type="diag").fit(demos)
    a, b = batched.selection_.scores, loop.selection_.scores
    assert a.keys() == b.keys() and len(a) >= 4 * 7
    for key in a:
        assert a[key] == pytest.approx(b[key], rel=1e-9, abs=1e-9), key
    assert batched.selected_values() == loop.selected_values()


def test_per_demo_scores_sum_to_the_totals():
    """``per_demo=True`` gives each held-out demo's sum (0 for the padding of a short
    fold), equal to predictive_scores of that demo."""
    model, lay, logw, means, scatter, weight_var, residual, queries = scoring_problem(
        2, 2, 0.5, True)
    unit = noise_layout(lay, 1.0, residual)
    grid = [(1e-2, 0.0), (1e-1, 1.0)]
    args = (unit, logw, means, scatter, weight_var, grid, *stack_folds(queries), (1.0, 10.0),
            (1.0, 5.0))
    total = batched_scores(*args)
    per = batched_scores(*args, per_demo=True)                       # (S, G, C, F, B)
    assert per.shape == (*total.shape, 3, 4)
    assert torch.allclose(per.sum((-2, -1)), total, rtol=1e-12, atol=1e-9)
    assert (per[..., 1:, 3] == 0).all()                                  # padding
    covs = candidate_covariances(scatter, 0.0, 1e-2, weight_var, model.n_dofs, model.n_basis)
    for f, q in enumerate(queries):
        ref = selection_scoring.predictive_scores(noise_layout(lay, 10.0, residual, 5.0),
                                                  logw[f], means[f], covs[f], *q)
        assert torch.allclose(per[1, 1, 0, f, :len(ref)], ref, rtol=1e-9, atol=1e-9)


def test_pooling_choice_equals_the_per_fold_loop(monkeypatch):
    """The pooled prior's held-out scores (choose_pooling) from the batched scoring equal
    those of one predictive_scores per fold, and so does the choice."""
    demos = demos_for_scoring(n=12)
    batched = tp.InteractionProMP(n_components=2, n_basis=6, random_state=0).fit(demos)
    real = selection.batched_scores
    calls = []

    def fail_in_pooling(*a, **k):
        if k.get("per_demo"):
            calls.append(1)
            raise torch.linalg.LinAlgError("forced: score one fold at a time")
        return real(*a, **k)

    monkeypatch.setattr(selection, "batched_scores", fail_in_pooling)
    loop = tp.InteractionProMP(n_components=2, n_basis=6, random_state=0).fit(demos)
    assert calls                                           # the loop was taken
    a, b = batched.selection_.pooling_scores, loop.selection_.pooling_scores
    assert a.keys() == b.keys() == {0.0, 10.0}
    for key in a:
        assert a[key] == pytest.approx(b[key], rel=1e-9, abs=1e-9)
    assert batched.selection_.pooling == loop.selection_.pooling


#: ``selected_values()`` of ``InteractionProMP(n_components=K, random_state=0)`` on the
#: bundled toolbox demos, recorded with the per-candidate loop of ``predictive_score``
#: (``batched_scores`` forced to fail) when the folds became units-invariant
#: (:func:`~torchpromp.model.selection.fold_ids` on standardized weights, 2026-12-18;
#: the folds differ from before, so K = 5, 6, 8 chose differently); recorded again the
#: same way when the k-means starts became screened (``core.em.SCREENED_STARTS``,
#: 2026-12-24: other partitions for K = 4, 5, 8, so other choices)
TOOLBOX_SELECTED = {4: (0.001, 0.5, 50.0, None, 2.0), 5: (0.001, 0.0, 100.0, None, 5.0),
                    6: (0.001, 0.5, 100.0, None, 2.0), 7: (0.001, 0.5, 100.0, None, 2.0),
                    8: (0.001, 0.5, 100.0, None, 2.0)}


@pytest.mark.parametrize("K", sorted(TOOLBOX_SELECTED))
def test_toolbox_selection_unchanged_for_more_components(K):
    from torchpromp.pipeline.experiments.common import toolbox

    model = tp.InteractionProMP(n_components=K, random_state=0).fit(toolbox(0, (15, 20, 13)))
    # the grid's choice (the bands' noise and c are chosen apart where the prior is pooled)
    assert model.selection_.grid_best == pytest.approx(TOOLBOX_SELECTED[K])
