"""Prediction-quality evaluation (torchpromp.pipeline.quality)."""

from __future__ import annotations

import functools
import itertools
import statistics

import numpy as np
import pytest

import torchpromp as tp
from torchpromp.baselines.nearest_neighbor import NearestNeighbor
from torchpromp.pipeline.quality import (
    combine_quality,
    evaluate_quality,
    fitted_quality,
    loo_quality,
    z_values,
)

T = 50


def _features(t):
    return np.stack([np.sin(np.pi * t), np.cos(np.pi * t), t], -1)          # (T, 3)


def _smooth(rng, n_dofs, t, scale=1.0):
    """n_dofs random smooth curves (T, n_dofs): random weights on 3 smooth features."""
    return _features(t) @ (scale * rng.normal(size=(3, n_dofs)))


def linear_coupled(M, seed=0, noise=0.01, labels=False):
    """2 observed DoFs; the 2 inferred ones are a fixed linear map of them plus noise."""
    rng = np.random.default_rng(seed)
    A = np.array([[1.0, -0.5], [0.3, 0.8]])
    t = np.linspace(0.0, 1.0, T)
    trajs, labs = [], []
    for i in range(M):
        o = _smooth(rng, 2, t)
        lab = i % 2
        if labels:
            o = o + (4.0 if lab else -4.0)
        inf = o @ A.T + noise * rng.normal(size=(T, 2))
        trajs.append(np.concatenate([o, inf], 1))
        labs.append(lab)
    return tp.Demonstrations(trajs, observed=[0, 1], labels=labs if labels else None)


