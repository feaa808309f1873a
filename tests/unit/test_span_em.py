"""EM in the span of the demos (M < d, torchpromp.core.span) against the dense loop,
against scikit-learn, and its densities against the d x d covariances."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture

from torchpromp.core import span
from torchpromp.core.em import fit_em, fit_from, initialize
from torchpromp.core.em_result import final_log_resp
from torchpromp.core.mixture import (
    coupling_factor,
    covariance_cholesky,
    e_step,
    estimate_gaussian_parameters,
    estimate_log_gaussian_prob,
    identity,
)


def rel(a, b):
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-300))


def overlapping(M, d, K, sep, seed):
    """K overlapping clusters, fewer demos than dimensions."""
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(K, d)) * sep
    X = centers[np.arange(M) % K] + rng.normal(size=(M, d))
    return torch.tensor(X)


def problems(X, B, reg):
    M, d = X.shape
    mask = torch.ones(B, M, dtype=X.dtype)
    mask[1 % B, 3] = 0.0
    mask[2 % B, :5] = 0.0
    regs = reg * torch.linspace(0.5, 2.0, d, dtype=X.dtype).expand(B, d)
    return X[None].expand(B, M, d), mask, regs


@pytest.mark.parametrize("M,d,K,reg,pool,seed", [(12, 40, 3, 2.0, 1.0, 3), (24, 30, 3, 1.0, 3.0, 1),
                                                 (20, 50, 2, 0.5, 0.0, 2)])
def test_span_loop_equals_dense_loop(M, d, K, reg, pool, seed):
    X, mask, regs = problems(overlapping(M, d, K, 0.3, seed), 3, reg)
    gens = [torch.Generator().manual_seed(i) for i in range(3)]
    start = initialize(X, mask, K, regs, gens, 2, pooling=pool)
    dense = fit_from(start, X, mask, regs, max_iter=30, tol=0.0, pooling=pool, in_span=False)
    fast = fit_from(start, X, mask, regs, max_iter=30, tol=0.0, pooling=pool)
    assert span.applicable(X, regs, None, identity)
    for f in ("weights", "means", "covariances", "chol", "lower_bound", "lower_bounds"):
        assert rel(getattr(fast, f), getattr(dense, f)) < 1e-10, f
    assert torch.equal(fast.n_iter, dense.n_iter)
    assert fast.resp is None


@pytest.mark.parametrize("s,pool", [(0.5, 0.0), (0.9, 2.0), (1.0, 1.0)])
def test_coupled_span_loop_equals_dense_loop(s, pool):
    """The coupling shrinkage (1 - s) S + s blockdiag(S) of the M-step, in the span."""
    X, mask, regs = problems(overlapping(12, 40, 3, 0.3, 7), 3, 2.0)
    shrink = coupling_factor(s, 4, 10)
    start = initialize(X, mask, 3, regs, [torch.Generator().manual_seed(i) for i in range(3)],
                       2, shrink=shrink, pooling=pool)
    assert span.applicable(X, regs, shrink, identity)
    dense = fit_from(start, X, mask, regs, max_iter=30, tol=0.0, shrink=shrink, pooling=pool,
                     in_span=False)
    fast = fit_from(start, X, mask, regs, max_iter=30, tol=0.0, shrink=shrink, pooling=pool)
    for f in ("weights", "means", "covariances", "chol", "lower_bounds"):
        assert rel(getattr(fast, f), getattr(dense, f)) < 1e-10, f


def test_span_loop_freezes_converged_problems_like_the_dense_loop():
    """With tol > 0 the problems stop at different iterations; each keeps its own last
    M-step in both loops."""
    X, mask, regs = problems(overlapping(15, 40, 3, 0.1, 4), 4, 4.0)
    start = initialize(X, mask, 3, regs, [torch.Generator().manual_seed(i) for i in range(4)], 3,
                       screen=1)          # the k-means starts themselves: long EM runs
    dense = fit_from(start, X, mask, regs, max_iter=200, tol=1e-5, in_span=False)
    fast = fit_from(start, X, mask, regs, max_iter=200, tol=1e-5)
    assert torch.equal(fast.n_iter, dense.n_iter)
    assert len(set(dense.n_iter.tolist())) > 1 and int(dense.n_iter.min()) > 10
    for f in ("weights", "means", "covariances", "lower_bound"):
        assert rel(getattr(fast, f), getattr(dense, f)) < 1e-10, f


def test_span_densities_equal_the_dense_covariances():
    torch.manual_seed(0)
    B, M, d, K = 2, 10, 30, 3
    X = torch.randn(B, M, d, dtype=torch.float64) * 3
    resp = torch.softmax(torch.randn(B, M, K, dtype=torch.float64), -1)
    mask = torch.ones(B, M, dtype=torch.float64)
    mask[0, 2] = 0.0
    reg = torch.rand(B, d, dtype=torch.float64) * 1e-3 + 1e-4
    for s in (0.0, 0.3, 0.9):
        shrink = None if s == 0 else coupling_factor(s, 3, 10)
        c = span.coordinates(X, reg, shrink)
        params = span.m_step(c, resp, mask, lambda C, nk: C)
        nk, means, cov = estimate_gaussian_parameters(X, resp, mask, reg, shrink=shrink)
        want = estimate_log_gaussian_prob(X, means, covariance_cholesky(cov))
        got = span.log_prob(c, params, d)
        assert rel(got, want) < 1e-10, s
        torch.testing.assert_close(params.nk, nk, rtol=1e-14, atol=0)


def test_span_fit_matches_sklearn_with_fewer_demos_than_dimensions():
    K, M, d, reg = 2, 16, 30, 2.0
    X = overlapping(M, d, K, 0.1, 5).numpy()
    rng = np.random.default_rng(0)
    w0 = np.array([0.4, 0.6])
    m0 = X[rng.choice(M, K, replace=False)]
    c0 = np.stack([np.cov(X.T, bias=True) * s + 0.5 * np.eye(d) for s in (0.8, 1.2)])
    gm = GaussianMixture(K, covariance_type="full", weights_init=w0, means_init=m0,
                         precisions_init=np.linalg.inv(c0), tol=0.0, max_iter=8, reg_covar=reg)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        gm.fit(X)
    assert (gm.predict_proba(X).max(1) < 0.9).sum() >= 2          # soft responsibilities
    res = fit_em(torch.tensor(X), K, reg=reg, max_iter=8, tol=0.0,
                 init=tuple(torch.tensor(a) for a in (w0, m0, c0)))
    for got, want in ((res.weights[0], gm.weights_), (res.means[0], gm.means_),
                      (res.covariances[0], gm.covariances_),
                      (res.lower_bounds[0], gm.lower_bounds_)):
        assert rel(got, torch.as_tensor(np.asarray(want))) < 1e-9


def test_shared_warm_start_equals_materialized_copies():
    """Warm-started folds (stride-0 data and parameters) compute the first E-step once."""
    X0 = overlapping(14, 30, 2, 0.4, 6)
    full = fit_em(X0, 2, reg=0.5, n_init=2)
    B = 5
    mask = 1.0 - torch.eye(14, dtype=torch.float64)[:B]
    reg = torch.full((B, 30), 0.5, dtype=torch.float64)
    init = (full.weights[0], full.means[0], full.covariances[0])
    shared = fit_from(initialize(X0[None].expand(B, 14, 30), mask, 2, reg, init=init),
                      X0[None].expand(B, 14, 30), mask, reg, max_iter=50, tol=1e-8)
    copies = fit_from(initialize(X0.repeat(B, 1, 1), mask, 2, reg,
                                 init=tuple(t.repeat(B, *[1] * t.ndim) for t in init)),
                      X0.repeat(B, 1, 1), mask, reg, max_iter=50, tol=1e-8)
    for f in ("weights", "means", "covariances", "lower_bound"):
        assert rel(getattr(shared, f), getattr(copies, f)) < 1e-12, f


def test_span_applies_only_where_exact():
    X = torch.zeros(2, 5, 10, dtype=torch.float64)
    reg = torch.ones(2, 10, dtype=torch.float64)
    assert span.applicable(X, reg, None, identity)
    assert not span.applicable(X, reg, torch.ones(10, 10, dtype=torch.float64), identity)
    assert not span.applicable(X, reg, None, lambda t: t)                  # multi-process
    assert not span.applicable(torch.zeros(2, 10, 10, dtype=torch.float64), reg, None,
                               identity)                                    # M = d
    assert span.applicable(X, reg, coupling_factor(0.4, 2, 5), identity)
    assert span.coupling_of(coupling_factor(0.4, 2, 5), 10) == pytest.approx((0.4, 5))
    assert span.applicable(X, reg, coupling_factor(1.0, 2, 5), identity)       # "diag"
    other = coupling_factor(0.4, 2, 5)
    other[3, 7] = 0.5
    assert not span.applicable(X, reg, other, identity)                     # not a coupling
    reg[0, 3] = float("inf")
    assert not span.applicable(X, reg, None, identity)                      # not finite
    reg[0, 3] = 0.0
    assert not span.applicable(X, reg, None, identity)                      # reg_covar = 0


def test_span_log_resp_equals_an_e_step_on_the_returned_parameters():
    X, mask, regs = problems(overlapping(15, 40, 3, 0.1, 4), 3, 3.0)
    start = initialize(X, mask, 3, regs, [torch.Generator().manual_seed(i) for i in range(3)], 2)
    res = fit_from(start, X, mask, regs, max_iter=100, tol=1e-6, cholesky=False)
    assert res.chol is None and res.log_resp is not None
    full = fit_from(start, X, mask, regs, max_iter=100, tol=1e-6)
    want = e_step(X, full.weights, full.means, full.chol, mask)[1]
    assert rel(final_log_resp(res, X, mask), want) < 1e-9
    dense = fit_from(start, X, mask, regs, max_iter=100, tol=1e-6, in_span=False)
    assert dense.log_resp is None
    assert rel(final_log_resp(dense, X, mask), want) < 1e-9


@pytest.mark.parametrize("reg", [1e-2, 1e-5, 1e-8])
def test_span_densities_hold_for_tiny_reg_and_a_large_offset(reg):
    """Whitening by a tiny reg (data 1e8 x the regularizer) and demos far from the
    origin: the span densities still equal the dense Cholesky ones."""
    torch.manual_seed(1)
    B, M, D, N, K = 2, 30, 8, 20, 3
    d = D * N
    X = (torch.randn(M, d, dtype=torch.float64) @ torch.randn(d, d, dtype=torch.float64) * 0.1
         + 5.0)[None].expand(B, M, d).contiguous()
    resp = torch.softmax(torch.randn(B, M, K, dtype=torch.float64) * 3, -1)
    mask = torch.ones(B, M, dtype=torch.float64)
    regs = (reg * (1 + torch.rand(d, dtype=torch.float64))).expand(B, d).contiguous()
    for shrink in (None, coupling_factor(0.5, D, N)):
        c = span.coordinates(X, regs, shrink)
        got = span.log_prob(c, span.m_step(c, resp, mask, lambda C, nk: C), d)
        _, means, cov = estimate_gaussian_parameters(X, resp, mask, regs, shrink=shrink)
        want = estimate_log_gaussian_prob(X, means, covariance_cholesky(cov))
        assert rel(got, want) < 1e-10


def test_per_demo_sums_equal_one_data_sums_call_per_demo():
    """The one-pass per-demo moment sums of cross-validation (ragged demos)."""
    import torchpromp as tp

    rng = np.random.default_rng(3)
    trajs = [torch.tensor(rng.normal(size=(int(T), 3)).cumsum(0)) for T in (20, 35, 27, 50)]
    demos = tp.Demonstrations(trajs, observed=[0])
    model = tp.InteractionProMP(n_components=1, n_basis=6)
    model.dof_names, model.observed = list(demos.dof_names), list(demos.observed)
    W = model.project(demos)
    shift = model.data_shift(demos, W)
    want = torch.stack([model.data_sums(demos[i], W[i:i + 1], shift) for i in range(4)])
    got = model.data_sums_per_demo(demos, W, shift)
    assert got.shape == want.shape
    assert rel(got, want) < 1e-12


def test_chunked_symmetrize_is_the_plain_formula_bit_for_bit():
    from torchpromp.core.linalg import symmetrize

    g = torch.Generator().manual_seed(0)
    for shape in ((40, 3, 100, 100), (600, 3, 16, 16), (4, 7, 7)):
        a = torch.randn(*shape, generator=g, dtype=torch.float64)
        got = symmetrize(a)
        assert got.shape == a.shape and torch.equal(got, 0.5 * (a + a.transpose(-1, -2)))
        assert torch.equal(got, got.transpose(-1, -2))


def test_in_place_symmetrize_is_the_plain_formula_bit_for_bit():
    """``symmetrize_`` overwrites its input with exactly what ``symmetrize`` returns, for
    chunked, small, 2-D and non-contiguous inputs."""
    from torchpromp.core.linalg import symmetrize, symmetrize_

    g = torch.Generator().manual_seed(1)
    for shape in ((40, 3, 100, 100), (600, 3, 16, 16), (4, 7, 7), (9, 9)):
        a = torch.randn(*shape, generator=g, dtype=torch.float64)
        want = 0.5 * (a + a.transpose(-1, -2))
        got = symmetrize_(a)
        assert got is a and torch.equal(a, want) and torch.equal(a, symmetrize(want))
    base = torch.randn(5, 12, 12, generator=g, dtype=torch.float64)
    view = base[::2]                                              # not contiguous
    want = 0.5 * (view + view.transpose(-1, -2))
    symmetrize_(view)
    assert torch.equal(view, want)


def test_span_gram_factor_falls_back_to_qr_where_it_cannot_factor(monkeypatch):
    """Where the Gram matrix of the whitened basis cannot be factored, the M-step takes a
    QR of the basis instead and gives the same densities."""
    torch.manual_seed(2)
    B, M, D, N, K = 2, 12, 4, 10, 3
    d = D * N
    X = torch.randn(B, M, d, dtype=torch.float64)
    resp = torch.softmax(torch.randn(B, M, K, dtype=torch.float64), -1)
    mask = torch.ones(B, M, dtype=torch.float64)
    reg = torch.full((B, d), 0.1, dtype=torch.float64)
    shrink = coupling_factor(0.5, D, N)
    c = span.coordinates(X, reg, shrink)
    want = span.log_prob(c, span.m_step(c, resp, mask, lambda C, nk: C), d)
    real = torch.linalg.cholesky_ex

    def failing(a, upper=False, **kw):
        L, info = real(a, upper=upper, **kw)
        return L, info + 1 if upper else info          # only the Gram factor is upper

    qr_calls = []
    real_qr = torch.linalg.qr

    def counted_qr(*a, **kw):
        qr_calls.append(1)
        return real_qr(*a, **kw)

    monkeypatch.setattr(torch.linalg, "cholesky_ex", failing)
    monkeypatch.setattr(torch.linalg, "qr", counted_qr)
    got = span.log_prob(c, span.m_step(c, resp, mask, lambda C, nk: C), d)
    assert qr_calls and rel(got, want) < 1e-12


def test_coordinates_of_one_stride_zero_problem():
    """A single problem given as a stride-0 expansion (the screened starts of one fit)."""
    X = overlapping(6, 20, 2, 1.0, 3)[None]
    reg = torch.full((1, 20), 0.3, dtype=X.dtype)
    one = span.coordinates(X, reg)
    many = span.coordinates(X.expand(4, -1, -1), reg.expand(4, -1))
    assert many.Y.shape[0] == 4 and many.Y.stride(0) == 0
    torch.testing.assert_close(many.Y[3], one.Y[0], rtol=0, atol=0)
    lone = span.coordinates(X[0].expand(1, -1, -1), reg[0].expand(1, -1))  # no recursion
    torch.testing.assert_close(lone.Y, one.Y, rtol=0, atol=0)
