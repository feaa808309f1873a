"""Long position sequences compressed to their sufficient statistics equal the full
conditioning (``torchpromp.core.compression``), to 1e-10.

``model.condition`` on more than ``MIN_STEPS_PER_BASIS * N`` time steps with noise that is
independent across entries conditions on ``N`` pseudo-observations per DoF and adds the
constant of eq. (18); everything it returns must equal the uncompressed computation (the
module constant raised so that nothing is compressed) and a dense numpy reference.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.core import observations
from torchpromp.core.compression import MIN_STEPS_PER_BASIS, compress_positions

F64 = torch.float64
pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module", params=[1, 2], ids=["K1", "K2"])
def fitted(request, make_sine_demos):
    demos = make_sine_demos(5, D=4, observed=(0, 2), n_tasks=2, per_task=7, lengths=(60, 90))
    return tp.InteractionProMP(n_components=request.param, n_basis=8).fit(demos), demos


def _uncompressed(monkeypatch, fn):
    with monkeypatch.context() as m:
        m.setattr(observations, "MIN_STEPS_PER_BASIS", 10**9)
        return fn()


def _same(a, b, phase_out):
    def close(x, y):
        scale = max(1.0, float(y.abs().max()))
        assert float((x - y).abs().max()) <= 1e-10 * scale, float((x - y).abs().max())

    close(a.log_likelihood, b.log_likelihood)
    close(a.probs, b.probs)
    assert torch.equal(a.component, b.component)
    close(a.means, b.means)
    close(a.covariances, b.covariances)
    for mode in ("map", "mixture"):
        ta, tb = a.trajectory(phase_out, mode=mode), b.trajectory(phase_out, mode=mode)
        close(ta.mean, tb.mean)
        close(ta.std, tb.std)


@pytest.mark.parametrize("noise", [None, 3e-4, [1e-4, 5e-4]], ids=["default", "scalar", "per-dof"])
@pytest.mark.parametrize("missing", [False, True])
def test_compressed_equals_full_conditioning(fitted, monkeypatch, noise, missing):
    model, demos = fitted
    z, y = demos.phases()[3][:40], demos.trajectories[3][:40][:, [0, 2]].clone()
    assert z.shape[0] > observations.MIN_STEPS_PER_BASIS * model.n_basis
    if missing:
        y[[3, 10, 11], 0] = float("nan")
        y[0, 1] = float("nan")
    _, obs = model.layout().observations(z, y, noise=noise, compress=1.0)
    assert obs.log_constant is not None and obs.y.shape[-1] == 2 * model.n_basis
    phase_out = torch.linspace(0, 1, 13, dtype=F64)
    _same(model.condition(z, y, noise=noise),
          _uncompressed(monkeypatch, lambda: model.condition(z, y, noise=noise)), phase_out)


def test_compressed_batch_with_different_missing_entries(fitted, monkeypatch):
    model, demos = fitted
    z = torch.stack([demos.phases()[i][:35] for i in (1, 8, 12)])
    y = torch.stack([demos.trajectories[i][:35][:, [0, 2]] for i in (1, 8, 12)]).clone()
    y[0, 5:9, 1] = float("nan")
    y[2, 20, 0] = float("nan")
    a = model.condition(z, y)
    b = _uncompressed(monkeypatch, lambda: model.condition(z, y))
    assert a.batch_shape == b.batch_shape == torch.Size([3])
    scale = float(b.log_likelihood.abs().max())
    assert float((a.log_likelihood - b.log_likelihood).abs().max()) <= 1e-10 * scale
    phase_out = torch.linspace(0, 1, 9, dtype=F64)
    for mode in ("map", "mixture"):
        torch.testing.assert_close(a.trajectory(phase_out, mode=mode).mean,
                                   b.trajectory(phase_out, mode=mode).mean,
                                   rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(a.trajectory(phase_out, mode=mode).std,
                                   b.trajectory(phase_out, mode=mode).std,
                                   rtol=1e-10, atol=1e-10)


def test_log_constant_gives_the_dense_joint_density():
    """numpy: ``log N(y; H mu, H Sigma H^T + R)`` of the whole sequence (eq. 18) equals the
    compressed entries' density plus the constant, for one Gaussian."""
    rng = np.random.default_rng(0)
    n, N, P = 30, 5, 2
    z = np.sort(rng.uniform(0, 1, n))
    basis = tp.RBFBasis(N)
    phi = basis(torch.tensor(z)).numpy()                                    # (n, N)
    A = rng.normal(size=(P * N, P * N))
    S = A @ A.T / (P * N) + 0.1 * np.eye(P * N)
    mu = rng.normal(size=P * N)
    var = np.array([2e-3, 7e-3])
    y = rng.normal(size=(n, P))
    mask = np.ones((n, P), dtype=bool)
    mask[4, 1] = mask[17, 0] = False
    rows, vals, noise = [], [], []
    for t in range(n):
        for p in range(P):
            if mask[t, p]:
                h = np.zeros(P * N)
                h[p * N:(p + 1) * N] = phi[t]
                rows.append(h)
                vals.append(y[t, p])
                noise.append(var[p])
    H, v = np.array(rows), np.array(vals)
    C = H @ S @ H.T + np.diag(noise)
    r = v - H @ mu
    dense = -0.5 * (r @ np.linalg.solve(C, r) + np.linalg.slogdet(C)[1] + len(v) * math.log(2 * math.pi))
    phi_c, y_c, const = compress_positions(torch.tensor(phi), torch.tensor(y), torch.tensor(mask),
                                           torch.tensor(var))
    Hc = np.zeros((P * N, P * N))
    for j in range(N):
        for p in range(P):
            Hc[j * P + p, p * N:(p + 1) * N] = phi_c.numpy()[j * P + p]
    Cc = Hc @ S @ Hc.T + np.eye(P * N)
    rc = y_c.numpy() - Hc @ mu
    comp = -0.5 * (rc @ np.linalg.solve(Cc, rc) + np.linalg.slogdet(Cc)[1]
                   + P * N * math.log(2 * math.pi)) + float(const)
    assert abs(comp - dense) <= 1e-10 * abs(dense)
    # and the same posterior mean (eq. 5)
    post = mu + S @ H.T @ np.linalg.solve(C, r)
    post_c = mu + S @ Hc.T @ np.linalg.solve(Cc, rc)
    np.testing.assert_allclose(post_c, post, rtol=1e-10, atol=1e-10)


