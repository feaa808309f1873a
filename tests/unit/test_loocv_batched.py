"""The batched fold predictions of LOOCV (predict_inferred_each: every demo by its own
model, the folds' priors stacked) equal one predict_inferred call per fold, and the
Cartesian metrics of several prediction sets in one forward-kinematics call equal one call
per set."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.pipeline import crossval
from torchpromp.pipeline.crossval import fit_subsets, loocv
from torchpromp.pipeline.metrics import cartesian_metrics, cartesian_metrics_sets
from torchpromp.pipeline.prediction import (
    InferredPrediction,
    per_demo,
    predict_inferred,
    predict_inferred_each,
)

pytestmark = pytest.mark.usefixtures("one_thread")

TOL = 1e-10


def four_dof_demos(observed, seed=0, n_per_task=(4, 4), T=(30, 48)):
    """Two tasks, D = 4 (two observed DoFs), ragged lengths, labelled."""
    rng = np.random.default_rng(seed)
    trajs, times, labels = [], [], []
    for k, n in enumerate(n_per_task):
        for _ in range(n):
            Ti = int(rng.integers(*T))
            z = np.linspace(0, 1, Ti)
            a, b = rng.normal(1.0, 0.2, size=2)
            h1 = a * np.sin(np.pi * z) if k == 0 else a * z ** 2
            h2 = b * z + 0.3 * k
            r1 = 0.5 * a * np.cos(np.pi * z) + 0.8 * k
            r2 = (-1) ** k * b * z ** 2
            y = np.stack([h1, r1, h2, r2], 1) + 0.01 * rng.normal(size=(Ti, 4))
            trajs.append(y)
            times.append(np.arange(Ti) * 0.02)
            labels.append(k)
    return tp.Demonstrations(trajs, times, dof_names=["h1", "r1", "h2", "r2"],
                             observed=observed, labels=labels)


def fold_models(demos, K, **kw):
    M = len(demos)
    fits = fit_subsets(demos, 1.0 - torch.eye(M, dtype=torch.float64), K,
                       {"n_basis": 6, "random_state": 0, **kw}, warm_start=True)
    assert all(m is not None for m in fits.models)
    return fits.models


def per_model(models, demos, **kw):
    """The reference: one predict_inferred call per (model, demo)."""
    smp = per_demo(kw.pop("samples", None), len(demos))
    each = [predict_inferred(m, demos[i], samples=smp[i:i + 1], **kw)
            for i, m in enumerate(models)]
    probs = torch.stack([p.probs for p in each])
    return InferredPrediction([p.mean for p in each], probs, probs.argmax(-1), each[0].dofs)


def assert_same(got, ref):
    assert len(got.mean) == len(ref.mean)
    for a, b in zip(got.mean, ref.mean):
        assert a.shape == b.shape
        assert torch.allclose(a, b, rtol=0, atol=TOL)
    assert torch.allclose(got.probs, ref.probs, rtol=0, atol=TOL)
    assert torch.equal(got.component, ref.component)
    assert got.dofs == ref.dofs


@pytest.mark.parametrize("observed", [["h1", "h2"], ["h1"], ["h1", "r1"]])
@pytest.mark.parametrize("K", [1, 2])
@pytest.mark.parametrize("kw", [{}, {"fraction": 0.4, "mode": "mixture"}, {"n_obs": 7},
                                {"samples": "last"}, {"fraction": 0.6, "n_obs": 5}])
def test_predict_inferred_each_equals_one_call_per_model(observed, K, kw):
    # ["h1", "h2"] = DoFs 0 and 2: non-contiguous blocks (gathers); the others slices
    demos = four_dof_demos(observed)
    models = fold_models(demos, K)
    got = predict_inferred_each(models, demos, **kw)
    assert_same(got, per_model(models, demos, **kw))


def test_predict_inferred_each_per_demo_samples_and_small_chunks(monkeypatch):
    demos = four_dof_demos(["h1", "h2"])
    models = fold_models(demos, 2)
    rng = np.random.default_rng(1)
    samples = [np.sort(rng.choice(len(z), size=int(rng.integers(1, 9)), replace=False))
               for z in demos.phases()]                       # ragged: NaN-padded chunks
    ref = per_model(models, demos, samples=samples)
    assert_same(predict_inferred_each(models, demos, samples=samples), ref)
    from torchpromp.pipeline import prediction
    monkeypatch.setattr(prediction, "FOLD_CHUNK_BYTES", 1)     # one demo per chunk
    assert_same(predict_inferred_each(models, demos, samples=samples), ref)


def test_predict_inferred_each_numeric_regularization_and_mixture():
    demos = four_dof_demos(["h1", "h2"], seed=2, n_per_task=(5, 5))
    models = fold_models(demos, 2, reg_covar=1e-2, obs_noise=1e-3, n_init=2)
    for mode in ("map", "mixture"):
        assert_same(predict_inferred_each(models, demos, fraction=0.5, mode=mode),
                    per_model(models, demos, fraction=0.5, mode=mode))


def test_predict_inferred_each_incompatible_models_one_by_one():
    demos = four_dof_demos(["h1", "h2"])
    a = tp.InteractionProMP(n_components=1, n_basis=6, random_state=0).fit(demos[1:])
    b = tp.InteractionProMP(n_components=1, n_basis=7, random_state=0).fit(demos[:-1])
    two = demos[[0, len(demos) - 1]]
    assert_same(predict_inferred_each([a, b], two, fraction=0.5),
                per_model([a, b], two, fraction=0.5))


def test_predict_inferred_each_checks_arguments():
    demos = four_dof_demos(["h1", "h2"])
    models = fold_models(demos, 1)
    with pytest.raises(ValueError, match="models"):
        predict_inferred_each(models[:-1], demos)
    with pytest.raises(ValueError, match="mode"):
        predict_inferred_each(models, demos, mode="max")
    with pytest.raises(TypeError):
        predict_inferred_each(models, list(demos.trajectories))


class PlanarArm:
    """A nonlinear fake robot: the end effector of a planar two-link arm of the inferred
    joints (z = 0)."""

    dtype = torch.float64

    def __call__(self, q):
        a, b = q[..., 0], q[..., 0] + q[..., 1]
        return torch.stack([a.cos() + 0.7 * b.cos(), a.sin() + 0.7 * b.sin(),
                            torch.zeros_like(a)], -1)


def reference_each(models, demos, fraction=1.0, samples=None, n_obs=None, mode="map",
                   max_bytes=None):
    return per_model(models, demos, fraction=fraction, samples=samples, n_obs=n_obs,
                     mode=mode)


def assert_results_equal(a, b):
    assert a.keys() == b.keys()
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, list) and x and isinstance(x[0], list):
            for u, v in zip(x, y):
                assert np.allclose(u, v, rtol=0, atol=TOL, equal_nan=True), k
        elif isinstance(x, list) and x and isinstance(x[0], float):
            assert np.allclose(x, y, rtol=0, atol=TOL, equal_nan=True), k
        else:
            assert x == y, k


@pytest.mark.parametrize("kw", [{"warm_start": True},
                                {"fraction": 0.5, "mode": "mixture", "warm_start": True},
                                {"n_obs": 6, "samples": "last"}])
def test_loocv_equals_one_prediction_per_fold(kw, monkeypatch):
    demos = four_dof_demos(["h1", "h2"], n_per_task=(4, 3))
    mk = {"n_basis": 6, "random_state": 0}
    got, gp = loocv(demos, [1, 2], mk, robot=PlanarArm(), progress=False,
                    return_predictions=True, **kw)
    monkeypatch.setattr(crossval, "predict_inferred_each", reference_each)
    ref, rp = loocv(demos, [1, 2], mk, robot=PlanarArm(), progress=False,
                    return_predictions=True, **kw)
    assert_results_equal(got, ref)
    assert gp.keys() == rp.keys()
    for K in gp:
        for a, b in zip(gp[K], rp[K]):
            assert torch.allclose(a, b, rtol=0, atol=TOL)
    assert "cartesian_error" in got and "recognition_accuracy" in got


def test_cartesian_metrics_sets_equal_one_call_per_set():
    g = torch.Generator().manual_seed(0)
    truths = [torch.randn(T, 2, generator=g, dtype=torch.float64) for T in (5, 9, 3)]
    sets = [[t + 0.1 * torch.randn(t.shape, generator=g, dtype=torch.float64) for t in truths]
            for _ in range(3)]
    sets[1][2] = None                                   # a failed fold
    robot = PlanarArm()
    got = cartesian_metrics_sets(robot, sets, truths)
    for s, res in zip(sets, got):
        ok = [i for i, p in enumerate(s) if p is not None]
        ref = cartesian_metrics(robot, [s[i] for i in ok], [truths[i] for i in ok])
        for key in ("mean", "rms", "final"):
            assert torch.allclose(res[key][ok], ref[key], rtol=0, atol=1e-14)
            assert all(math.isnan(float(res[key][i])) for i in range(3) if i not in ok)
    empty = cartesian_metrics_sets(robot, [[None] * 3], truths)[0]
    assert bool(torch.isnan(empty["mean"]).all())
    with pytest.raises(ValueError, match="predictions"):
        cartesian_metrics_sets(robot, [sets[0][:2]], truths)


@pytest.mark.filterwarnings("ignore::torchpromp.DegenerateComponentWarning")   # K=3 of 7
def test_loocv_in_threads_equals_serial_bit_for_bit():
    """n_jobs runs the K values in threads: the same numbers, in the caller's K order, and
    the warning filters and intra-op threads as they were."""
    import warnings

    demos = four_dof_demos(["h1", "h2"], n_per_task=(4, 3))
    mk = {"n_basis": 6, "random_state": 0}
    ks = [2, 1, 3]
    serial, sp = loocv(demos, ks, mk, robot=PlanarArm(), progress=False, warm_start=True,
                       return_predictions=True)
    filters = list(warnings.filters)
    threads = torch.get_num_threads()
    par, pp = loocv(demos, ks, mk, robot=PlanarArm(), progress=False, warm_start=True,
                    return_predictions=True, n_jobs=3)
    assert warnings.filters == filters and torch.get_num_threads() == threads
    assert par["n_components"] == ks
    assert par.keys() == serial.keys()
    for k in serial:
        assert par[k] == serial[k] or (
            np.array_equal(par[k], serial[k], equal_nan=True)), k
    for K in sp:
        for a, b in zip(sp[K], pp[K]):
            assert (a is None and b is None) or torch.equal(a, b)


@pytest.mark.parametrize("bad, err", [(0, ValueError), (-2, ValueError), (1.5, TypeError),
                                      (True, TypeError)])
def test_loocv_n_jobs_checked(bad, err):
    demos = four_dof_demos(["h1", "h2"], n_per_task=(3, 3))
    with pytest.raises(err, match="n_jobs"):
        loocv(demos, [1, 2], {"n_basis": 6}, progress=False, n_jobs=bad)


def test_n_jobs_for():
    from torchpromp.pipeline.resources import n_jobs_for

    assert n_jobs_for(None, 5) == 1
    assert n_jobs_for(4, 2) == 2
    assert n_jobs_for(-1, 1000) >= 1
    assert n_jobs_for(3, 0) == 1


@pytest.mark.parametrize("kw", [{}, {"fraction": 0.6, "mode": "mixture"}])
def test_predict_inferred_each_compressed_equals_full_form(monkeypatch, kw):
    """Observations longer than ``2 N`` steps are conditioned as N pseudo-observations per
    DoF (``torchpromp.core.compression``); the predictions equal the full form's."""
    from torchpromp.core import observations

    demos = four_dof_demos(["h1", "h2"])
    models = fold_models(demos, 2)
    calls = []
    real = observations.compress_positions
    monkeypatch.setattr(observations, "compress_positions",
                        lambda *a: calls.append(1) or real(*a))
    got = predict_inferred_each(models, demos, **kw)
    assert calls                                          # the compressed form ran
    monkeypatch.setattr(observations, "MIN_STEPS_PER_BASIS", 10**9)
    assert_same(got, predict_inferred_each(models, demos, **kw))
