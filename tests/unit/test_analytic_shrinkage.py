"""Analytic shrinkage (Ledoit-Wolf / OAS toward a per-DoF diagonal target) and
``reg_covar="ledoit_wolf"`` / ``"oas"`` on InteractionProMP."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.covariance import OAS, LedoitWolf

import torchpromp as tp
from torchpromp.core.analytic_shrinkage import (
    AnalyticShrinkage,
    analytic_shrinkage,
    effective_sample_size,
    per_dof_target,
    shrinkage_intensity,
)
from torchpromp.model.fitting import ANALYTIC_FLOOR
from torchpromp.model.selection import NOISE_GRID

pytestmark = pytest.mark.usefixtures("one_thread")

SKLEARN = {"ledoit_wolf": LedoitWolf, "oas": OAS}


def correlated(M, d, seed):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(M, d)) @ rng.normal(size=(d, d)) + rng.normal(size=d)


def dense_reference(X, w, N, method):
    """The documented weighted formulas, written with explicit outer products (numpy)."""
    X, w = np.asarray(X, float), np.asarray(w, float)
    a = w / w.sum()
    n = 1.0 / np.sum(a ** 2)
    xc = X - a @ X
    outer = np.einsum("md,me->mde", xc, xc)
    S = np.einsum("m,mde->de", a, outer)
    p = S.shape[0]
    T = np.zeros_like(S)
    for j in range(p // N):
        blk = slice(j * N, (j + 1) * N)
        T[blk, blk] = np.eye(N) * np.trace(S[blk, blk]) / N
    dist2 = np.sum((S - T) ** 2)
    if method == "ledoit_wolf":
        beta = np.sum(a * np.sum((outer - S) ** 2, axis=(1, 2))) / n / p
        delta = dist2 / p
        rho = min(beta, delta) / delta
    else:
        rho = min(1.0, (np.sum(S ** 2) + np.trace(S) ** 2) / ((n + 1) * dist2))
    return rho, (1 - rho) * S + rho * T


@pytest.mark.parametrize("method", ["ledoit_wolf", "oas"])
@pytest.mark.parametrize("M,d,seed", [(8, 40, 0), (15, 60, 1), (50, 5, 2), (200, 3, 3),
                                      (3, 2, 4)])
def test_unit_weights_equal_sklearn(method, M, d, seed):
    X = correlated(M, d, seed)
    rho, cov = analytic_shrinkage(torch.tensor(X), method=method)
    ref = SKLEARN[method](assume_centered=False).fit(X)
    assert abs(float(rho) - ref.shrinkage_) < 1e-10
    np.testing.assert_allclose(cov.numpy(), ref.covariance_, rtol=0, atol=1e-10 * np.abs(
        ref.covariance_).max())


@pytest.mark.parametrize("method", ["ledoit_wolf", "oas"])
def test_zero_weights_drop_demos(method):
    """Weights in {0, 1}: n_eff is the count, so the result is sklearn's on the subset."""
    X = correlated(12, 30, 5)
    keep = np.array([1, 0, 1, 1, 0, 1, 1, 1, 0, 1, 1, 0], float)
    rho, cov = analytic_shrinkage(torch.tensor(X), torch.tensor(keep), method=method)
    ref = SKLEARN[method]().fit(X[keep > 0])
    assert abs(float(rho) - ref.shrinkage_) < 1e-10
    np.testing.assert_allclose(cov.numpy(), ref.covariance_, atol=1e-10)


@pytest.mark.parametrize("method", ["ledoit_wolf", "oas"])
def test_weighted_per_dof_matches_dense_reference(method):
    """Responsibility weights, 3 DoFs x 7 bases of very different scales."""
    rng = np.random.default_rng(6)
    X = correlated(10, 21, 6) * np.repeat([1.0, 100.0, 0.01], 7)
    R = rng.dirichlet(np.ones(3), size=10).T                       # (K=3, M)
    rho, cov = analytic_shrinkage(torch.tensor(X), torch.tensor(R), block_size=7,
                                  method=method)
    assert rho.shape == (3,) and cov.shape == (3, 21, 21)
    for k in range(3):
        r_ref, c_ref = dense_reference(X, R[k], 7, method)
        assert abs(float(rho[k]) - r_ref) < 1e-10
        np.testing.assert_allclose(cov[k].numpy(), c_ref, rtol=1e-10,
                                   atol=1e-12 * np.abs(c_ref).max())
    # rescaling the responsibilities changes nothing; n_eff is Kish's
    rho2, _ = analytic_shrinkage(torch.tensor(X), torch.tensor(3.7 * R), 7, method)
    torch.testing.assert_close(rho2, rho, rtol=1e-12, atol=1e-14)
    n_eff = effective_sample_size(torch.tensor(R))
    torch.testing.assert_close(n_eff, torch.tensor(R.sum(1) ** 2 / (R ** 2).sum(1)))


