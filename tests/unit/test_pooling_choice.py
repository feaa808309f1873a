"""The pooled prior chosen by the held-out folds (``torchpromp.model.selection.choose_pooling``):
kept where the tasks share their covariance, dropped where each task's own coupling, learned
from enough demos, predicts better than a blend of every task's."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.core.mixture import pool_covariances
from torchpromp.model.fitting import POOLING_DEMOS
from torchpromp.model.selection import PREFIXES, choose_pooling, noise_layout
from torchpromp.model.selection_scoring import stack_folds

pytestmark = pytest.mark.usefixtures("one_thread")
T = 60


def opposite_couplings(per_task=20, seed=0, sign=(1.0, -1.0)):
    """Two tasks (offsets +-3 in the human's DoF, so they are told apart); within a task the
    robot's amplitude follows the human's with the task's sign."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)
    trajs, labels = [], []
    for k in (0, 1):
        for _ in range(per_task):
            a = rng.normal()
            human = (3.0 if k else -3.0) + a * np.sin(np.pi * t) + 0.3 * rng.normal() * t
            robot = sign[k] * a * np.sin(np.pi * t) + 0.05 * rng.normal(size=T)
            trajs.append(np.stack([human + 0.01 * rng.normal(size=T), robot], 1))
            labels.append(k)
    return tp.Demonstrations(trajs, observed=[0], labels=labels)


def test_opposite_couplings_drop_the_pooled_prior():
    demos = opposite_couplings()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = tp.InteractionProMP(n_components=2, n_basis=8).fit(demos, labels=True)
    sc = model.selection_.pooling_scores
    assert model.pooling_ == 0.0 and sc[0.0] > sc[POOLING_DEMOS]
    assert model.pooling_strength() == 0.0
    assert model.selected_values()[5] == 0.0
    # the fitted covariances are the components' own: each keeps its coupling's sign
    N = model.n_basis
    for k, sign in ((0, 1.0), (1, -1.0)):
        cross = model.covariances_[k, :N, N:].diagonal().sum()
        assert float(cross) * sign > 0
    # the same tasks with the same coupling keep it (the pooled estimate is as good)
    same = opposite_couplings(sign=(1.0, 1.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        shared = tp.InteractionProMP(n_components=2, n_basis=8).fit(same, labels=True)
    assert shared.pooling_ == POOLING_DEMOS


def test_choose_pooling_ties_keep_the_pooled_prior_and_fold_fits_inherit_it():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(4, 4))
    cov = torch.tensor(A @ A.T + np.eye(4))[None, None].repeat(2, 2, 1, 1)  # equal components
    nk = torch.tensor([[3.0, 5.0], [4.0, 4.0]], dtype=torch.float64)
    torch.testing.assert_close(pool_covariances(cov, nk, 10.0), cov)
    # with equal components pooling changes nothing, so the two scores tie: pooled kept
    demos = opposite_couplings(per_task=6, sign=(1.0, 1.0))
    model = tp.InteractionProMP(n_components=2, n_basis=8).fit(demos, labels=True)
    logw = torch.log(torch.tensor([[0.5, 0.5]] * 2, dtype=torch.float64))
    means = torch.zeros(2, 2, 4, dtype=torch.float64)
    z = torch.linspace(0, 1, 5, dtype=torch.float64)[None]
    small = tp.InteractionProMP(n_components=2, n_basis=2).fit(demos, labels=True)
    lay = small.layout()
    unit = noise_layout(lay, 1.0, lay.residual_var)
    q = (z, torch.zeros(1, 5, 1, dtype=torch.float64), z, torch.zeros(1, 5, 1, dtype=torch.float64))
    queries = {a: [q, q] for a in PREFIXES}
    stacked = {a: stack_folds(qs) for a, qs in queries.items()}
    best = (0.0, 0.0, 1.0, None, 1.0)              # (reg, s, noise, n_factors, c): cov itself
    chosen, scores = choose_pooling(unit, logw, means, cov, nk, torch.zeros(4, dtype=torch.float64),
                                    (queries, stacked, 40), best, 10.0)
    assert chosen == 10.0 and scores[0.0] == pytest.approx(scores[10.0], abs=1e-12)
    # a preset fit (cross-validation folds) uses the pooling of the full fit's choice
    fold = tp.InteractionProMP(n_components=2, n_basis=8).preset_selection(
        model.selected_values())
    assert fold.pooling_ == model.pooling_
    fold.preset_selection(model.selected_values()[:5] + (0.0,))
    assert fold.pooling_strength() == 0.0


def test_the_choice_is_saved_with_the_model(tmp_path):
    demos = opposite_couplings(per_task=12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = tp.InteractionProMP(n_components=2, n_basis=8).fit(demos, labels=True)
    model.save(tmp_path / "m.pt")
    back = tp.InteractionProMP.load(tmp_path / "m.pt")
    assert back.pooling_ == model.pooling_ and back.pooling_strength() == model.pooling_strength()
    assert f"pooled prior {model.pooling_strength():g} demos" in repr(back)
