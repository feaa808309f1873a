"""Invariants over random well-posed problems (hypothesis).

Posteriors are PSD; recursive = batch conditioning; the order of independent queries and
of the observations within a query does not matter; refits are bit-identical; float32 is
close to float64; probabilities are finite and sum to 1, standard deviations are >= 0 and
nothing is NaN.
"""

from __future__ import annotations

import functools
import warnings

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import torchpromp as tp

pytestmark = pytest.mark.usefixtures("one_thread")

SETTINGS = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])


def make_demos(D, K, seed, M=8):
    """K clusters of M smooth D-DoF demos (ragged), DoF 0 observed."""
    rng = np.random.default_rng(seed)
    trajs = []
    for i in range(M):
        k = i % K
        T = int(rng.integers(25, 45))
        z = np.linspace(0, 1, T)
        y = np.stack([np.sin((d + 1 + 2 * k) * z + rng.normal(0, 0.1)) + k
                      + 0.01 * rng.normal(size=T) for d in range(D)], 1)
        trajs.append(y)
    return tp.Demonstrations(trajs, observed=[0])


@functools.cache
def fitted(D, N, K, seed, dtype=torch.float64):
    model = tp.InteractionProMP(n_components=K, n_basis=N, reg_covar=1e-2, obs_noise=1e-2,
                                n_init=1, max_iter=30, random_state=seed, dtype=dtype)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return model.fit(make_demos(D, K, seed))


problems = st.tuples(st.integers(1, 3), st.integers(3, 7), st.integers(1, 3), st.integers(0, 3))


def observations(model, seed, n, B=None):
    g = torch.Generator().manual_seed(seed)
    shape = (n,) if B is None else (B, n)
    z = torch.rand(*shape, generator=g, dtype=torch.float64).sort(-1).values
    v = torch.randn(*shape, 1, generator=g, dtype=torch.float64) * 0.5 + 0.5
    return z, v


@SETTINGS
@given(problems, st.integers(1, 6), st.integers(0, 1000))
def test_posterior_is_psd_and_everything_finite(problem, n, seed):
    model = fitted(*problem)
    z, v = observations(model, seed, n, B=3)
    post = model.condition(z, v)
    assert bool(torch.isfinite(post.probs).all())
    assert torch.allclose(post.probs.sum(-1), torch.ones(3, dtype=torch.float64), atol=1e-12)
    eig = torch.linalg.eigvalsh(post.covariances)
    assert float(eig.min()) >= -1e-9 * float(eig.abs().max())
    out = torch.linspace(0, 1, 9, dtype=torch.float64)
    for mode in ("map", "mixture"):
        d = post.trajectory(out, mode=mode)
        assert bool(torch.isfinite(d.mean).all()) and bool(torch.isfinite(d.std).all())
        assert bool((d.std >= 0).all())
    # conditioning never does worse than the prior: variances shrink
    prior = model.trajectory(out).var
    var = post.trajectory(out, mode="map", predictive=False).var
    k = post.component
    for b in range(3):
        assert bool((var[b] <= prior[int(k[b])] * (1 + 1e-9) + 1e-12).all())


@SETTINGS
@given(problems, st.integers(2, 8), st.integers(0, 1000))
def test_recursive_equals_batch(problem, n, seed):
    model = fitted(*problem)
    z, v = observations(model, seed, n)
    h = n // 2
    batch = model.condition(z, v)
    rec = model.condition(z[:h], v[:h]).condition(z[h:], v[h:])
    ll = batch.log_likelihood
    assert float((rec.log_likelihood - ll).abs().max()) <= 1e-8 * max(1.0, float(ll.abs().max()))
    assert float((rec.probs - batch.probs).abs().max()) < 1e-8
    assert float((rec.means - batch.means).abs().max()) < 1e-7 * max(
        1.0, float(batch.means.abs().max()))


@SETTINGS
@given(problems, st.integers(1, 6), st.integers(0, 1000))
def test_order_invariance(problem, n, seed):
    model = fitted(*problem)
    z, v = observations(model, seed, n, B=5)
    post = model.condition(z, v)
    perm = torch.randperm(5, generator=torch.Generator().manual_seed(seed))
    permuted = model.condition(z[perm], v[perm])
    assert torch.allclose(permuted.probs, post.probs[perm], rtol=0, atol=1e-12)
    # the order of the observations within a query does not change the joint density
    inner = torch.randperm(n, generator=torch.Generator().manual_seed(seed + 1))
    shuffled = model.condition(z[:, inner], v[:, inner])
    ll = post.log_likelihood
    assert float((shuffled.log_likelihood - ll).abs().max()) <= 1e-8 * max(
        1.0, float(ll.abs().max()))


@SETTINGS
@given(problems)
def test_refits_are_bit_identical(problem):
    D, N, K, seed = problem
    a = fitted(D, N, K, seed)
    b = tp.InteractionProMP(n_components=K, n_basis=N, reg_covar=1e-2, obs_noise=1e-2,
                            n_init=1, max_iter=30, random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        b.fit(make_demos(D, K, seed))
    for name in ("weights_", "means_", "covariances_", "obs_noise_"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name


@SETTINGS
@given(problems, st.integers(1, 5), st.integers(0, 1000))
def test_float32_close_to_float64(problem, n, seed):
    m64 = fitted(*problem)
    m32 = tp.InteractionProMP(n_components=problem[2], n_basis=problem[1])
    m32.load_state_dict(m64.state_dict())
    m32 = m32.to(torch.float32)
    z, v = observations(m64, seed, n)
    p64 = m64.condition(z, v).probs
    p32 = m32.condition(z.float(), v.float()).probs
    assert p32.dtype == torch.float32
    assert float((p32.double() - p64).abs().max()) < 1e-3
    out = torch.linspace(0, 1, 7)
    mu64 = m64.predict(z, v, out.double())
    mu32 = m32.predict(z.float(), v.float(), out)
    top = p64.topk(min(2, p64.numel())).values
    if p64.numel() == 1 or float(top[0] - top[-1]) > 1e-2:     # the same component wins
        assert float((mu32.double() - mu64).abs().max()) < 1e-3 * max(
            1.0, float(mu64.abs().max()))
