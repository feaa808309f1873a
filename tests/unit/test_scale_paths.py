"""Fast paths of issue 12 against their reference paths: chunked E/M-steps equal the
unchunked ones, warm-started LOOCV folds equal cold fits on a well-separated problem."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.core import mixture
from torchpromp.core.em import fit_em
from torchpromp.pipeline.crossval import fit_subsets, loocv

pytestmark = pytest.mark.usefixtures("one_thread")


def blobs(M=60, d=12, K=3, sep=6.0, seed=0):
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(K, d)) * sep
    lab = np.arange(M) % K
    return torch.tensor(centers[lab] + rng.normal(size=(M, d)))


def test_demo_chunks_cover_and_respect_budget():
    chunks = mixture.demo_chunks(100, 1000, max_bytes=8 * 100 * 64)
    assert [c.stop - c.start for c in chunks] == [64] * 15 + [40]
    assert chunks[0].start == 0 and chunks[-1].stop == 1000
    assert mixture.demo_chunks(100, 10) == [slice(0, 10)]
    assert len(mixture.demo_chunks(10 ** 9, 3)) == 3                    # at least one demo


def test_chunked_em_equals_unchunked(monkeypatch):
    X = blobs(M=90, d=10).expand(2, 90, 10)
    mask = torch.ones(2, 90, dtype=torch.float64)
    mask[1, :7] = 0
    kw = {"reg": 1e-3, "n_init": 2, "max_iter": 30, "tol": 1e-9}
    ref = fit_em(X, 3, mask=mask, generator=torch.Generator().manual_seed(0), **kw)
    monkeypatch.setattr(mixture, "CHUNK_BYTES", 8 * 2 * 3 * 10 * 7)    # 7 demos per chunk
    assert len(mixture.demo_chunks(2 * 3 * 10, 90)) == 13
    got = fit_em(X, 3, mask=mask, generator=torch.Generator().manual_seed(0), **kw)
    assert got.n_iter.tolist() == ref.n_iter.tolist()
    for f in ("weights", "means", "covariances", "lower_bound"):
        torch.testing.assert_close(getattr(got, f), getattr(ref, f), rtol=1e-10, atol=1e-10)


def separated_demos(seed=0, n=6):
    """Three well-separated tasks, 2 DoFs (1 observed), labelled."""
    rng = np.random.default_rng(seed)
    trajs, labels = [], []
    for k in range(3):
        for _ in range(n):
            z = np.linspace(0, 1, 40)
            a = 1 + 0.05 * rng.normal()
            h = a * np.sin((k + 1) * np.pi * z) + 3 * k
            r = a * np.cos((k + 1) * np.pi * z) - 2 * k
            trajs.append(np.stack([h, r], 1) + 0.01 * rng.normal(size=(40, 2)))
            labels.append(k)
    return tp.Demonstrations(trajs, observed=[0], labels=labels)


KW = {"n_basis": 6, "n_init": 3, "max_iter": 200, "tol": 1e-12, "random_state": 0,
      "reg_covar": 1e-2, "obs_noise": 1e-3}


def test_warm_started_folds_equal_cold_fits():
    demos = separated_demos()
    M = len(demos)
    masks = 1.0 - torch.eye(M, dtype=torch.float64)[[0, 7, 15]]
    warm = fit_subsets(demos, masks, 3, KW, warm_start=True)
    cold = fit_subsets(demos, masks, 3, KW)
    for b in range(3):
        w, c = warm.models[b], cold.models[b]
        assert w.converged_ and c.converged_
        assert w.n_iter_ < c.n_iter_ or w.n_iter_ <= 3
        # the same optimum up to the labelling of the components
        perm = torch.cdist(w.means_, c.means_).argmin(-1)
        assert sorted(perm.tolist()) == [0, 1, 2]
        torch.testing.assert_close(w.weights_, c.weights_[perm], rtol=1e-8, atol=1e-10)
        torch.testing.assert_close(w.means_, c.means_[perm], rtol=1e-8, atol=1e-8)
        torch.testing.assert_close(w.covariances_, c.covariances_[perm], rtol=1e-6,
                                   atol=1e-9)
        assert w.lower_bound_ == pytest.approx(c.lower_bound_, rel=1e-10)


def test_warm_loocv_matches_cold_loocv():
    demos = separated_demos(seed=1, n=4)
    kw = {**KW, "n_init": 2}
    warm = loocv(demos, [1, 3], kw, progress=False, warm_start=True)
    cold = loocv(demos, [1, 3], kw, progress=False)
    np.testing.assert_allclose(warm["rms_per_fold"], cold["rms_per_fold"], rtol=1e-6,
                               atol=1e-9)
    assert warm["recognition_accuracy"] == cold["recognition_accuracy"]


def test_threads_for_small_work_uses_one_thread_and_restores(monkeypatch):
    from torchpromp.core import threads

    old = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        seen = []
        with threads.threads_for(10.0):
            seen.append(torch.get_num_threads())
        with threads.threads_for(1e12):
            seen.append(torch.get_num_threads())
        monkeypatch.setattr(threads, "SMALL_WORK", 0.0)
        with threads.threads_for(10.0):
            seen.append(torch.get_num_threads())
        assert seen == [1, 2, 2] and torch.get_num_threads() == 2
        with pytest.raises(RuntimeError), threads.threads_for(1.0):
            raise RuntimeError("restored on error too")
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(old)


def test_condition_equal_at_one_and_two_threads(monkeypatch):
    from torchpromp.core import threads

    demos = separated_demos(seed=2, n=4)
    model = tp.InteractionProMP(n_components=3, **{k: v for k, v in KW.items()
                                                    if k != "tol"}).fit(demos)
    z, y = demos.phases()[0][::5], demos.trajectories[0][::5, :1]
    old = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        a = model.condition(z, y).trajectory(z, [1]).mean             # one thread inside
        monkeypatch.setattr(threads, "SMALL_WORK", 0.0)
        b = model.condition(z, y).trajectory(z, [1]).mean             # two threads
    finally:
        torch.set_num_threads(old)
    torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