def independent(M, seed=0):
    """The inferred DoFs are drawn independently of the observed ones."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, T)
    trajs = [np.concatenate([_smooth(rng, 2, t), _smooth(rng, 2, t)], 1) for _ in range(M)]
    return tp.Demonstrations(trajs, observed=[0, 1])


def factory(K=1):
    # a fixed reg_covar keeps the fits fast (the "auto" default selects it by held-out fits)
    return lambda: tp.InteractionProMP(n_components=K, n_basis=8, reg_covar=1e-2)


def test_conditioning_beats_prior_when_coupled():
    train, test = linear_coupled(30, seed=0), linear_coupled(10, seed=1)
    res = evaluate_quality(train, test, factory())
    assert res["n_train"] == 30 and res["n_test"] == 10
    assert res["ratio_prior"] < 0.7
    assert res["rms_conditioned"] < res["rms_nn"]
    assert res["uncertainty"] in ("predictive", "latent")
    for key in ("rms_conditioned_per_demo", "rms_prior_per_demo", "rms_nn_per_demo"):
        assert res[key].shape == (10,) and np.isfinite(res[key]).all()
    assert res["coverage_per_demo"].shape == (10, 3)
    assert "recognition_accuracy" not in res


def test_ratio_near_one_when_independent():
    train, test = independent(100, seed=2), independent(30, seed=3)
    res = evaluate_quality(train, test, factory())
    assert abs(res["ratio_prior"] - 1.0) < 0.15


def test_coverage_in_unit_interval_and_monotone():
    train, test = linear_coupled(20, seed=4), linear_coupled(6, seed=5)
    levels = (0.2, 0.5, 0.9, 0.95, 0.99)
    res = evaluate_quality(train, test, factory(), levels=levels)
    cov = [res["coverage"][a] for a in levels]
    assert all(0.0 <= c <= 1.0 for c in cov)
    assert all(a <= b for a, b in itertools.pairwise(cov))
    per = res["coverage_per_demo"]
    assert ((per >= 0) & (per <= 1)).all() and (np.diff(per, axis=1) >= 0).all()


def test_z_values_match_normal_quantiles():
    z = z_values((0.5, 0.9, 0.95))
    ref = [statistics.NormalDist().inv_cdf((1 + a) / 2) for a in (0.5, 0.9, 0.95)]
    np.testing.assert_allclose(z.numpy(), ref, rtol=1e-6)
    with pytest.raises(ValueError):
        z_values((0.5, 1.0))


def test_rms_and_coverage_match_direct_numpy_computation():
    train, test = linear_coupled(20, seed=6), linear_coupled(3, seed=7)
    res = evaluate_quality(train, test, factory(), observed_fraction=0.4)
    model = factory()().fit(train)
    nn = NearestNeighbor().fit(train)
    i = 1
    z, y = test.phases()[i], test.trajectories[i]
    n = round(0.4 * T)
    post = model.condition(z[:n], y[:n, [0, 1]])
    kw = {"predictive": True} if res["uncertainty"] == "predictive" else {}
    dist = post.trajectory(z, dofs=[2, 3], **kw)
    mean, std = dist.mean.numpy(), dist.std.numpy()
    prior = model.trajectory(z, dofs=[2, 3]).mean[int(post.component)].numpy()
    nn_pred = nn.predict(z[:n], y[:n, [0, 1]], z).numpy()
    truth = y[:, [2, 3]].numpy()
    np.testing.assert_allclose(res["rms_conditioned_per_demo"][i],
                               np.sqrt(np.mean((mean - truth) ** 2)), rtol=1e-10)
    np.testing.assert_allclose(res["rms_prior_per_demo"][i],
                               np.sqrt(np.mean((prior - truth) ** 2)), rtol=1e-10)
    np.testing.assert_allclose(res["rms_nn_per_demo"][i],
                               np.sqrt(np.mean((nn_pred - truth) ** 2)), rtol=1e-10)
    for j, a in enumerate((0.5, 0.9, 0.95)):
        za = statistics.NormalDist().inv_cdf((1 + a) / 2)
        frac = np.mean(np.abs(truth - mean) <= za * std)
        np.testing.assert_allclose(res["coverage_per_demo"][i, j], frac, atol=1e-12)
    # along the movement: per fifth of the phase, pooled over the test demos (numpy)
    inside, count, sd2, er2 = (np.zeros(5) for _ in range(4))
    z95 = statistics.NormalDist().inv_cdf(0.975)
    for zi, yi in zip(test.phases(), test.trajectories):
        d = model.condition(zi[:n], yi[:n, [0, 1]]).trajectory(zi, dofs=[2, 3], **kw)
        e = np.abs(yi[:, [2, 3]].numpy() - d.mean.numpy())
        b = np.minimum((zi.numpy() * 5).astype(int), 4)
        for k in range(5):
            sel = b == k
            inside[k] += (e[sel] <= z95 * d.std.numpy()[sel]).sum()
            count[k] += e[sel].size
            sd2[k] += (d.std.numpy()[sel] ** 2).sum()
            er2[k] += (e[sel] ** 2).sum()
    np.testing.assert_allclose(res["coverage_by_phase"], inside / count, atol=1e-12)
    np.testing.assert_allclose(res["width_by_phase"], np.sqrt(sd2 / er2), rtol=1e-10)
    pooled = (res["coverage_by_phase"] * count).sum() / count.sum()
    np.testing.assert_allclose(pooled, res["coverage"][0.95], atol=1e-12)
    np.testing.assert_allclose(res["rms_conditioned"], res["rms_conditioned_per_demo"].mean())
    np.testing.assert_allclose(res["ratio_prior"], res["rms_conditioned"] / res["rms_prior"])
    np.testing.assert_allclose(res["ratio_nn"], res["rms_conditioned"] / res["rms_nn"])


def test_recognition_accuracy_with_labels():
    train, test = linear_coupled(20, seed=8, labels=True), linear_coupled(6, seed=9, labels=True)
    res = evaluate_quality(train, test, factory(K=2))
    assert res["recognition_accuracy"] == 1.0
    assert set(res["component_per_demo"].tolist()) == {0, 1}
    full = evaluate_quality(train, test, factory(K=2), label_samples=None)
    assert full["recognition_accuracy"] == 1.0
    # every task recognized: the recognized demos' coverage along the phase is the whole's
    np.testing.assert_allclose(res["coverage_by_phase_recognized"], res["coverage_by_phase"],
                               atol=1e-12)
    assert np.isnan(res["coverage_by_phase_misrecognized"]).all()
    # one demo marked misrecognized: the split follows the per-demo phase bins
    marked = dict(res, correct_per_demo=np.where(np.arange(6) == 2, 0.0, 1.0))
    split = combine_quality([marked])
    bins = res["phase_bins_per_demo"].reshape(6, 5, 4)
    rest = bins[np.arange(6) != 2].sum(0)
    np.testing.assert_allclose(split["coverage_by_phase_misrecognized"],
                               bins[2, :, 1] / bins[2, :, 0], atol=1e-12)
    np.testing.assert_allclose(split["coverage_by_phase_recognized"], rest[:, 1] / rest[:, 0],
                               atol=1e-12)
    assert split["recognition_accuracy"] == 5 / 6


def test_fit_params_reach_fit():
    # labels that cut across the two clusters: a fit started from them (labels=True) keeps
    # another partition than k-means finds, so fit_params that were dropped would show
    base = linear_coupled(20, seed=8, labels=True)
    train = tp.Demonstrations(base.trajectories, observed=[0, 1], labels=[i // 10 for i in range(20)])
    test = linear_coupled(6, seed=9, labels=True)
    got = evaluate_quality(train, test, factory(K=2), fit_params={"labels": True})
    ref = fitted_quality(factory(K=2)().fit(train, labels=True), test, train)
    default = evaluate_quality(train, test, factory(K=2))
    np.testing.assert_array_equal(got["rms_conditioned_per_demo"], ref["rms_conditioned_per_demo"])
    assert not np.array_equal(got["rms_conditioned_per_demo"], default["rms_conditioned_per_demo"])
    loo = loo_quality(train[[0, 1, 2, 3, 10, 11, 12, 13]], factory(K=2), fit_params={"labels": True})
    assert loo["n_fits"] == 8
    with pytest.raises(TypeError, match="fit_params must be a dict"):
        evaluate_quality(train, test, factory(K=2), fit_params=[("labels", True)])
    with pytest.raises(TypeError):                       # not an argument of fit
        evaluate_quality(train, test, factory(K=2), fit_params={"label": True})


def test_loo_fits_one_model_per_demo():
    demos = linear_coupled(6, seed=10)
    calls = []

    def counting():
        calls.append(1)
        return factory()()

    res = loo_quality(demos, counting)
    assert len(calls) == 6 and res["n_fits"] == 6
    assert res["n_test"] == 6 and res["n_train"] == 5
    assert res["rms_conditioned_per_demo"].shape == (6,)
    # fold 2 is evaluate_quality on the other five demos
    one = evaluate_quality(demos[[0, 1, 3, 4, 5]], demos[[2]], factory())
    np.testing.assert_allclose(res["rms_conditioned_per_demo"][2],
                               one["rms_conditioned_per_demo"][0], rtol=1e-10)
    # pooled coverage = entry-weighted mean of the per-demo coverage (equal lengths here)
    for j, a in enumerate(res["levels"]):
        np.testing.assert_allclose(res["coverage"][a], res["coverage_per_demo"][:, j].mean())


def test_loo_factory_of_the_training_demos_never_sees_the_left_out_demo():
    # a factory taking one argument gets each fold's training demos: a choice made there
    # (here K from the number of training demos) is nested inside the leave-one-out
    demos = linear_coupled(6, seed=10, labels=True)
    left_out_first = []

    def chooser(train):
        assert isinstance(train, tp.Demonstrations) and len(train) == 5
        seen = {float(y[0, 0]) for y in train.trajectories}
        left_out_first.append([float(y[0, 0]) for y in demos.trajectories
                               if float(y[0, 0]) not in seen])
        K = 2 if len(left_out_first) % 2 else 1
        return tp.InteractionProMP(n_components=K, n_basis=8, reg_covar=1e-2)

    res = loo_quality(demos, chooser)
    # fold i left out demo i, and no other
    assert left_out_first == [[float(y[0, 0])] for y in demos.trajectories]
    assert res["n_components_per_demo"].tolist() == [2, 1, 2, 1, 2, 1]
    # a zero-argument factory still works, and reports its K; so does a partial of the
    # class, whose parameters all have defaults
    assert loo_quality(demos, factory(2))["n_components_per_demo"].tolist() == [2] * 6
    part = functools.partial(tp.InteractionProMP, n_components=2, n_basis=8, reg_covar=1e-2)
    assert loo_quality(demos, part)["n_components_per_demo"].tolist() == [2] * 6


def test_combine_pools_demos():
    train = linear_coupled(12, seed=11)
    r1 = evaluate_quality(train, linear_coupled(3, seed=12), factory())
    r2 = evaluate_quality(train, linear_coupled(5, seed=13), factory())
    both = combine_quality([r1, r2])
    assert both["n_test"] == 8 and both["n_fits"] == 2
    np.testing.assert_allclose(
        both["rms_nn"], np.concatenate([r1["rms_nn_per_demo"], r2["rms_nn_per_demo"]]).mean())


def test_bad_input():
    demos = linear_coupled(4, seed=14)
    with pytest.raises(ValueError):
        evaluate_quality(demos, demos, factory(), observed_fraction=0.0)
    with pytest.raises(ValueError):
        loo_quality(demos[[0]], factory())


# ---------------------------------------------------------------- fitted_quality (checkpoints)
def test_fitted_quality_equals_evaluate_quality_of_the_same_fit():
    train, test = linear_coupled(20, seed=8, labels=True), linear_coupled(6, seed=9, labels=True)
    ref = evaluate_quality(train, test, factory(K=2), observed_fraction=0.4)
    model = factory(K=2)().fit(train)
    got = fitted_quality(model, test, train, observed_fraction=0.4)
    for key in ("rms_conditioned", "rms_prior", "rms_nn", "ratio_prior", "ratio_nn",
                "recognition_accuracy", "n_train", "n_test"):
        assert got[key] == ref[key], key
    assert got["coverage"] == ref["coverage"]
    np.testing.assert_array_equal(got["rms_nn_per_demo"], ref["rms_nn_per_demo"])
    # without the training demos: no nearest neighbour and no label map, the rest the same
    alone = fitted_quality(model, test, observed_fraction=0.4)
    assert np.isnan(alone["rms_nn"]) and np.isnan(alone["ratio_nn"])
    assert "recognition_accuracy" not in alone
    assert alone["ratio_prior"] == ref["ratio_prior"] and alone["coverage"] == ref["coverage"]


def test_fitted_quality_without_coupling_predicts_the_prior():
    # the advice of the evaluation report when conditioning hurts: coupling_shrinkage=1.0
    train, test = linear_coupled(20, seed=10), linear_coupled(5, seed=11)
    model = tp.InteractionProMP(n_components=1, n_basis=8, coupling_shrinkage=1.0).fit(train)
    res = fitted_quality(model, test, train)
    assert res["ratio_prior"] == pytest.approx(1.0, abs=1e-9)
    coupled = fitted_quality(tp.InteractionProMP(n_components=1, n_basis=8).fit(train), test)
    assert coupled["ratio_prior"] < 0.7


def test_fitted_quality_bad_input():
    train = linear_coupled(8, seed=12)
    with pytest.raises(RuntimeError, match="not fitted"):
        fitted_quality(factory()(), train)
    with pytest.raises(TypeError, match="fitted torchpromp.InteractionProMP"):
        fitted_quality(object(), train)
    model = factory()().fit(train)
    other = tp.Demonstrations(train.trajectories, observed=[0])
    with pytest.raises(ValueError, match=r"the test demos observes DoFs \[0\], the model \[0, 1\]"):
        fitted_quality(model, other)
    with pytest.raises(TypeError, match="Demonstrations"):
        fitted_quality(model, train.trajectories)
    with pytest.raises(ValueError, match="observed_fraction"):
        fitted_quality(model, train, observed_fraction=0.0)
