"""Property-based tests (hypothesis) of conditioning, recognition, EM and (de)serialization.

Shapes are random: D DoFs, N basis functions, K components, n observations.
"""

from __future__ import annotations

import copy
import functools
import warnings

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import torchpromp as tp
from torchpromp.core.em import fit_em

SETTINGS = settings(max_examples=20, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])
F64 = torch.float64


def make_demos(D, K, seed, per_task=5):
    """K families of smooth D-DoF demos, ragged lengths, times in seconds."""
    rng = np.random.default_rng(seed)
    templates = rng.normal(size=(K, D, 4)) * 2.0
    trajs, times = [], []
    for k in range(K):
        for _ in range(per_task):
            T = int(rng.integers(20, 41))
            dur = rng.uniform(0.8, 2.0)
            t = np.linspace(0.0, dur, T)
            z = t / dur
            feats = np.stack([np.ones_like(z), z, np.sin(np.pi * z), np.cos(2 * np.pi * z)], 1)
            coef = templates[k] + 0.2 * rng.normal(size=(D, 4))
            y = feats @ coef.T + 0.01 * rng.normal(size=(T, D))
            trajs.append(y)
            times.append(t)
    n_obs = max(1, D // 2)
    return tp.Demonstrations(trajs, times=times, observed=list(range(n_obs)))


@functools.cache
def fitted(D, N, K, seed):
    model = tp.InteractionProMP(n_components=K, n_basis=N, n_init=1, max_iter=50,
                                random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tp.ConvergenceWarning)
        model.fit(make_demos(D, K, seed))
    return model


shapes = st.tuples(st.integers(1, 4), st.integers(3, 8), st.integers(1, 3),
                   st.integers(0, 5))


def observations(model, rng, n, dofs):
    """n random phases and values around the prior mean of a random component."""
    z = np.sort(rng.uniform(0.0, 1.0, size=n))
    k = int(rng.integers(model.n_components))
    prior = model.trajectory(torch.tensor(z), dofs=dofs).mean[k].numpy()
    scale = model.obs_noise_[dofs].sqrt().numpy() * 30
    return torch.tensor(z), torch.tensor(prior + scale * rng.normal(size=prior.shape))


def scale_of(x):
    return max(float(x.abs().max()), 1e-300)


# --------------------------------------------------------------------------- conditioning
@SETTINGS
@given(shapes, st.floats(0.0, 1.0), st.integers(0, 2 ** 31 - 1))
def test_zero_noise_reproduces_observation(shape, z, seed):
    D, N, K, s = shape
    model = fitted(D, N, K, s)
    rng = np.random.default_rng(seed)
    dofs = list(range(D))
    zt = torch.tensor([z], dtype=F64)
    prior = model.trajectory(zt).mean.numpy()[:, 0]          # (K, D)
    spread = 3.0 * model.obs_noise_.sqrt().numpy()
    values = prior[rng.integers(K)] + spread * rng.normal(size=D)
    post = model.condition(zt, torch.tensor(values[None]), dofs=dofs, noise=1e-12)
    for mode in ("map", "mixture"):
        got = post.trajectory(zt, mode=mode).mean[0].numpy()
        tol = 1e-6 * max(1.0, np.abs(values).max())
        assert np.abs(got - values).max() < tol, (mode, got, values)
    # the posterior std at that phase collapses (relative to the prior std)
    std = post.trajectory(zt, predictive=False).std[0]
    prior_std = model.trajectory(zt, predictive=False).std[int(post.component)][0]
    assert bool((std <= 1e-3 * prior_std + 1e-9).all())


@SETTINGS
@given(shapes, st.integers(1, 5), st.integers(0, 2 ** 31 - 1))
def test_posterior_covariance_symmetric_psd_and_shrinks(shape, n, seed):
    D, N, K, s = shape
    model = fitted(D, N, K, s)
    rng = np.random.default_rng(seed)
    P = int(rng.integers(1, D + 1))
    dofs = sorted(rng.choice(D, P, replace=False).tolist())
    z, v = observations(model, rng, n, dofs)
    post = model.condition(z, v, dofs=dofs)
    C = post.covariances
    prior = model.covariances_
    assert C.shape == prior.shape
    scale = prior.diagonal(dim1=-2, dim2=-1).abs().max()
    assert torch.equal(C, C.transpose(-1, -2))
    eig = torch.linalg.eigvalsh(C)
    assert float(eig.min()) >= -1e-9 * float(scale)
    dpost = C.diagonal(dim1=-2, dim2=-1)
    dprior = prior.diagonal(dim1=-2, dim2=-1)
    assert bool((dpost <= dprior + 1e-12 * scale).all())
    # something was learned: on the observed DoFs the variance shrank
    idx = torch.cat([torch.arange(d * N, (d + 1) * N) for d in dofs])
    assert bool((dprior[:, idx] - dpost[:, idx]).sum(-1).gt(0).all())


@SETTINGS
@given(shapes, st.integers(2, 5), st.integers(0, 2 ** 31 - 1))
def test_recursive_equals_batch(shape, n, seed):
    D, N, K, s = shape
    model = fitted(D, N, K, s)
    rng = np.random.default_rng(seed)
    dofs = model.observed
    z, v = observations(model, rng, n, dofs)
    v[int(rng.integers(n)), 0] = float("nan") if n > 2 else v[0, 0]
    batch = model.condition(z, v)
    rec = model.condition(z[:1], v[:1])
    for t in range(1, n):
        rec = rec.condition(z[t:t + 1], v[t:t + 1])
    sm = scale_of(batch.means)
    assert float((rec.means - batch.means).abs().max()) <= 1e-10 * max(sm, 1.0)
    sc = scale_of(model.covariances_)
    assert float((rec.covariances - batch.covariances).abs().max()) <= 1e-10 * sc
    ll = batch.log_likelihood
    assert float((rec.log_likelihood - ll).abs().max()) <= 1e-10 * max(scale_of(ll), 1.0)
    assert float((rec.probs - batch.probs).abs().max()) <= 1e-10
    torch.testing.assert_close(rec.component, batch.component)


@SETTINGS
@given(shapes, st.integers(1, 4), st.integers(1, 4), st.booleans(),
       st.integers(0, 2 ** 31 - 1))
def test_batched_queries_equal_loop(shape, B, n, shared_phase, seed):
    D, N, K, s = shape
    model = fitted(D, N, K, s)
    rng = np.random.default_rng(seed)
    dofs = model.observed
    zs, vs = zip(*[observations(model, rng, n, dofs) for _ in range(B)])
    Z = zs[0] if shared_phase else torch.stack(zs)
    V = torch.stack(vs)
    V[0, 0, 0] = float("nan")
    post = model.condition(Z, V)
    assert post.batch_shape == (B,)
    out = torch.tensor(np.linspace(0, 1, 7))
    traj = post.trajectory(out, mode="mixture")
    for b in range(B):
        single = model.condition(Z if shared_phase else Z[b], V[b])
        torch.testing.assert_close(post.means[b], single.means, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(post.covariances[b], single.covariances, rtol=1e-12,
                                   atol=1e-12)
        torch.testing.assert_close(post.log_likelihood[b], single.log_likelihood, rtol=1e-12,
                                   atol=1e-12)
        torch.testing.assert_close(post.probs[b], single.probs, rtol=1e-12, atol=1e-12)
        st_ = single.trajectory(out, mode="mixture")
        torch.testing.assert_close(traj.mean[b], st_.mean, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(traj.std[b], st_.std, rtol=1e-10, atol=1e-12)
    # and the 2-D batch (B, 1) reshapes consistently
    post2 = model.condition(torch.stack(zs)[:, None], V[:, None])
    assert post2.batch_shape == (B, 1)
    torch.testing.assert_close(post2.log_likelihood[:, 0],
                               model.condition(torch.stack(zs), V).log_likelihood,
                               rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------- EM
@SETTINGS
@given(st.integers(2, 12), st.integers(1, 4), st.integers(0, 2 ** 31 - 1))
def test_em_lower_bound_never_decreases(d, K, seed):
    rng = np.random.default_rng(seed)
    M = 6 * K + 3 * d
    centers = rng.normal(size=(K, d)) * rng.uniform(0.3, 3.0)
    X = centers[rng.integers(K, size=M)] + rng.normal(size=(M, d))
    res = fit_em(torch.tensor(X), K, reg=1e-6, max_iter=60, tol=0.0,
                 generator=torch.Generator().manual_seed(seed % 1000))
    lb = res.lower_bounds[0]
    lb = lb[~torch.isnan(lb)]
    assert lb.numel() == 60
    steps = lb[1:] - lb[:-1]
    assert float(steps.min()) >= -1e-9 * float(lb.abs().max()), steps.min()


@SETTINGS
@given(st.integers(2, 10), st.integers(1, 3), st.integers(0, 2 ** 31 - 1))
def test_em_invariant_to_demo_order_given_init(d, K, seed):
    rng = np.random.default_rng(seed)
    M = 8 * K + d
    X = rng.normal(size=(K, d))[rng.integers(K, size=M)] * 2 + rng.normal(size=(M, d))
    init = (torch.full((K,), 1.0 / K, dtype=F64), torch.tensor(X[:K] + 0.1),
            torch.eye(d, dtype=F64).expand(K, d, d) * 2.0)
    perm = rng.permutation(M)
    a = fit_em(torch.tensor(X), K, reg=1e-4, init=init, max_iter=30, tol=0.0)
    b = fit_em(torch.tensor(X[perm]), K, reg=1e-4, init=init, max_iter=30, tol=0.0)
    for f in ("weights", "means", "covariances", "lower_bounds"):
        x, y = getattr(a, f), getattr(b, f)
        assert float((x - y).abs().max()) <= 1e-10 * max(scale_of(y), 1.0), f


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(1, 3), st.integers(4, 7), st.integers(0, 2 ** 31 - 1))
def test_model_fit_invariant_to_demo_order(D, N, seed):
    """k-means++ init: components compared after sorting (well-separated tasks)."""
    demos = make_demos(D, 2, seed % 97, per_task=6)
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(demos)).tolist()
    kw = {"n_components": 2, "n_basis": N, "random_state": 0, "max_iter": 200, "tol": 1e-10}
    a = tp.InteractionProMP(**kw).fit(demos)
    b = tp.InteractionProMP(**kw).fit(demos[perm])
    oa = torch.argsort(a.means_[:, 0])
    ob = torch.argsort(b.means_[:, 0])
    assert abs(a.lower_bound_ - b.lower_bound_) <= 1e-8 * abs(a.lower_bound_)
    torch.testing.assert_close(a.weights_[oa], b.weights_[ob], rtol=1e-7, atol=1e-9)
    torch.testing.assert_close(a.means_[oa], b.means_[ob], rtol=1e-7, atol=1e-9)
    sc = scale_of(a.covariances_)
    torch.testing.assert_close(a.covariances_[oa], b.covariances_[ob], rtol=1e-6,
                               atol=1e-8 * sc)


# --------------------------------------------------------------------------- dtype / files
@SETTINGS
@given(shapes, st.integers(1, 4), st.integers(0, 2 ** 31 - 1))
def test_float32_round_trip(shape, n, seed):
    D, N, K, s = shape
    model = fitted(D, N, K, s)
    rng = np.random.default_rng(seed)
    z, v = observations(model, rng, n, model.observed)
    ref = model.condition(z, v)
    out = torch.tensor(np.linspace(0, 1, 9))
    ref_traj = ref.trajectory(out, mode="mixture")
    m32 = copy.deepcopy(model).to(torch.float32)   # nn.Module.to works in place
    assert m32.dtype == torch.float32
    for b in ("weights_", "means_", "covariances_", "obs_noise_", "reg_"):
        assert getattr(m32, b).dtype == torch.float32
    p32 = m32.condition(z, v)
    assert p32.means.dtype == torch.float32 and p32.probs.dtype == torch.float32
    tr32 = p32.trajectory(out, mode="mixture")
    ys = scale_of(ref_traj.mean) + float(model.obs_noise_.sqrt().max()) * 10
    assert float((tr32.mean.double() - ref_traj.mean).abs().max()) <= 2e-3 * ys
    assert float((p32.probs.double() - ref.probs).abs().max()) <= 2e-2
    # back to float64: dtype restored, values are the float32-rounded ones
    m64 = m32.to(torch.float64)
    assert m64.dtype == torch.float64 and m64.means_.dtype == torch.float64
    p64 = m64.condition(z, v)
    assert p64.means.dtype == torch.float64
    torch.testing.assert_close(m64.means_, model.means_.float().double(), rtol=0, atol=0)
    assert float((p64.trajectory(out, mode="mixture").mean - ref_traj.mean).abs().max()) \
        <= 2e-3 * ys


@settings(max_examples=15, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(shapes, st.integers(1, 4), st.integers(0, 2 ** 31 - 1))
def test_save_load_round_trip(tmp_path, shape, n, seed):
    D, N, K, s = shape
    model = fitted(D, N, K, s)
    path = tmp_path / f"m_{D}_{N}_{K}_{s}_{seed}.pt"
    model.save(path)
    back = tp.InteractionProMP.load(path)
    for name, t in model.state_dict().items():
        assert torch.equal(back.state_dict()[name], t), name
        assert back.state_dict()[name].dtype == t.dtype
    assert back.dof_names == model.dof_names and back.observed == model.observed
    assert back.n_iter_ == model.n_iter_ and back.converged_ == model.converged_
    assert back.lower_bound_ == model.lower_bound_
    assert back.basis_module.width == model.basis_module.width
    rng = np.random.default_rng(seed)
    z, v = observations(model, rng, n, model.observed)
    a, b = model.condition(z, v), back.condition(z, v)
    assert torch.equal(a.means, b.means)
    assert torch.equal(a.log_likelihood, b.log_likelihood)
    assert torch.equal(a.probs, b.probs)
    out = torch.tensor(np.linspace(0, 1, 5))
    assert torch.equal(a.trajectory(out).mean, b.trajectory(out).mean)
    assert torch.equal(model.predict(z, v, out), back.predict(z, v, out))


def test_fitted_models_are_nontrivial():
    m = fitted(3, 5, 3, 0)
    assert m.means_.shape == (3, 15)
    assert float(m.weights_.min()) > 0.1
    assert len(m.observed) == 1 and m.inferred == [1, 2]
    with pytest.raises(ValueError):
        m.condition(torch.tensor([1.5], dtype=F64), torch.zeros(1, 1, dtype=F64))
