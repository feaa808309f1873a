"""OnlineConditioner: input checks (issue 10), thread safety, and the numpy streaming step
against an independent dense reference (numpy, H built explicitly)."""

from __future__ import annotations

import copy
import threading

import numpy as np
import pytest
import torch

import torchpromp as tp

F64 = torch.float64


@pytest.fixture(scope="module")
def fitted(make_two_task_demos):
    demos = make_two_task_demos(seed=3, n_per_task=(6, 6))
    model = tp.InteractionProMP(n_components=2, n_basis=8, reg_covar=1e-3, obs_noise=1e-3,
                                n_init=2, random_state=0).fit(demos)
    return model, demos


def dense_reference(model, dofs, out_dofs, phase_out, noise, stream):
    """Kalman updates of the full D*N Gaussians with an explicit dense H (numpy)."""
    N, D, K = model.n_basis, model.n_dofs, model.n_components
    c = model.basis_module.centers.numpy()
    h = model.basis_module.width

    def psi(z):
        e = np.exp(-(np.atleast_1d(z)[:, None] - c) ** 2 / (2 * h))
        return e / e.sum(1, keepdims=True)

    mu = model.means_.numpy().copy()
    S = model.covariances_.numpy().copy()
    ll = np.zeros(K)
    R = np.diag(noise)
    for z, y in stream:
        H = np.zeros((len(dofs), D * N))
        for i, d in enumerate(dofs):
            H[i, d * N:(d + 1) * N] = psi(z)[0]
        for k in range(K):
            Sy = H @ S[k] @ H.T + R
            r = y - H @ mu[k]
            G = S[k] @ H.T @ np.linalg.inv(Sy)
            ll[k] += -0.5 * (r @ np.linalg.solve(Sy, r) + np.linalg.slogdet(Sy)[1]
                             + len(dofs) * np.log(2 * np.pi))
            mu[k] = mu[k] + G @ r
            S[k] = S[k] - G @ H @ S[k]
    a = ll + np.log(model.weights_.numpy())
    p = np.exp(a - a.max())
    p /= p.sum()
    Po = psi(phase_out)
    means = np.stack([Po @ mu[k].reshape(D, N)[out_dofs].T for k in range(K)])
    return ll, p, means


def test_stream_equals_dense_reference(fitted):
    model, demos = fitted
    phase_out = np.linspace(0, 1, 17)
    online = tp.OnlineConditioner(model, dofs=[0], out_dofs=[1, 2], phase_out=phase_out,
                                  noise=2e-3)
    z, y = demos.phases()[7], demos.trajectories[7]
    stream = [(float(z[i]), y[i, :1].numpy()) for i in (1, 5, 9, 14, 22, 30)]
    for zi, yi in stream:
        probs, mean = online.update(zi, yi)
    ll, p, means = dense_reference(model, [0], [1, 2], phase_out, np.array([2e-3]), stream)
    np.testing.assert_allclose(online.log_likelihood.numpy(), ll, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(probs.numpy(), p, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(online.mean.numpy(), means, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(mean.numpy(), means[int(p.argmax())], rtol=1e-10, atol=1e-10)
    assert probs.dtype == F64 and mean.shape == (17, 2)


def test_float32_model_returns_float32_close_to_float64(fitted):
    model, demos = fitted
    m32 = copy.deepcopy(model).to(torch.float32)
    z, y = demos.phases()[1], demos.trajectories[1][:, :1]
    on32, on64 = tp.OnlineConditioner(m32), tp.OnlineConditioner(model)
    for i in (3, 11, 20):
        p32, mean32 = on32.update(float(z[i]), y[i].float())
        p64, mean64 = on64.update(float(z[i]), y[i])
    assert p32.dtype == torch.float32 and mean32.dtype == torch.float32
    torch.testing.assert_close(mean32.double(), mean64, rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(p32.double(), p64, rtol=1e-3, atol=1e-4)


@pytest.mark.parametrize("noise, match", [
    (-1e-3, "noise: variances must be >= 0"),
    (float("nan"), "noise: must be finite"),
    (float("inf"), "noise: must be finite"),
    ([1e-3, 1e-3], r"noise: expected a scalar or \(1,\)"),
])
def test_bad_noise_rejected(fitted, noise, match):
    model, _ = fitted
    with pytest.raises(ValueError, match=match):
        tp.OnlineConditioner(model, noise=noise)


def test_noise_of_wrong_type(fitted):
    model, _ = fitted
    with pytest.raises(TypeError, match="noise"):
        tp.OnlineConditioner(model, noise="small")


@pytest.mark.parametrize("value", [np.zeros(2), np.zeros((2, 1)), np.zeros((1, 3))])
def test_wrong_width_names_expected_and_got(fitted, value):
    model, _ = fitted
    online = tp.OnlineConditioner(model)
    with pytest.raises(ValueError, match=r"shape \(1,\).*'h'.*got shape " +
                       str(tuple(value.shape)).replace("(", r"\(").replace(")", r"\)")):
        online.update(0.4, value)


def test_value_of_wrong_type(fitted):
    model, _ = fitted
    with pytest.raises(TypeError, match="value must be 1 numbers"):
        tp.OnlineConditioner(model).update(0.4, "abc")


def test_nan_phase_and_phase_out(fitted):
    model, demos = fitted
    online = tp.OnlineConditioner(model)
    y = demos.trajectories[0][10, :1]
    for z in (float("nan"), -0.1, 1.01):
        with pytest.raises(ValueError, match="phase must be in"):
            online.update(z, y)
    with pytest.raises(TypeError, match="phase must be one float"):
        online.update([0.1, 0.2], y)
    torch.testing.assert_close(online.probs, model.weights_)
    with pytest.raises(ValueError, match="phase_out: contains NaN"):
        tp.OnlineConditioner(model, phase_out=[0.0, float("nan"), 1.0])
    with pytest.raises(ValueError, match=r"phase_out: expected \(T,\)"):
        tp.OnlineConditioner(model, phase_out=np.zeros((2, 3)))


def test_zero_noise_is_exact_or_a_clear_error(fitted):
    """noise=0: each update is exact until the innovation covariance is singular; then a
    ValueError names the noise and the state is kept."""
    model, demos = fitted
    online = tp.OnlineConditioner(model, noise=0.0)
    z, y = demos.phases()[2], demos.trajectories[2][:, :1]
    failed = False
    for i in range(z.shape[0]):
        before = online.log_likelihood.clone()
        try:
            online.update(float(z[i]), y[i])
        except ValueError as err:
            assert "noise" in str(err)
            torch.testing.assert_close(online.log_likelihood, before)
            failed = True
            break
        assert torch.isfinite(online.log_likelihood).all()
    # with more observations than the N = 8 weights of the DoF, S becomes singular
    assert failed


def test_shared_by_threads_loses_no_update(fitted):
    model, demos = fitted
    z, y = demos.phases()[4], demos.trajectories[4][:, :1]
    steps = list(range(0, 40, 2))
    shared = tp.OnlineConditioner(model)

    def worker(part):
        for i in part:
            shared.update(float(z[i]), y[i])

    threads = [threading.Thread(target=worker, args=(steps[j::8],)) for j in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    post = model.condition(z[steps], y[steps])
    torch.testing.assert_close(shared.log_likelihood, post.log_likelihood, rtol=1e-8,
                               atol=1e-6)
    torch.testing.assert_close(shared.probs, post.probs, rtol=1e-8, atol=1e-10)