def test_what_is_not_compressed(fitted):
    model, demos = fitted
    lay = model.layout()
    z, y = demos.phases()[2][:40], demos.trajectories[2][:40][:, [0, 2]].clone()
    N = model.n_basis
    # short sequences, correlated noise, velocities, too few entries of one DoF, no bound
    assert lay.observations(z[:MIN_STEPS_PER_BASIS * N], y[:MIN_STEPS_PER_BASIS * N],
                            compress=1.0)[1].log_constant is None
    corr = torch.tensor([[1e-3, 2e-4], [2e-4, 1e-3]], dtype=F64)
    assert lay.observations(z, y, noise=corr, compress=1.0)[1].log_constant is None
    assert lay.observations(z, y, velocities=y, compress=1.0)[1].log_constant is None
    few = y.clone()
    few[N - 1:, 1] = float("nan")                       # N - 1 entries of the second DoF
    assert lay.observations(z, few, compress=1.0)[1].log_constant is None
    assert lay.observations(z, y)[1].log_constant is None
    # noise that could count as exact is left to the exact-observation checks
    assert lay.observations(z, y, noise=1e-300, compress=1.0)[1].log_constant is None
    with pytest.raises(ValueError, match="zero noise"):
        model.condition(torch.linspace(0, 1, 600, dtype=F64),
                        torch.zeros(600, 2, dtype=F64), noise=1e-300)


