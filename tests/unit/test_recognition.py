"""Unsupervised recognition of the task from the human's movement (Sect. 3.3.2).

Synthetic multi-task interaction data (``three_task_demos`` of tests/conftest.py): the
human reaches to one of three targets (with person-to-person variability), the robot's
joints move in correlation.
Labels are never given to ``fit``; components are mapped to labels by a majority vote of
the training demos' EM assignments, then every left-out demo is recognized from the human's
trajectory only (its full trajectory, and its first 40 %).
"""

from __future__ import annotations

import warnings
from collections import Counter

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.core.linalg import cholesky
from torchpromp.core.mixture import estimate_log_gaussian_prob

F64 = torch.float64
pytestmark = pytest.mark.usefixtures("one_thread")


def training_components(model, demos):
    """EM assignment (argmax responsibility) of each training demo."""
    W = model.project(demos)
    L = cholesky(model.covariances_)
    logp = estimate_log_gaussian_prob(W[None], model.means_[None], L[None])[0]
    return (logp + torch.log(model.weights_)).argmax(-1)


def component_to_label(model, demos):
    comps = training_components(model, demos).tolist()
    labels = demos.labels.tolist()
    votes = {}
    for c, lab in zip(comps, labels):
        votes.setdefault(c, Counter())[lab] += 1
    return {c: v.most_common(1)[0][0] for c, v in votes.items()}


def recognize(model, demo, fraction=1.0):
    """Component recognized from the human DoFs of a demo up to phase ``fraction``."""
    y = demo.trajectories[0]
    z = demo.phases()[0]
    keep = z <= fraction + 1e-12
    post = model.condition(z[keep], y[keep][:, model.observed])
    return int(post.component), post


def loo_accuracy(demos, make_model, fractions):
    """Leave-one-out accuracy per observed fraction; key "purity": the share of training
    demos whose EM component maps to their own label (averaged over folds)."""
    correct = {f: 0 for f in fractions}
    purity = 0.0
    M = len(demos)
    for i in range(M):
        train = demos[[j for j in range(M) if j != i]]
        model = make_model()
        with warnings.catch_warnings():
            warnings.simplefilter("error", tp.ConvergenceWarning)   # EM must converge
            model.fit(train)
        mapping = component_to_label(model, train)
        comps = training_components(model, train).tolist()
        purity += np.mean([mapping[c] == lab for c, lab in zip(comps, train.labels.tolist())])
        truth = int(demos.labels[i])
        for f in fractions:
            comp, post = recognize(model, demos[i], f)
            assert torch.isfinite(post.log_likelihood).all()
            correct[f] += int(mapping.get(comp, -1) == truth)
    out = {f: correct[f] / M for f in fractions}
    out["purity"] = purity / M
    return out


def test_synthetic_data_is_as_described(make_three_task_demos):
    demos = make_three_task_demos()
    assert len(demos) == 36 and demos.n_dofs == 7
    assert len(set(demos.lengths)) > 5                     # ragged
    assert demos.labels.tolist() == [0] * 12 + [1] * 12 + [2] * 12


@pytest.mark.slow
def test_loo_recognition_default_model(make_three_task_demos):
    """Defaults except n_components=3: 100 % from the full trajectory, >= 95 % from 40 %."""
    demos = make_three_task_demos(seed=0)
    acc = loo_accuracy(demos, lambda: tp.InteractionProMP(n_components=3), (1.0, 0.4))
    assert acc["purity"] == 1.0, acc
    assert acc[1.0] == 1.0, acc
    assert acc[0.4] >= 0.95, acc