def test_per_dof_target_keeps_each_dof_scale():
    S = torch.diag(torch.tensor([1.0, 3.0, 100.0, 300.0], dtype=torch.float64))
    torch.testing.assert_close(per_dof_target(S, 2), torch.tensor(
        [2.0, 2.0, 200.0, 200.0], dtype=torch.float64))
    torch.testing.assert_close(per_dof_target(S, 4), torch.full((4,), 101.0,
                                                                dtype=torch.float64))


def test_structure_is_the_shrunk_covariance():
    X = torch.tensor(correlated(9, 12, 7))
    R = torch.tensor(np.random.default_rng(7).dirichlet(np.ones(2), size=9).T)
    rho, cov = analytic_shrinkage(X, R, 4, "oas")
    S = torch.stack([torch.cov(X.T, correction=0, aweights=R[k]) for k in range(2)])
    torch.testing.assert_close(AnalyticShrinkage(rho, 4)(S), cov, rtol=1e-10, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(M=st.integers(2, 12), D=st.integers(1, 3), N=st.integers(1, 6),
       seed=st.integers(0, 10_000), method=st.sampled_from(["ledoit_wolf", "oas"]),
       weighted=st.booleans())
def test_properties(M, D, N, seed, method, weighted):
    rng = np.random.default_rng(seed)
    d = D * N
    X = torch.tensor(rng.normal(size=(M, d)) * rng.uniform(0.1, 10, size=d))
    w = torch.tensor(rng.uniform(0.05, 1.0, size=M)) if weighted else None
    rho, cov = analytic_shrinkage(X, w, N, method)
    assert 0.0 <= float(rho) <= 1.0
    # a convex combination of a PSD S and rho T: eigenvalues >= rho * min target (the
    # shrinkage keeps each block's trace, so the target of the shrunk matrix is T)
    evals = torch.linalg.eigvalsh(cov)
    assert float(evals.min()) >= -1e-10 * float(evals.max())
    if float(rho) > 1e-12:                 # not a rounding residue of rho = 0
        target_min = float(per_dof_target(cov, N).min())
        assert target_min > 0
        assert float(evals.min()) >= float(rho) * target_min * (1 - 1e-8)
        torch.linalg.cholesky(cov)                                  # positive definite
    # M <= d samples: S is singular, only shrinkage makes it PD (M = 2 is degenerate for
    # Ledoit-Wolf: both centered outer products are equal, so the estimated variance is 0)
    if d >= M >= 3:
        assert float(rho) > 0
    perm = torch.as_tensor(rng.permutation(M))
    rho_p, cov_p = analytic_shrinkage(X[perm], None if w is None else w[perm], N, method)
    assert abs(float(rho_p) - float(rho)) < 1e-10
    torch.testing.assert_close(cov_p, cov, rtol=1e-9, atol=1e-12)


def test_bad_input():
    X = torch.randn(5, 6, dtype=torch.float64)
    with pytest.raises(ValueError, match="method must be one of"):
        shrinkage_intensity(X, method="ledoit")
    with pytest.raises(ValueError, match="block_size"):
        shrinkage_intensity(X, block_size=4)
    with pytest.raises(ValueError, match="NaN"):
        shrinkage_intensity(torch.full((5, 6), float("nan"), dtype=torch.float64))
    with pytest.raises(ValueError, match=">= 0"):
        shrinkage_intensity(X, -torch.ones(5, dtype=torch.float64))
    with pytest.raises(ValueError, match="positive sum"):
        shrinkage_intensity(X, torch.zeros(2, 5, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"\(M,\) or \(K, M\)"):
        shrinkage_intensity(X, torch.ones(4, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"\(M, d\)"):
        shrinkage_intensity(torch.randn(5, dtype=torch.float64))


# ------------------------------------------------------------------ InteractionProMP
@pytest.fixture(scope="module")
def demos(make_smooth_demos):
    return tp.Demonstrations(make_smooth_demos(M=8, D=3, seed=1), observed=[0])


@pytest.mark.parametrize("method", ["ledoit_wolf", "oas"])
def test_model_single_component_uses_the_analytic_estimate(demos, method, tmp_path):
    m = tp.InteractionProMP(n_components=1, n_basis=6, reg_covar=method).fit(demos)
    W = m.project(demos)
    rho, cov = analytic_shrinkage(W, None, 6, method)
    assert m.shrinkage_ == pytest.approx([float(rho)], abs=1e-10)
    assert m.reg_covar_ == ANALYTIC_FLOOR and m.coupling_shrinkage_ == 0.0
    expected = cov + torch.diag(m.reg_)
    torch.testing.assert_close(m.covariances_[0], expected, rtol=1e-8,
                               atol=1e-10 * float(expected.abs().max()))
    assert m.selection_ is not None                            # obs_noise="auto" selected
    assert m.selection_.noise == m.noise_scale_
    assert {k[:2] for k in m.selection_.scores} == {(ANALYTIC_FLOOR, 0.0)}
    assert m.noise_scale_ in NOISE_GRID
    torch.testing.assert_close(m.obs_noise_, m.residual_var_)     # both scaled by it
    # save / load keeps the intensities and the predictions
    m.save(tmp_path / "m.pt")
    m2 = tp.InteractionProMP.load(tmp_path / "m.pt")
    assert m2.reg_covar == method and m2.shrinkage_ == m.shrinkage_
    z = torch.linspace(0, 0.5, 8, dtype=torch.float64)
    v = demos.trajectories[0][:8, :1].to(torch.float64)
    torch.testing.assert_close(m2.predict(z, v, z), m.predict(z, v, z))


def test_model_mixture_intensity_per_component(make_two_task_demos):
    demos = make_two_task_demos(seed=0, n_per_task=(6, 6))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = tp.InteractionProMP(n_components=2, n_basis=8, reg_covar="ledoit_wolf",
                                obs_noise=1e-3, random_state=0).fit(demos)
    assert len(m.shrinkage_) == 2 and all(0 <= r <= 1 for r in m.shrinkage_)
    assert m.selection_ is None                                 # numeric noise: no selection
    post = m.condition(torch.linspace(0, 0.5, 10, dtype=torch.float64),
                       demos.trajectories[0][:10, :1].to(torch.float64))
    assert torch.isfinite(post.probs).all()
    # order invariance of the fit: permuting the demos gives the same intensities (as a set)
    perm = [3, 0, 7, 11, 1, 5, 2, 9, 4, 10, 6, 8]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m2 = tp.InteractionProMP(n_components=2, n_basis=8, reg_covar="ledoit_wolf",
                                 obs_noise=1e-3, random_state=0).fit(demos[perm])
    assert sorted(m2.shrinkage_) == pytest.approx(sorted(m.shrinkage_), abs=1e-8)


def test_invalid_options():
    with pytest.raises(ValueError, match="'auto' or 'ledoit_wolf' or 'oas'"):
        tp.InteractionProMP(reg_covar="ledoitwolf")
    with pytest.raises(ValueError, match="must be 'auto' or a number"):
        tp.InteractionProMP(obs_noise="oas")


def test_analytic_needs_full_covariance(demos):
    with pytest.raises(ValueError, match="covariance_type='full'"):
        tp.InteractionProMP(n_basis=6, reg_covar="oas", covariance_type="diag").fit(demos)
    with pytest.raises(ValueError, match="coupling_shrinkage='auto'"):
        tp.InteractionProMP(n_basis=6, reg_covar="oas", coupling_shrinkage=0.5).fit(demos)


def test_paths_that_bypass_fit_refuse(demos):
    from torchpromp.pipeline.crossval import fit_subsets

    masks = torch.ones(2, len(demos))
    masks[0, 0] = masks[1, 1] = 0
    with pytest.raises(ValueError, match="inside fit"):
        fit_subsets(demos, masks, 1, {"n_basis": 6, "reg_covar": "ledoit_wolf"})