def test_phase_grid_likelihood_compressed_equals_full(fitted, monkeypatch):
    """The timing grid of eq. (18) (``grid_log_likelihood``, every candidate's phases a
    query) gives the same log-likelihoods with the long sequence compressed."""
    from torchpromp.core.phase import grid_log_likelihood

    model, demos = fitted
    lay = model.layout()
    y = demos.trajectories[4][:30][:, [0, 2]].clone()
    y[7, 1] = float("nan")
    base = demos.phases()[4][:30]
    phases = torch.stack([(base * a).clamp(0, 1) for a in (0.8, 1.0, 1.3, 2.5)])

    def grid():
        return grid_log_likelihood(lay.basis, model.means_, model.covariances_, phases, y,
                                   [0, 2], lay.dof_names, lay.obs_noise[[0, 2]])

    a = grid()
    b = _uncompressed(monkeypatch, grid)
    assert a.shape == b.shape == (4, model.n_components)
    assert float((a - b).abs().max()) <= 1e-10 * float(b.abs().max())


def test_phase_grid_chunks_fall_back_to_the_full_size(fitted, monkeypatch):
    """A long sequence that cannot be compressed (correlated noise) is chunked by its full
    size: every conditioning call stays within the memory budget."""
    from torchpromp.core import phase

    model, demos = fitted
    lay = model.layout()
    y = demos.trajectories[4][:30][:, [0, 2]].clone()
    base = demos.phases()[4][:30]
    phases = torch.stack([(base * a).clamp(0, 1) for a in torch.linspace(0.8, 1.6, 12)])
    corr = torch.tensor([[1e-3, 2e-4], [2e-4, 1e-3]], dtype=F64)
    sizes = []
    real = phase.condition_gaussians
    monkeypatch.setattr(phase, "condition_gaussians",
                        lambda *a: sizes.append(a[2].shape[0]) or real(*a))
    m = 30 * 2
    budget = 3 * (8 * model.n_components * m * (2 * 8 + 3 * m + 8) + 8 * 3 * 30 * 2 * 8 + 1)
    got = phase.grid_log_likelihood(lay.basis, model.means_, model.covariances_, phases, y,
                                    [0, 2], lay.dof_names, lay.obs_noise[[0, 2]], corr,
                                    max_bytes=budget)
    assert max(sizes) == 3 and sum(sizes) == 12                 # chunks of the full size
    ref = phase.grid_log_likelihood(lay.basis, model.means_, model.covariances_, phases, y,
                                    [0, 2], lay.dof_names, lay.obs_noise[[0, 2]], corr)
    torch.testing.assert_close(got, ref, rtol=1e-12, atol=1e-9)


def test_an_inferred_dof_in_large_units_does_not_stop_compression(make_sine_demos, monkeypatch):
    # a frame counter or joints in 0.01 deg among the inferred DoFs: their weight variance
    # (~1e6 here) must not make the observed DoFs' small noise (1e-6: a precise tracker)
    # look exact (before 2026-12-25 it did, and a whole recording was conditioned in the
    # n P x n P form)
    demos = make_sine_demos(5, D=3, observed=(0, 1), n_tasks=1, per_task=8, lengths=(90, 91))
    big = [torch.cat([y[:, :2], 1e3 * y[:, 2:]], 1) for y in demos.trajectories]
    model = tp.InteractionProMP(n_components=1, n_basis=8).fit(
        tp.Demonstrations(big, observed=[0, 1]))
    calls = []
    real = observations.compress_positions

    def spy(*a, **k):
        out = real(*a, **k)
        calls.append(out is not None)
        return out

    monkeypatch.setattr(observations, "compress_positions", spy)
    z, y = demos.phases()[0], big[0][:, :2]
    post = model.condition(z, y, noise=1e-6)
    assert calls == [True]
    ref = _uncompressed(monkeypatch, lambda: model.condition(z, y, noise=1e-6))
    _same(post, ref, torch.linspace(0, 1, 9, dtype=F64))
    calls.clear()
    tp.estimate_phase(model, demos.times[0][:60], y[:60], noise=1e-6, refine=False,
                      speed_factors=[0.9, 1.0, 1.1], n_offsets=3)
    assert calls and all(calls)