def test_fit_invariant_to_units_of_a_dof(make_three_task_demos):
    """scaling="dof": one DoF in mm instead of m gives the same model (rescaled)."""
    demos = make_three_task_demos(seed=2, n_per_task=10)
    factor = torch.ones(demos.n_dofs, dtype=F64)
    factor[2] = 1000.0
    mm = tp.Demonstrations([t * factor for t in demos.trajectories], demos.times,
                           demos.dof_names, demos.observed, demos.labels)
    a = tp.InteractionProMP(n_components=3).fit(demos)
    b = tp.InteractionProMP(n_components=3).fit(mm)
    N = a.n_basis
    s = factor.repeat_interleave(N)
    assert a.n_iter_ == b.n_iter_
    torch.testing.assert_close(b.weights_, a.weights_, rtol=1e-7, atol=1e-9)
    torch.testing.assert_close(b.means_ / s, a.means_, rtol=1e-7, atol=1e-9)
    torch.testing.assert_close(b.covariances_ / (s[:, None] * s[None]), a.covariances_,
                               rtol=1e-6, atol=1e-9 * float(a.covariances_.abs().max()))
    # densities scale by 1000^-N per demo
    assert b.lower_bound_ + N * np.log(1000.0) == pytest.approx(a.lower_bound_, rel=1e-9)
    # and recognition from the human trajectory gives the same probabilities
    for i in (0, 15, 29):
        pa = recognize(a, demos[i])[1].probs
        pb = recognize(b, mm[i])[1].probs
        torch.testing.assert_close(pa, pb, rtol=1e-6, atol=1e-9)


def test_held_out_recognition_and_probs_sharpen(make_three_task_demos):
    """50/50 split (6 training demos per task): every test demo is recognized from its full
    human trajectory, confidently, and more confidently than from its first 20 %."""
    demos = make_three_task_demos(seed=1)
    train, test = demos[list(range(0, 36, 2))], demos[list(range(1, 36, 2))]
    model = tp.InteractionProMP(n_components=3).fit(train)
    mapping = component_to_label(model, train)
    assert sorted(mapping.values()) == [0, 1, 2]
    p_early, p_full, correct = [], [], 0
    for i in range(len(test)):
        truth = int(test.labels[i])
        comp = {lab: c for c, lab in mapping.items()}[truth]
        p_early.append(float(recognize(model, test[i], 0.2)[1].probs[comp]))
        c_full, post = recognize(model, test[i], 1.0)
        p_full.append(float(post.probs[comp]))
        correct += int(c_full == comp)
    assert correct == len(test), f"held-out accuracy {correct}/{len(test)}"
    assert np.mean(p_full) > 0.99
    assert np.median(p_full) >= np.median(p_early)


@pytest.mark.slow
def test_realistic_defaults_scales_and_dimensions(make_three_task_demos):
    """DoFs in metres (~0.1 m motion), millimetres (x1000) and radians, 200 weight dims.

    Only n_components is given: relative reg_covar / obs_noise must handle the scales.
    """
    demos = make_three_task_demos(seed=2, n_per_task=10, human_scale=(1.0, 1.0, 1000.0),
                             robot_dofs=4, extra_robot=3)
    assert demos.n_dofs == 10
    spans = torch.stack([t.amax(0) - t.amin(0) for t in demos.trajectories]).mean(0)
    assert spans[2] > 50 and spans[0] < 1.0                  # mm vs m
    model = tp.InteractionProMP(n_components=3)
    assert model.n_basis * demos.n_dofs == 200
    acc = loo_accuracy(demos, lambda: tp.InteractionProMP(n_components=3), (1.0, 0.4))
    assert acc["purity"] == 1.0, acc      # EM clusters the tasks despite the units
    assert acc[1.0] >= 0.95, acc
    assert acc[0.4] >= 0.95, acc


@pytest.mark.slow
def test_loo_recognition_other_seeds(make_three_task_demos):
    for seed in (3, 4):
        demos = make_three_task_demos(seed=seed)
        acc = loo_accuracy(demos, lambda: tp.InteractionProMP(n_components=3), (1.0, 0.4))
        assert acc[1.0] == 1.0, (seed, acc)
        assert acc[0.4] >= 0.95, (seed, acc)
