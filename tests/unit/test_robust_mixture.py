"""Robust mixtures (issue 8, item 3): the pooled-covariance prior of the M-step.

Cause found on E4 (the pole, Sect. 4.5): with K = 3 one side of the pole is split into two
small components (5-8 demos in 200 weight dimensions). Their sample covariances have rank
``n_k - 1``; in every other direction only ``reg`` is left, so a new demo of that side is
improbable under them and the single large component of the *other* side wins recognition
(eq. 20): one-sided positions were recognized on the wrong side in 36 % of the LOOCV folds
and K = 3 predicted worse than K = 1. :func:`torchpromp.core.mixture.pool_covariances` shrinks
each component toward the pooled within-component covariance (``POOLING_DEMOS`` = 10
pseudo-demos, with ``reg_covar="auto"``). It is applied to the fitted mixture, after EM
(:func:`torchpromp.core.em_result.pooled_result`): inside the EM iterations it let components
empty at K >= 9 on E4.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import torchpromp as tp
from torchpromp import sim
from torchpromp.core.em import fit_em, fit_from, initialize
from torchpromp.core.em_result import pooled_result
from torchpromp.core.mixture import pool_covariances
from torchpromp.model.fitting import POOLING_DEMOS
from torchpromp.model.regularization_choice import RegularizationMixin
from torchpromp.pipeline.crossval import loocv


def _spd(rng, K, d):
    A = rng.standard_normal((K, d, d))
    return A @ A.transpose(0, 2, 1) / d + 0.1 * np.eye(d)


def test_pool_covariances_matches_numpy_reference():
    rng = np.random.default_rng(0)
    B, K, d = 2, 3, 4
    cov = np.stack([_spd(rng, K, d) for _ in range(B)])
    nk = rng.uniform(1, 10, (B, K))
    s = 2.0
    ref = np.empty_like(cov)
    for b in range(B):
        pooled = sum(nk[b, k] * cov[b, k] for k in range(K)) / nk[b].sum()
        for k in range(K):
            ref[b, k] = (nk[b, k] * cov[b, k] + s * pooled) / (nk[b, k] + s)
    out = pool_covariances(torch.tensor(cov), torch.tensor(nk), s)
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-12, atol=1e-12)


def test_pool_covariances_identity_cases_and_bad_input():
    rng = np.random.default_rng(1)
    cov = torch.tensor(_spd(rng, 3, 5))[None]
    nk = torch.tensor([[2.0, 5.0, 9.0]], dtype=torch.float64)
    assert pool_covariances(cov, nk, 0.0) is cov                  # scikit-learn's M-step
    torch.testing.assert_close(pool_covariances(cov[:, :1], nk[:, :1], 3.0), cov[:, :1],
                               rtol=0, atol=0)                  # K = 1: nothing to pool
    same = cov[:, :1].expand(1, 3, 5, 5)
    torch.testing.assert_close(pool_covariances(same, nk, 4.0), same)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="pooling strength"):
            pool_covariances(cov, nk, bad)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.1, 50.0))
def test_pool_covariances_properties(seed, s):
    """Positive definite; small components move toward the pool more than large ones."""
    rng = np.random.default_rng(seed)
    cov = torch.tensor(_spd(rng, 2, 3))[None]
    nk = torch.tensor([[1.0, 20.0]], dtype=torch.float64)
    out = pool_covariances(cov, nk, s)
    assert bool((torch.linalg.eigvalsh(out) > 0).all())
    pooled = (nk[0, 0] * cov[0, 0] + nk[0, 1] * cov[0, 1]) / nk.sum()
    moved = [float(torch.linalg.norm(out[0, k] - cov[0, k]) /
                   torch.linalg.norm(pooled - cov[0, k]).clamp_min(1e-300)) for k in (0, 1)]
    assert moved[0] == pytest.approx(s / (1 + s)) and moved[1] == pytest.approx(s / (20 + s))
    assert moved[0] > moved[1]


def test_em_without_pooling_is_unchanged():
    """pooling=0 (every numeric reg_covar) is the M-step the scikit-learn tests check."""
    rng = np.random.default_rng(2)
    X = torch.tensor(np.concatenate([rng.normal(0, 1, (15, 3)), rng.normal(4, 1, (15, 3))]))
    ref = fit_em(X, 2, reg=1e-3, generator=torch.Generator().manual_seed(0))
    start = initialize(X, None, 2, 1e-3, torch.Generator().manual_seed(0), pooling=0.0)
    res = fit_from(start, X, None, 1e-3, pooling=0.0)
    torch.testing.assert_close(res.covariances, ref.covariances, rtol=0, atol=0)
    pooled = fit_from(initialize(X, None, 2, 1e-3, torch.Generator().manual_seed(0),
                                 pooling=2.0), X, None, 1e-3, pooling=2.0)
    assert not torch.allclose(pooled.covariances, ref.covariances)
    # the same two clusters are found (the prior changes covariances, not the partition)
    torch.testing.assert_close(pooled.means.sort(1).values, ref.means.sort(1).values,
                               rtol=0, atol=0.05)


def test_pooling_only_with_auto_regularization():
    assert tp.InteractionProMP(n_components=3).pooling_strength() == POOLING_DEMOS
    assert POOLING_DEMOS == 10.0
    assert tp.InteractionProMP(n_components=3, reg_covar=1e-2).pooling_strength() == 0.0
    assert tp.InteractionProMP(n_components=3, covariance_type="ppca",
                               n_factors=2).pooling_strength() == 0.0


def _one_sided_loocv(monkeypatch, strength):
    """LOOCV on E4's pole data with numeric (pre-"auto") regularization, K = 1 and 3;
    returns (joint RMS, side accuracy) per K over the positions seen on one side only."""
    monkeypatch.setattr(RegularizationMixin, "pooling_strength", lambda self: float(strength))
    demos = sim.pole(seed=0)
    one = ~(demos.targets[:, 1].abs() < 0.07).numpy()
    res = loocv(demos, [1, 3], {"reg_covar": 1e-2, "obs_noise": 1e-3, "n_init": 3},
                n_obs=20, progress=False)
    err = [float(np.mean(np.asarray(v)[one])) for v in res["rms_per_fold"]]
    side = [float(np.mean(np.asarray(v)[one])) for v in res["recognition_accuracy_per_fold"]]
    return err, side


def test_pooling_fixes_e4_wrong_side_recognition(monkeypatch):
    """Without pooling K = 3 recognizes one-sided positions on the wrong side and predicts
    worse than K = 1 (the E4 symptom); with it K = 3 is better than K = 1."""
    err0, side0 = _one_sided_loocv(monkeypatch, 0.0)
    assert side0[1] < 0.85 and err0[1] > err0[0]          # the symptom
    err2, side2 = _one_sided_loocv(monkeypatch, 2.0)
    assert err2[0] == pytest.approx(err0[0])              # K = 1: nothing to pool
    assert side2[1] >= 0.95
    assert err2[1] < 0.8 * err2[0]


def test_pooled_result_pools_the_fitted_covariances_only():
    rng = np.random.default_rng(3)
    X = torch.tensor(np.concatenate([rng.normal(0, 1, (12, 4)), rng.normal(5, 1, (7, 4))]))
    res = fit_from(initialize(X, None, 2, 1e-3, torch.Generator().manual_seed(0)), X, None,
                   1e-3)
    n = torch.tensor([19.0], dtype=torch.float64)
    ref = pool_covariances(res.covariances, res.weights * 19.0, 2.0)
    weights, means = res.weights.clone(), res.means.clone()
    out = pooled_result(res, n, 2.0)                         # overwrites res.covariances
    torch.testing.assert_close(out.covariances, ref, rtol=1e-14, atol=1e-14)
    assert torch.equal(out.weights, weights) and torch.equal(out.means, means)
    for name in ("lower_bound", "n_iter"):
        assert torch.equal(getattr(out, name), getattr(res, name))
    # its Cholesky factors are those of the pooled covariances
    torch.testing.assert_close(out.chol @ out.chol.transpose(-1, -2), out.covariances)
    assert pooled_result(res, n, 0.0) is res


def test_fitted_mixture_is_the_pooled_em_result(monkeypatch):
    """A default fit ("auto") holds the EM result pooled with POOLING_DEMOS; EM itself
    (means, weights, lower bound) is that of the unpooled fit."""
    demos = sim.pole(seed=0)[list(range(0, 28, 2))]
    pooled = tp.InteractionProMP(n_components=2, n_init=2).fit(demos)
    monkeypatch.setattr(RegularizationMixin, "pooling_strength", lambda self: 0.0)
    plain = tp.InteractionProMP(n_components=2, n_init=2).fit(demos)
    assert pooled.selected_values() == plain.selected_values()
    torch.testing.assert_close(pooled.means_, plain.means_, rtol=1e-10, atol=1e-12)
    assert pooled.lower_bound_ == pytest.approx(plain.lower_bound_, rel=1e-12)
    nk = (plain.weights_ * len(demos))[None]
    torch.testing.assert_close(pooled.covariances_,
                               pool_covariances(plain.covariances_[None], nk, POOLING_DEMOS)[0],
                               rtol=1e-10, atol=1e-14)


def test_pool_covariances_in_place_equals_the_copy():
    rng = np.random.default_rng(4)
    cov = torch.tensor(_spd(rng, 3, 5))[None].repeat(2, 1, 1, 1)
    nk = torch.tensor([[2.0, 5.0, 9.0], [1.0, 1.0, 30.0]], dtype=torch.float64)
    ref = pool_covariances(cov, nk, 2.0)
    work = cov.clone()
    out = pool_covariances(work, nk, 2.0, inplace=True)
    assert out is work
    torch.testing.assert_close(out, ref, rtol=0, atol=0)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::torchpromp.DegenerateComponentWarning")  # K=9 of 28
def test_pooled_prior_empties_no_component_in_e4_folds():
    """E4 at K = 9: with the prior inside every M-step 10 of the 28 LOOCV folds lost a
    component; applied to the fitted mixtures (the default) none does."""
    from torchpromp.pipeline.crossval import fit_subsets

    demos = sim.pole(seed=0)
    masks = 1.0 - torch.eye(len(demos), dtype=torch.float64)
    fits = fit_subsets(demos, masks, 9, {"random_state": 0})
    assert [e for e in fits.errors if e] == []
    assert all(m is not None and m.covariances_.isfinite().all() for m in fits.models)
