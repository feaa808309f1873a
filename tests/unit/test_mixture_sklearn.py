"""EM over weight vectors vs scikit-learn's GaussianMixture(covariance_type="full").

Same initial parameters, float64, ``tol=0`` and a fixed ``max_iter``: every fitted
parameter and the lower bound after every iteration must agree number for number.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture

import torchpromp as tp
from torchpromp.core.em import fit_em

RTOL = 1e-8


def overlapping_data(d, M, K, sep, seed):
    """K clusters sharing one anisotropic covariance, means ``sep`` apart (heavy overlap)."""
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(K, d)) * sep
    A = np.linalg.qr(rng.normal(size=(d, d)))[0] * rng.uniform(0.5, 1.5, size=d)
    labels = rng.integers(0, K, size=M)
    X = centers[labels] + rng.normal(size=(M, d)) @ A.T
    return X, labels, rng


def separated_data(d, M, K, seed):
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(K, d)) * 8.0
    labels = np.arange(M) % K
    covs = []
    for _ in range(K):
        A = rng.normal(size=(d, d)) / np.sqrt(d)
        covs.append(A @ A.T + 0.2 * np.eye(d))
    X = np.stack([rng.multivariate_normal(centers[l], covs[l]) for l in labels])
    return X, labels


def initial_guess(X, K, rng):
    M, d = X.shape
    w0 = rng.dirichlet(np.full(K, 5.0))
    m0 = X[rng.choice(M, K, replace=False)]
    base = np.cov(X.T, bias=True)
    c0 = np.stack([base * s + 0.05 * np.eye(d) for s in rng.uniform(0.5, 1.5, size=K)])
    return w0, m0, c0


def sklearn_fit(X, K, w0, m0, c0, reg, max_iter, tol=0.0):
    gm = GaussianMixture(K, covariance_type="full", weights_init=w0, means_init=m0,
                         precisions_init=np.linalg.inv(c0), tol=tol, max_iter=max_iter,
                         reg_covar=reg, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        gm.fit(X)
    return gm


def assert_close(a, b, rtol=RTOL, what=""):
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    err = np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)
    assert err <= rtol, f"{what}: relative max error {err:.3e} > {rtol:.1e}"


@pytest.mark.parametrize("d,M", [(10, 200), (25, 500), (40, 800)])
def test_em_matches_sklearn_same_init(d, M):
    K, reg, max_iter = 3, 1e-3, 10
    X, _, rng = overlapping_data(d, M, K, sep=0.3, seed=d)
    w0, m0, c0 = initial_guess(X, K, rng)
    gm = sklearn_fit(X, K, w0, m0, c0, reg, max_iter)
    # the check is not trivial: a good share of the responsibilities is soft
    pmax = gm.predict_proba(X).max(1)
    assert (pmax < 0.99).mean() > 0.1, (pmax < 0.99).mean()
    assert (pmax < 0.9).mean() > 0.02
    res = fit_em(torch.tensor(X), K, reg=reg, max_iter=max_iter, tol=0.0,
                 init=(torch.tensor(w0), torch.tensor(m0), torch.tensor(c0)))
    assert res.weights.dtype == torch.float64
    assert_close(res.weights[0], gm.weights_, what="weights")
    assert_close(res.means[0], gm.means_, what="means")
    assert_close(res.covariances[0], gm.covariances_, what="covariances")
    lbs = res.lower_bounds[0].numpy()
    assert lbs.shape == (max_iter,)
    assert_close(lbs, np.asarray(gm.lower_bounds_), what="lower bounds per iteration")
    assert_close(float(res.lower_bound[0]), gm.lower_bound_, what="lower bound")
    assert int(res.n_iter[0]) == gm.n_iter_ == max_iter
    assert not bool(res.converged[0]) and not gm.converged_
    # the parameters moved away from the init (EM did something)
    assert np.abs(res.means[0].numpy() - m0).max() > 0.1


def test_em_matches_sklearn_scalar_and_vector_reg_identical():
    """reg as a scalar and as a (d,) vector of the same value give identical fits."""
    K, d = 2, 12
    X, _, rng = overlapping_data(d, 150, K, sep=0.5, seed=7)
    w0, m0, c0 = initial_guess(X, K, rng)
    init = tuple(torch.tensor(a) for a in (w0, m0, c0))
    a = fit_em(torch.tensor(X), K, reg=1e-2, max_iter=5, tol=0.0, init=init)
    b = fit_em(torch.tensor(X), K, reg=torch.full((d,), 1e-2, dtype=torch.float64),
               max_iter=5, tol=0.0, init=init)
    torch.testing.assert_close(a.covariances, b.covariances, rtol=0, atol=0)
    gm = sklearn_fit(X, K, w0, m0, c0, 1e-2, 5)
    assert_close(a.covariances[0], gm.covariances_, what="covariances")


def weights_to_demos(W, D, N, rng, basis):
    """Trajectories ``(T_i, D)`` generated from DoF-major weights ``(M, D*N)``, ragged."""
    demos, times = [], []
    for w in W:
        T = int(rng.integers(30, 61))
        z = torch.linspace(0, 1, T, dtype=torch.float64)
        phi = basis(z)                                   # (T, N)
        y = phi @ torch.as_tensor(w).reshape(D, N).T     # (T, D)
        demos.append(y)
        times.append(z * rng.uniform(1.0, 3.0))
    return demos, times


def test_interaction_promp_matches_sklearn_scaling_none():
    D, N, K, M = 3, 6, 3, 240
    d = D * N
    X, _, rng = overlapping_data(d, M, K, sep=0.4, seed=3)
    basis = tp.RBFBasis(N)
    demos, times = weights_to_demos(X, D, N, rng, basis)
    dm = tp.Demonstrations(demos, times=times, observed=[0])
    probe = tp.InteractionProMP(n_basis=N)
    W = probe.project(dm).numpy()
    # the per-demo regression recovers the generating weights (ridge 1e-8)
    assert np.abs(W - X).max() < 1e-4 * np.abs(X).max()
    w0, m0, c0 = initial_guess(W, K, rng)
    reg, max_iter = 1e-3, 10
    model = tp.InteractionProMP(n_components=K, n_basis=N, reg_covar=reg, scaling="none",
                                max_iter=max_iter, tol=0.0, weights_init=w0, means_init=m0,
                                covariances_init=c0)
    with pytest.warns(tp.ConvergenceWarning, match="did not converge"):
        model.fit(dm)
    gm = sklearn_fit(W, K, w0, m0, c0, reg, max_iter)
    assert (gm.predict_proba(W).max(1) < 0.99).mean() > 0.1
    assert_close(model.weights_, gm.weights_, what="weights_")
    assert_close(model.means_, gm.means_, what="means_")
    assert_close(model.covariances_, gm.covariances_, what="covariances_")
    assert_close(model.lower_bounds_, np.asarray(gm.lower_bounds_), what="lower_bounds_")
    assert_close(model.lower_bound_, gm.lower_bound_, what="lower_bound_")
    assert model.n_iter_ == gm.n_iter_ == max_iter
    assert model.converged_ is False
    # scaling="none": reg_ is the absolute reg_covar on every weight dimension
    torch.testing.assert_close(model.reg_, torch.full((d,), reg, dtype=torch.float64))


def test_kmeanspp_fit_reaches_sklearn_best_of_10():
    K, d, M = 3, 8, 150
    X, _ = separated_data(d, M, K, seed=11)
    gm = GaussianMixture(K, covariance_type="full", n_init=10, tol=1e-10, max_iter=500,
                         reg_covar=1e-6, random_state=0).fit(X)
    res = fit_em(torch.tensor(X), K, reg=1e-6, max_iter=500, tol=1e-10, n_init=3,
                 generator=torch.Generator().manual_seed(0))
    assert bool(res.converged[0])
    lb = float(res.lower_bound[0])
    assert abs(lb - gm.lower_bound_) < 1e-6, (lb, gm.lower_bound_)
    # same solution up to a permutation of the components
    order = np.argsort(res.means[0, :, 0].numpy())
    sk_order = np.argsort(gm.means_[:, 0])
    assert_close(res.weights[0].numpy()[order], gm.weights_[sk_order], rtol=1e-6,
                 what="weights")
    assert_close(res.means[0].numpy()[order], gm.means_[sk_order], rtol=1e-6, what="means")
    assert_close(res.covariances[0].numpy()[order], gm.covariances_[sk_order], rtol=1e-5,
                 what="covariances")
    # and the recovered clusters are the true ones
    assert abs(np.sort(res.weights[0].numpy()) - 1 / 3).max() < 1e-9


def test_kmeanspp_restarts_keep_the_best():
    """n_init=3 keeps the restart whose lower bound is the largest of the 3 single fits."""
    X, _, _ = overlapping_data(6, 120, 4, sep=1.0, seed=5)
    Xt = torch.tensor(X)
    gen = torch.Generator().manual_seed(4)
    best = fit_em(Xt, 4, reg=1e-3, n_init=3, generator=gen, max_iter=200, tol=1e-9)
    gen = torch.Generator().manual_seed(4)
    singles = [float(fit_em(Xt, 4, reg=1e-3, n_init=1, generator=gen, max_iter=200,
                            tol=1e-9).lower_bound[0]) for _ in range(3)]
    assert float(best.lower_bound[0]) == pytest.approx(max(singles), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("use_init", [True, False])
def test_batched_loocv_masks_equal_separate_fits(use_init):
    K, d, M = 2, 10, 40
    X, _, rng = overlapping_data(d, M, K, sep=1.5, seed=21)
    Xt = torch.tensor(X)
    folds = [0, 7, 19, 33]
    mask = torch.ones(len(folds), M, dtype=torch.float64)
    for b, i in enumerate(folds):
        mask[b, i] = 0.0
    kw = {"reg": 1e-3, "max_iter": 200, "tol": 1e-7}
    if use_init:
        w0, m0, c0 = initial_guess(X, K, rng)
        init = tuple(torch.tensor(a) for a in (w0, m0, c0))
        batched = fit_em(Xt.expand(len(folds), M, d), K, mask=mask, init=init, **kw)
        separate = [fit_em(Xt[mask[b] > 0], K, init=init, **kw) for b in range(len(folds))]
    else:
        # the batched k-means seeding draws from the generator fold after fold, restart
        # after restart: the same sequence as separate fits sharing one generator
        batched = fit_em(Xt.expand(len(folds), M, d), K, mask=mask, n_init=2,
                         generator=torch.Generator().manual_seed(3), **kw)
        gen = torch.Generator().manual_seed(3)
        separate = [fit_em(Xt[mask[b] > 0], K, n_init=2, generator=gen, **kw)
                    for b in range(len(folds))]
    n_iters = set()
    for b, s in enumerate(separate):
        assert int(batched.n_iter[b]) == int(s.n_iter[0])
        n_iters.add(int(s.n_iter[0]))
        assert bool(batched.converged[b]) == bool(s.converged[0]) is True
        for f in ("weights", "means", "covariances", "lower_bound"):
            torch.testing.assert_close(getattr(batched, f)[b], getattr(s, f)[0],
                                       rtol=1e-10, atol=1e-12, msg=f"fold {b}: {f}")
        n = int(s.n_iter[0])
        torch.testing.assert_close(batched.lower_bounds[b, :n], s.lower_bounds[0, :n],
                                   rtol=1e-10, atol=1e-12)
        assert torch.isnan(batched.lower_bounds[b, n:]).all()
    # the folds are different problems: the fits differ from each other
    assert (batched.means[0] - batched.means[1]).abs().max() > 1e-6


def test_mask_zero_equals_dropping_and_full_fit_differs():
    """A masked-out demo has no influence at all, even a huge outlier."""
    K, d, M = 2, 5, 30
    X, _, rng = overlapping_data(d, M, K, sep=2.0, seed=2)
    X[4] += 1e3
    w0, m0, c0 = initial_guess(np.delete(X, 4, 0), K, rng)
    init = tuple(torch.tensor(a) for a in (w0, m0, c0))
    mask = torch.ones(1, M, dtype=torch.float64)
    mask[0, 4] = 0
    a = fit_em(torch.tensor(X), K, mask=mask, init=init, reg=1e-3, max_iter=20, tol=0.0)
    b = fit_em(torch.tensor(np.delete(X, 4, 0)), K, init=init, reg=1e-3, max_iter=20, tol=0.0)
    torch.testing.assert_close(a.means, b.means, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(a.covariances, b.covariances, rtol=1e-10, atol=1e-12)
    c = fit_em(torch.tensor(X), K, init=init, reg=1e-3, max_iter=20, tol=0.0)
    assert (c.means - b.means).abs().max() > 1.0


def test_kmeans_labels_translation_and_scale_invariant():
    from torchpromp.core.kmeans import kmeans_labels

    X, _, _ = overlapping_data(5, 90, 3, sep=3.0, seed=8)
    Xt = torch.tensor(X)
    ref = kmeans_labels(Xt, 3, torch.Generator().manual_seed(1))
    assert len(set(ref.tolist())) == 3
    for Y in (Xt + 1e9, Xt * 1e-6 - 5.0):
        got = kmeans_labels(Y, 3, torch.Generator().manual_seed(1))
        assert torch.equal(got, ref)
