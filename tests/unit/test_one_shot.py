"""One observation, one query (``torchpromp.model.one_shot``) equals the general path.

``model.condition(z, y)`` with one observation of the observed DoFs at one phase runs the
streaming kernel on the cached observed-weights state; everything else runs the general
torch path. Both must give the same posterior (1e-10): scores, recognition, weight
moments, trajectories of both modes, a recursive condition on top; and the inputs the fast
path does not take must still reach the general path's checks.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.core import online_kernels
from torchpromp.model import inference, one_shot

F64 = torch.float64
pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module", params=[1, 3], ids=["K1", "K3"])
def fitted(request, make_sine_demos):
    demos = make_sine_demos(4, observed=(0, 1, 3))
    return tp.InteractionProMP(n_components=request.param, n_basis=8).fit(demos), demos


def _general(monkeypatch, model, *args, **kw):
    """``model.condition`` with the one-shot path switched off."""
    with monkeypatch.context() as m:
        m.setattr(inference, "condition_one", lambda *a, **k: None)
        return model.condition(*args, **kw)


def _assert_same(a, b, phase_out):
    close = {"rtol": 1e-10, "atol": 1e-10}
    assert a.batch_shape == b.batch_shape == torch.Size([])
    torch.testing.assert_close(a.log_likelihood, b.log_likelihood, **close)
    torch.testing.assert_close(a.probs, b.probs, **close)
    assert int(a.component) == int(b.component) and a.component.dtype == b.component.dtype
    torch.testing.assert_close(a.means, b.means, **close)
    torch.testing.assert_close(a.covariances, b.covariances, **close)
    for mode in ("map", "mixture"):
        ta, tb = a.trajectory(phase_out, mode=mode), b.trajectory(phase_out, mode=mode)
        torch.testing.assert_close(ta.mean, tb.mean, **close)
        torch.testing.assert_close(ta.std, tb.std, **close)
    ta, tb = a.trajectory(phase_out, [2, 4], predictive=False), b.trajectory(
        phase_out, [2, 4], predictive=False)
    torch.testing.assert_close(ta.mean, tb.mean, **close)
    torch.testing.assert_close(ta.std, tb.std, **close)


@pytest.mark.parametrize("form", ["float", "0d", "1d"])
@pytest.mark.parametrize("z", [0.0, 0.37, 1.0])
def test_one_observation_equals_general_path(fitted, monkeypatch, form, z):
    model, demos = fitted
    y = demos.trajectories[5][30, [0, 1, 3]].clone()
    phase = {"float": z, "0d": torch.tensor(z, dtype=F64),
             "1d": torch.tensor([z], dtype=F64)}[form]
    fast = one_shot.condition_one(model, phase, y[None])
    assert fast is not None                                   # the fast path is taken
    _assert_same(model.condition(phase, y[None]), _general(monkeypatch, model, phase, y[None]),
                 torch.linspace(0, 1, 17, dtype=F64))
    _assert_same(model.condition(phase, y), _general(monkeypatch, model, phase, y),
                 torch.linspace(0, 1, 5, dtype=F64))


def test_one_observation_equals_dense_reference(fitted):
    """numpy: explicit H (eq. 9), eq. (5) and (18) for every component."""
    model, _ = fitted
    obs, z = [0, 1, 3], 0.61
    y = np.array([0.3, -0.2, 0.5])
    post = model.condition(z, torch.tensor(y))
    D, N, K = model.n_dofs, model.n_basis, model.n_components
    psi = model.basis(torch.tensor([z], dtype=F64)).numpy()[0]
    H = np.zeros((3, D * N))
    for p, d in enumerate(obs):
        H[p, d * N:(d + 1) * N] = psi
    R = np.diag(model.obs_noise_.numpy()[obs])
    for k in range(K):
        mu, S = model.means_[k].numpy(), model.covariances_[k].numpy()
        Sy = H @ S @ H.T + R
        r = y - H @ mu
        ll = -0.5 * (r @ np.linalg.solve(Sy, r) + np.linalg.slogdet(Sy)[1] + 3 * np.log(2 * np.pi))
        np.testing.assert_allclose(float(post.log_likelihood[k]), ll, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(post.means[k].numpy(), mu + S @ H.T @ np.linalg.solve(Sy, r),
                                   rtol=1e-10, atol=1e-10)


def test_recursive_condition_after_one_shot(fitted, monkeypatch):
    model, demos = fitted
    z, y = demos.phases()[2], demos.trajectories[2][:, [0, 1, 3]]
    fast = model.condition(z[4], y[4])
    slow = _general(monkeypatch, model, z[[4]], y[[4]])
    a, b = fast.condition(z[[20, 30]], y[[20, 30]]), slow.condition(z[[20, 30]], y[[20, 30]])
    torch.testing.assert_close(a.log_likelihood, b.log_likelihood, rtol=1e-10, atol=1e-9)
    torch.testing.assert_close(a.trajectory(z, [2, 4]).mean, b.trajectory(z, [2, 4]).mean,
                               rtol=1e-10, atol=1e-10)


def test_inputs_the_fast_path_leaves_to_the_general_one(fitted, monkeypatch):
    model, demos = fitted
    y = demos.trajectories[1][10, [0, 1, 3]].clone()
    nan = y.clone()
    nan[1] = float("nan")
    grad = y.clone().requires_grad_(True)
    for phase, values, dofs in [(0.3, nan, None), (0.3, y, [3, 0, 1]),
                                (torch.tensor([0.2, 0.3], dtype=F64), torch.stack([y, y]), None),
                                (torch.tensor([[0.3]], dtype=F64), y[None, None], None),
                                (0.3, y.float(), None), (0.3, grad, None),
                                (float("nan"), y, None), (1.5, y, None), (True, y, None)]:
        assert one_shot.condition_one(model, phase, values, dofs) is None
    # the general path still decides (results and errors)
    a = model.condition(0.3, nan)
    b = _general(monkeypatch, model, 0.3, nan)
    torch.testing.assert_close(a.log_likelihood, b.log_likelihood, rtol=1e-10, atol=1e-10)
    with pytest.raises(ValueError, match="phase"):
        model.condition(float("nan"), y)
    with pytest.raises(ValueError, match="inf"):
        model.condition(0.3, torch.tensor([0.0, float("inf"), 0.0], dtype=F64))
    with pytest.raises(ValueError, match="expected shape"):
        model.condition(0.3, y[:2])


def test_float32_model_takes_the_general_path(fitted, monkeypatch):
    model, demos = fitted
    m32 = tp.InteractionProMP(n_components=model.n_components, n_basis=8,
                              dtype=torch.float32).fit(demos)
    y = demos.trajectories[1][10, [0, 1, 3]].float()
    assert one_shot.condition_one(m32, 0.3, y) is None
    assert m32.condition(0.3, y).trajectory(torch.linspace(0, 1, 5)).mean.dtype == torch.float32


def test_a_failed_factorization_falls_back(fitted, monkeypatch):
    """A negative kernel code (``S`` not positive definite) leaves the decision (jitter or
    the clear error) to the general path."""
    model, demos = fitted
    y = demos.trajectories[1][10, [0, 1, 3]].clone()
    monkeypatch.setattr(online_kernels, "innovation", lambda *a: -1)
    assert one_shot.condition_one(model, 0.3, y) is None
    post = model.condition(0.3, y)                            # the general path
    monkeypatch.undo()
    torch.testing.assert_close(post.log_likelihood, model.condition(0.3, y).log_likelihood,
                               rtol=1e-10, atol=1e-10)
