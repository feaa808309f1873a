"""Conditioning (eq. 5, 9), recognition (eq. 16-18) and trajectories (eq. 10, 19) against
a dense numpy joint-Gaussian reference written here, and against movement_primitives.

The reference builds the dense observation matrix H (block diagonal per DoF, position rows
``psi(z)``, velocity rows ``psi'(z) / duration``), the joint Gaussian of ``[H w + eps; w]``
and conditions it with ``np.linalg.solve``; missing (NaN) entries are dropped rows.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

import torchpromp as tp

N_BASIS = 7
NAMES = ["hx", "hy", "rq1", "rq2", "rq3"]
OBSERVED = [0, 1]


# --------------------------------------------------------------------------- reference
def np_basis(z, N=N_BASIS):
    z = np.atleast_1d(np.asarray(z, dtype=np.float64))
    c = np.linspace(0, 1, N)
    h = -1.0 / (8.0 * N ** 2 * np.log(0.7))
    g = np.exp(-(z[:, None] - c) ** 2 / (2 * h))
    return g / g.sum(1, keepdims=True)


def np_basis_derivative(z, N=N_BASIS):
    z = np.atleast_1d(np.asarray(z, dtype=np.float64))
    c = np.linspace(0, 1, N)
    h = -1.0 / (8.0 * N ** 2 * np.log(0.7))
    g = np.exp(-(z[:, None] - c) ** 2 / (2 * h))
    dg = -(z[:, None] - c) / h * g
    s, ds = g.sum(1, keepdims=True), dg.sum(1, keepdims=True)
    return (dg * s - g * ds) / s ** 2


def dense_H(phase, dofs, D, N=N_BASIS, rows=None):
    """Time-major rows ``(n*P, D*N)``: entry (t, p) has ``rows[t]`` on DoF ``dofs[p]``."""
    rows = np_basis(phase, N) if rows is None else rows
    n, P = rows.shape[0], len(dofs)
    H = np.zeros((n * P, D * N))
    for t in range(n):
        for p, d in enumerate(dofs):
            H[t * P + p, d * N:(d + 1) * N] = rows[t]
    return H


def gaussian_condition(mean, cov, obs, y):
    """Condition ``N(mean, cov)`` on its entries ``obs`` equal to ``y``; rest returned."""
    rest = np.setdiff1d(np.arange(mean.shape[0]), obs)
    Soo = cov[np.ix_(obs, obs)]
    Sro = cov[np.ix_(rest, obs)]
    m = mean[rest] + Sro @ np.linalg.solve(Soo, y - mean[obs])
    C = cov[np.ix_(rest, rest)] - Sro @ np.linalg.solve(Soo, Sro.T)
    return m, 0.5 * (C + C.T)


def dense_reference(mu, S, H, R, y):
    """Posterior mean/cov of w and log p(y) from the joint of ``[H w + eps; w]``.

    NaN entries of y are dropped (rows of H, rows/cols of R).
    """
    keep = ~np.isnan(y)
    H, R, y = H[keep], R[np.ix_(keep, keep)], y[keep]
    m = H.shape[0]
    joint_mean = np.concatenate([H @ mu, mu])
    joint_cov = np.block([[H @ S @ H.T + R, H @ S], [S @ H.T, S]])
    pm, pc = gaussian_condition(joint_mean, joint_cov, np.arange(m), y)
    ll = multivariate_normal.logpdf(y, H @ mu, H @ S @ H.T + R)
    return pm, pc, ll


def reference_all(model, H, R, y):
    """Reference over all components: means (K, d), covs (K, d, d), ll (K,), probs (K,)."""
    mus = model.means_.numpy()
    Ss = model.covariances_.numpy()
    out = [dense_reference(mus[k], Ss[k], H, R, y) for k in range(mus.shape[0])]
    means = np.stack([o[0] for o in out])
    covs = np.stack([o[1] for o in out])
    ll = np.array([o[2] for o in out])
    a = np.log(model.weights_.numpy()) + ll
    probs = np.exp(a - logsumexp(a))
    return means, covs, ll, probs


def rel_err(a, b):
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    assert a.shape == b.shape, (a.shape, b.shape)
    return np.abs(a - b).max() / max(np.abs(b).max(), 1.0)


def check_posterior(post, ref, tol=1e-9, batch=()):
    means, covs, ll, probs = ref
    pm = post.means[batch].numpy()
    assert rel_err(pm, means) < tol, rel_err(pm, means)
    pc = post.covariances[batch].numpy()
    # covariance entries relative to the prior scale
    assert np.abs(pc - covs).max() / np.abs(covs).max() < tol
    lp = post.log_likelihood[batch].numpy()
    assert rel_err(lp, ll) < tol, (lp, ll)
    assert np.abs(post.probs[batch].numpy() - probs).max() < tol
    assert int(post.component[batch]) == int(np.argmax(probs))


# --------------------------------------------------------------------------- data
def make_demos(seed=0, n_per_task=12, n_tasks=2):
    rng = np.random.default_rng(seed)
    trajs, times = [], []
    for task in range(n_tasks):
        for _ in range(n_per_task):
            T = int(rng.integers(40, 81))
            dur = rng.uniform(1.5, 2.5)
            t = np.linspace(0, dur, T)
            z = t / dur
            a = 1.0 + 0.6 * task + 0.15 * rng.normal()
            b = 0.2 * rng.normal()
            hx = a * np.sin(np.pi * z) + b * z
            hy = 0.5 * a * z ** 2 - 0.3 * task + 0.1 * rng.normal() * z
            r1 = 2.0 * hx + 0.1 * rng.normal() * np.cos(3 * z)
            r2 = np.cos(2 * z) * a - task + 0.05 * rng.normal()
            r3 = hy - hx + 0.3 * b
            y = np.stack([hx, hy, r1, r2, r3], 1) + 0.002 * rng.normal(size=(T, 5))
            trajs.append(y)
            times.append(t)
    return tp.Demonstrations(trajs, times=times, dof_names=NAMES, observed=OBSERVED)


@pytest.fixture(scope="module")
def model():
    m = tp.InteractionProMP(n_components=2, n_basis=N_BASIS, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m.fit(make_demos())
    return m


@pytest.fixture(scope="module")
def single():
    m = tp.InteractionProMP(n_components=1, n_basis=N_BASIS)
    return m.fit(make_demos(seed=1, n_tasks=1, n_per_task=15))


def noise_blocks(model, dofs, n, noise=None, velocity=False):
    """Dense (n*P, n*P) noise for the forms the API accepts."""
    P = len(dofs)
    if noise is None:
        base = model.velocity_noise_ if velocity else model.obs_noise_
        per_step = np.diag(base.numpy()[dofs])
    else:
        noise = np.asarray(noise, dtype=np.float64)
        if noise.ndim == 0:
            per_step = noise * np.eye(P)
        elif noise.ndim == 1:
            per_step = np.diag(noise)
        elif noise.shape == (P, P):
            per_step = noise
        else:
            return noise
    return np.kron(np.eye(n), per_step)


def random_spd(n, rng, scale):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.5 * np.eye(n))


# --------------------------------------------------------------------------- tests
def test_model_is_nontrivial(model):
    # two components with different weights and means; noise is relative (scaling="dof")
    assert model.means_.shape == (2, len(NAMES) * N_BASIS)
    assert (model.means_[0] - model.means_[1]).abs().max() > 0.3
    assert model.obs_noise_.shape == (len(NAMES),)
    assert not torch.allclose(model.obs_noise_, model.obs_noise_[0].expand(len(NAMES)))


@pytest.mark.parametrize("dofs", [None, [0, 1], ["hx", "hy"], [1], ["rq2", "hx"], [4, 0, 2]])
def test_condition_dense_dof_subsets(model, dofs):
    phase = np.array([0.05, 0.3, 0.62, 0.9])
    idx = OBSERVED if dofs is None else [NAMES.index(d) if isinstance(d, str) else d
                                         for d in dofs]
    rng = np.random.default_rng(1)
    values = rng.normal(size=(len(phase), len(idx))) * 0.5 + 1.0
    post = model.condition(torch.tensor(phase), torch.tensor(values), dofs=dofs)
    H = dense_H(phase, idx, len(NAMES))
    R = noise_blocks(model, idx, len(phase))
    check_posterior(post, reference_all(model, H, R, values.reshape(-1)))


def test_condition_names_equal_indices(model):
    phase = torch.tensor([0.2, 0.7], dtype=torch.float64)
    values = torch.tensor([[0.9, 0.1], [1.1, 0.4]], dtype=torch.float64)
    a = model.condition(phase, values, dofs=["hy", "rq3"])
    b = model.condition(phase, values, dofs=[1, 4])
    torch.testing.assert_close(a.means, b.means, rtol=0, atol=0)
    torch.testing.assert_close(a.log_likelihood, b.log_likelihood, rtol=0, atol=0)


def test_condition_sparse_asynchronous_with_nan(model):
    # DoF hx seen at 0.1 and 0.55, hy at 0.33 and 0.55 and 0.8: asynchronous, NaN = missing
    phase = np.array([0.1, 0.33, 0.55, 0.8])
    values = np.array([[0.4, np.nan], [np.nan, 0.1], [1.2, 0.3], [np.nan, 0.5]])
    post = model.condition(torch.tensor(phase), torch.tensor(values))
    H = dense_H(phase, OBSERVED, len(NAMES))
    R = noise_blocks(model, OBSERVED, len(phase))
    ref = reference_all(model, H, R, values.reshape(-1))
    check_posterior(post, ref)
    # NaN entries are really ignored: any finite junk instead gives a different answer
    junk = values.copy()
    junk[np.isnan(junk)] = 50.0
    post2 = model.condition(torch.tensor(phase), torch.tensor(junk))
    assert rel_err(post2.means.numpy(), ref[0]) > 1e-3


@pytest.mark.parametrize("kind", ["scalar", "per_dof", "step", "sequence"])
def test_condition_noise_forms(model, kind):
    rng = np.random.default_rng(5)
    phase = np.array([0.15, 0.4, 0.85])
    dofs = [0, 1, 3]
    n, P = len(phase), len(dofs)
    noise = {"scalar": 0.02,
             "per_dof": np.array([0.01, 0.003, 0.05]),
             "step": random_spd(P, rng, 0.01),
             "sequence": random_spd(n * P, rng, 0.02)}[kind]
    values = rng.normal(size=(n, P))
    values[1, 2] = np.nan  # missing entry + non-diagonal noise: the reference drops it
    post = model.condition(torch.tensor(phase), torch.tensor(values), dofs=dofs,
                           noise=noise if kind == "scalar" else torch.tensor(noise))
    H = dense_H(phase, dofs, len(NAMES))
    R = noise_blocks(model, dofs, n, noise)
    check_posterior(post, reference_all(model, H, R, values.reshape(-1)))
    # the noise is used: the default noise gives another result
    default = model.condition(torch.tensor(phase), torch.tensor(values), dofs=dofs)
    assert (default.log_likelihood - post.log_likelihood).abs().max() > 1e-3


@pytest.mark.parametrize("with_values", [True, False])
def test_condition_velocities(model, with_values):
    phase = np.array([0.25, 0.5, 0.75])
    rng = np.random.default_rng(2)
    dofs = [0, 1]
    vel = rng.normal(size=(3, 2))
    pos = rng.normal(size=(3, 2)) if with_values else None
    vnoise = np.array([0.05, 0.02])
    post = model.condition(torch.tensor(phase),
                           None if pos is None else torch.tensor(pos), dofs=dofs,
                           velocities=torch.tensor(vel), velocity_noise=torch.tensor(vnoise))
    dur = float(model.duration_)
    Hv = dense_H(phase, dofs, len(NAMES), rows=np_basis_derivative(phase) / dur)
    Rv = np.kron(np.eye(3), np.diag(vnoise))
    if with_values:
        Hp = dense_H(phase, dofs, len(NAMES))
        Rp = noise_blocks(model, dofs, 3)
        H = np.vstack([Hp, Hv])
        R = np.block([[Rp, np.zeros((6, 6))], [np.zeros((6, 6)), Rv]])
        y = np.concatenate([pos.reshape(-1), vel.reshape(-1)])
    else:
        H, R, y = Hv, Rv, vel.reshape(-1)
    check_posterior(post, reference_all(model, H, R, y))


def test_condition_velocities_default_noise_and_duration(model):
    phase = np.array([0.3, 0.6])
    vel = np.array([[0.5, -0.2], [0.1, 0.3]])
    post = model.condition(torch.tensor(phase), None, velocities=torch.tensor(vel),
                           duration=3.0)
    H = dense_H(phase, OBSERVED, len(NAMES), rows=np_basis_derivative(phase) / 3.0)
    R = noise_blocks(model, OBSERVED, 2, velocity=True)
    check_posterior(post, reference_all(model, H, R, vel.reshape(-1)))


def test_condition_batched_queries_vs_dense(model):
    rng = np.random.default_rng(9)
    phase = rng.uniform(0, 1, size=(3, 4))
    values = rng.normal(size=(3, 4, 2))
    values[1, 2, 0] = np.nan
    post = model.condition(torch.tensor(phase), torch.tensor(values))
    assert post.means.shape == (3, 2, len(NAMES) * N_BASIS)
    for b in range(3):
        H = dense_H(phase[b], OBSERVED, len(NAMES))
        R = noise_blocks(model, OBSERVED, 4)
        check_posterior(post, reference_all(model, H, R, values[b].reshape(-1)), batch=b)


# --------------------------------------------------------------------------- movement_primitives
@pytest.mark.parametrize("z", [0.0, 0.37, 1.0])
def test_condition_matches_movement_primitives(single, z):
    from movement_primitives.promp import ProMP

    D, N = len(NAMES), N_BASIS
    mean = single.means_[0].numpy()
    cov = single.covariances_[0].numpy()
    rng = np.random.default_rng(3)
    y = rng.normal(size=D)
    y_cov = random_spd(D, rng, 1e-2)
    promp = ProMP(n_dims=D, n_weights_per_dim=N)
    promp.from_weight_distribution(mean.copy(), cov.copy())
    cond = promp.condition_position(y.copy(), y_cov=y_cov.copy(), t=z, t_max=1.0)
    post = single.condition(torch.tensor([z], dtype=torch.float64), torch.tensor(y[None]),
                            dofs=list(range(D)), noise=torch.tensor(y_cov))
    pm = post.means[0].numpy()
    pc = post.covariances[0].numpy()
    assert rel_err(pm, cond.weight_mean) < 1e-9
    assert np.abs(pc - cond.weight_cov).max() / np.abs(cov).max() < 1e-9
    # its mean trajectory at the conditioning phase agrees with ours too
    ours = post.trajectory(torch.tensor([z], dtype=torch.float64)).mean[0].numpy()
    theirs = cond.mean_trajectory(np.array([0.0, 1.0]))
    theirs_z = np_basis([z]) @ cond.weight_mean.reshape(D, N).T
    assert rel_err(ours, theirs_z[0]) < 1e-9
    assert theirs.shape == (2, D)
    # inputs not mutated by us
    assert np.array_equal(mean, single.means_[0].numpy())


# --------------------------------------------------------------------------- recognition
def test_log_likelihood_is_joint_not_product_of_marginals(model):
    phase = np.linspace(0.1, 0.9, 6)
    rng = np.random.default_rng(4)
    values = 0.8 + 0.3 * rng.normal(size=(6, 2))
    post = model.condition(torch.tensor(phase), torch.tensor(values))
    H = dense_H(phase, OBSERVED, len(NAMES))
    R = noise_blocks(model, OBSERVED, 6)
    y = values.reshape(-1)
    joint = np.array([multivariate_normal.logpdf(y, H @ model.means_[k].numpy(),
                                                 H @ model.covariances_[k].numpy() @ H.T + R)
                      for k in range(2)])
    ll = post.log_likelihood.numpy()
    assert rel_err(ll, joint) < 1e-9
    # a product of per-time-step marginals is a different number (the steps correlate)
    marg = np.zeros(2)
    for k in range(2):
        mu, S = model.means_[k].numpy(), model.covariances_[k].numpy()
        for t in range(6):
            Ht = H[2 * t:2 * t + 2]
            marg[k] += multivariate_normal.logpdf(y[2 * t:2 * t + 2], Ht @ mu,
                                                  Ht @ S @ Ht.T + R[2 * t:2 * t + 2,
                                                                    2 * t:2 * t + 2])
    assert np.abs(marg - ll).min() > 1.0, (marg, ll)
    # probs = softmax(log w + ll)
    a = np.log(model.weights_.numpy()) + ll
    np.testing.assert_allclose(post.probs.numpy(), np.exp(a - logsumexp(a)), rtol=1e-12,
                               atol=1e-15)
    torch.testing.assert_close(model.recognize(torch.tensor(phase), torch.tensor(values)),
                               post.probs, rtol=0, atol=0)


def test_recognition_log_likelihood_own_formula(model):
    """log N by hand (Cholesky-free: slogdet + solve) for a single observation."""
    phase = np.array([0.5])
    values = np.array([[1.0, 0.2]])
    post = model.condition(torch.tensor(phase), torch.tensor(values))
    H = dense_H(phase, OBSERVED, len(NAMES))
    R = noise_blocks(model, OBSERVED, 1)
    for k in range(2):
        mu, S = model.means_[k].numpy(), model.covariances_[k].numpy()
        C = H @ S @ H.T + R
        r = values[0] - H @ mu
        ll = -0.5 * (r @ np.linalg.solve(C, r) + np.linalg.slogdet(C)[1]
                     + 2 * math.log(2 * math.pi))
        assert abs(float(post.log_likelihood[k]) - ll) < 1e-9 * max(1.0, abs(ll))


# --------------------------------------------------------------------------- trajectories
def dense_trajectory(mu, S, phase_out, dofs, D, derivative_rows=None):
    rows = np_basis(phase_out) if derivative_rows is None else derivative_rows
    Ho = dense_H(phase_out, dofs, D, rows=rows)
    m = (Ho @ mu).reshape(len(phase_out), len(dofs))
    v = np.einsum("ij,jk,ik->i", Ho, S, Ho).reshape(len(phase_out), len(dofs))
    return m, v


def test_prior_trajectory_vs_dense(model):
    z = np.linspace(0, 1, 11)
    dist = model.trajectory(torch.tensor(z), predictive=False)       # eq. (10) only
    assert dist.mean.shape == (2, 11, len(NAMES))
    assert dist.dof_names == NAMES
    for k in range(2):
        m, v = dense_trajectory(model.means_[k].numpy(), model.covariances_[k].numpy(), z,
                                list(range(5)), 5)
        assert rel_err(dist.mean[k].numpy(), m) < 1e-10
        assert rel_err(dist.std[k].numpy(), np.sqrt(v)) < 1e-10
    # a subset of DoFs by name, and velocities
    sub = model.trajectory(torch.tensor(z), dofs=["rq3", "hy"], derivative=True)
    dur = float(model.duration_)
    m, v = dense_trajectory(model.means_[1].numpy(), model.covariances_[1].numpy(), z, [4, 1],
                            5, derivative_rows=np_basis_derivative(z) / dur)
    assert rel_err(sub.mean[1].numpy(), m) < 1e-10
    assert rel_err(sub.std[1].numpy(), np.sqrt(v)) < 1e-10


def test_posterior_trajectory_map_and_mixture_vs_dense(model):
    phase = np.array([0.1, 0.2, 0.3])
    # a point between the components so that both probabilities matter
    prior = model.trajectory(torch.tensor(phase), dofs=OBSERVED).mean.numpy()
    values = 0.5 * (prior[0] + prior[1])
    post = model.condition(torch.tensor(phase), torch.tensor(values))
    H = dense_H(phase, OBSERVED, 5)
    R = noise_blocks(model, OBSERVED, 3)
    means, covs, _, probs = reference_all(model, H, R, values.reshape(-1))
    z = np.linspace(0, 1, 9)
    per = [dense_trajectory(means[k], covs[k], z, list(range(5)), 5) for k in range(2)]
    # the fit's correction of conditioned variances, min(prior, c * posterior)
    c = model.variance_scale_
    for k in range(2):
        pv = dense_trajectory(model.means_[k].numpy(), model.covariances_[k].numpy(), z,
                              list(range(5)), 5)[1]
        per[k] = (per[k][0], np.minimum(pv, c * per[k][1]))
    C = int(np.argmax(probs))
    dmap = post.trajectory(torch.tensor(z), mode="map", predictive=False)     # eq. (19)
    assert rel_err(dmap.mean.numpy(), per[C][0]) < 1e-9
    assert rel_err(dmap.std.numpy(), np.sqrt(np.clip(per[C][1], 0, None))) < 1e-7
    mm = sum(probs[k] * per[k][0] for k in range(2))
    mv = sum(probs[k] * (per[k][1] + per[k][0] ** 2) for k in range(2)) - mm ** 2
    dmix = post.trajectory(torch.tensor(z), mode="mixture", predictive=False)
    assert rel_err(dmix.mean.numpy(), mm) < 1e-9
    assert rel_err(dmix.var.numpy(), mv) < 1e-8
    assert probs.min() > 1e-2  # both components matter, so the two modes differ
    # the default (predictive) adds the demos' residual variance to every marginal
    pred = post.trajectory(torch.tensor(z), mode="map")
    assert rel_err(pred.var.numpy(), dmap.var.numpy() + model.residual_var_.numpy()) < 1e-9
    assert rel_err(dmix.mean.numpy(), dmap.mean.numpy()) > 1e-4
    # predict == mean of the inferred DoFs of the map trajectory
    pred = model.predict(torch.tensor(phase), torch.tensor(values), torch.tensor(z))
    assert rel_err(pred.numpy(), per[C][0][:, [2, 3, 4]]) < 1e-9
    with pytest.raises(ValueError, match="mode"):
        post.trajectory(torch.tensor(z), mode="bogus")


@pytest.mark.parametrize("missing", [False, True])
def test_factor_mean_equals_posterior_mean(missing):
    """The factor form of eq. (5), ``mu + V^T z``, equals the gain form
    ``mu + Sigma H^T S^{-1} r`` on per-query covariances, with and without missing
    entries."""
    from torchpromp.core.conditioning import condition_gaussians
    from torchpromp.core.posterior_update import factor_mean, posterior_mean, update_factor

    g = torch.Generator().manual_seed(3)
    Bq, K, D, N, n = 4, 2, 3, 5, 3
    d = D * N
    A = torch.randn(Bq, K, d, d + 2, generator=g, dtype=torch.float64)
    cov = A @ A.transpose(-1, -2) / d + 0.1 * torch.eye(d, dtype=torch.float64)
    mean = torch.randn(Bq, K, d, generator=g, dtype=torch.float64)
    phi = torch.rand(Bq, n * D, N, generator=g, dtype=torch.float64)
    phi = phi / phi.sum(-1, keepdim=True)
    dof_idx = torch.arange(D).repeat(n)
    y = torch.randn(Bq, n * D, generator=g, dtype=torch.float64)
    mask = torch.ones(Bq, n * D, dtype=torch.bool)
    if missing:
        mask[0, 1] = mask[2, 4] = False
        y = torch.where(mask, y, torch.nan)
    noise = 0.05 * torch.eye(n * D, dtype=torch.float64)
    cond = condition_gaussians(mean, cov, phi, dof_idx, torch.nan_to_num(y), mask, noise,
                               D, N)
    rows = torch.arange(D)
    ref = posterior_mean(mean, cov, cond, rows, D, N)
    got = factor_mean(mean, update_factor(cov, cond, None, D, N), cond)
    torch.testing.assert_close(got, ref, rtol=1e-10, atol=1e-10)


def test_downdate_in_place_equals_the_dense_update(monkeypatch):
    """``downdate_`` is ``sym(Sigma - V^T V)`` (eq. 5; a dense numpy reference, 1e-12),
    exactly symmetric, in place, over chunks of any size (here 1, 3 and all of the 7
    matrices), and refuses a batch that does not match its factors."""
    import torchpromp.core.posterior_update as pu

    g = torch.Generator().manual_seed(5)
    B, n, m = 7, 9, 2
    A = torch.randn(B, n, n + 1, generator=g, dtype=torch.float64)
    cov = A @ A.transpose(-1, -2)
    V = 0.3 * torch.randn(B, m, n, generator=g, dtype=torch.float64)
    diff = cov - V.transpose(-1, -2) @ V
    ref = np.asarray(0.5 * (diff + diff.transpose(-1, -2)))
    for chunk in (n * n * 8, 3 * n * n * 8, 2 ** 21):
        monkeypatch.setattr(pu, "DOWNDATE_CHUNK_BYTES", chunk)
        c = cov.clone()
        out = pu.downdate_(c, V)
        assert out is c
        np.testing.assert_allclose(c.numpy(), ref, rtol=0, atol=1e-12)
        assert torch.equal(c, c.transpose(-1, -2))
    with pytest.raises(ValueError, match="batch shape"):
        pu.downdate_(cov[:3].clone(), V)
    # without the symmetrization: Sigma - V^T V itself, symmetric to rounding at most
    c = cov.clone()
    assert pu.downdate_(c, V, symmetrize=False) is c
    np.testing.assert_allclose(c.numpy(), np.asarray(diff), rtol=0, atol=1e-12)
    assert float((c - c.transpose(-1, -2)).abs().max()) <= 1e-13 * float(c.abs().max())


def test_candidate_states_symmetrize_every_few_updates():
    """The streaming states skip the symmetrization between every
    ``SYMMETRIZE_EVERY``-th update (about half the cost of an update): a covariance made
    slightly asymmetric stays so until that update, and is exactly symmetric after it;
    the values agree with always symmetrizing up to the asymmetry put in."""
    from torchpromp.core.basis import RBFBasis
    from torchpromp.core.observations import build_observations
    from torchpromp.model.candidate_states import SYMMETRIZE_EVERY, CandidateStates

    g = torch.Generator().manual_seed(3)
    P, N, K, C = 2, 4, 2, 3
    A = torch.randn(K, P * N, P * N + 2, generator=g, dtype=torch.float64)
    cov = A @ A.transpose(-1, -2) / (P * N)
    cov[:, 0, 1] += 1e-9                                  # asymmetric by a little
    mean = torch.randn(K, P * N, generator=g, dtype=torch.float64)
    basis = RBFBasis(N).double()
    t0 = torch.full((C * K,), -1.0, dtype=torch.float64)          # every pair has started
    states, ref = CandidateStates(mean, cov.clone()), CandidateStates(mean, cov.clone())
    for j in range(SYMMETRIZE_EVERY):
        y = torch.randn(1, P, generator=g, dtype=torch.float64)

        def observe(phases, y=y):
            return build_observations(basis, phases, list(range(P)), ["a", "b"], y,
                                      default_noise=torch.full((P,), 0.01,
                                                               dtype=torch.float64))
        z = torch.linspace(0.1, 0.3, C, dtype=torch.float64) * (j + 1) / SYMMETRIZE_EVERY
        tt = torch.tensor([0.1 * j], dtype=torch.float64)
        states.step(tt, z, t0, 1.0, observe, P, N)[1]()
        ref.step(tt, z, t0, 1.0, observe, P, N)[1]()
        ref.cov.copy_(0.5 * (ref.cov + ref.cov.transpose(-1, -2)))
        asym = float((states.cov - states.cov.transpose(-1, -2)).abs().max())
        if j < SYMMETRIZE_EVERY - 1:
            assert asym > 1e-10, j                        # not yet symmetrized
        else:
            assert asym == 0.0
    torch.testing.assert_close(states.cov, ref.cov, rtol=0, atol=1e-8)
    torch.testing.assert_close(states.ll, ref.ll, rtol=1e-8, atol=1e-8)


def test_candidate_states_grow_in_a_buffer():
    """New pairs' covariances are appended into a buffer that doubles (the state is not
    copied at every start of candidates), equal to a concatenation, and an append that is
    not committed leaves the state as it was."""
    from torchpromp.model.candidate_states import CandidateStates

    g = torch.Generator().manual_seed(4)
    mean = torch.zeros(2, 3, dtype=torch.float64)
    states = CandidateStates(mean, torch.eye(3, dtype=torch.float64).expand(2, 3, 3).clone())
    rows = [torch.randn(q, 1, 3, 3, generator=g, dtype=torch.float64) for q in (2, 1, 3, 4)]
    allocations = 0
    for r in rows:
        before = states.cov.clone()
        view, buf = states.appended(r, limit=10)
        allocations += buf is not states.buffer
        torch.testing.assert_close(view, torch.cat([before, r]), rtol=0, atol=0)
        assert torch.equal(states.cov, before)                  # not committed: unchanged
        states.cov, states.buffer = view, buf                   # what commit does
    assert allocations == 2 and states.buffer.shape[0] == 10   # 4 rows, then the limit
    assert states.cov.shape[0] == 10 and states.cov.is_contiguous()
