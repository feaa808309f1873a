"""Via-point conditioning (torchpromp.extensions.viapoints): the mean passes through the
via-point, agrees with a dense NumPy Gaussian conditioning, chains like a joint
conditioning, and rejects bad via-points."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp import sim
from torchpromp.extensions import condition_on_viapoints

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def letter_model(one_thread):
    demos = sim.letter_a(seed=0, n_demos=10)
    return tp.InteractionProMP(n_components=1, n_basis=12, n_init=1, reg_covar=1e-3,
                               obs_noise=1e-3).fit(demos)


def test_mean_passes_through_the_viapoint(letter_model):
    m = letter_model
    z = torch.tensor([0.3, 0.7], dtype=torch.float64)
    prior = m.trajectory(z, dofs=["y"])
    target = prior.mean[0, :, 0] + 2.0 * prior.std[0, :, 0]          # 2 std away: informative
    post = condition_on_viapoints(m, z, target[:, None], noise=1e-8)
    got = post.trajectory(z, dofs=["y"]).mean[:, 0]
    np.testing.assert_allclose(got.numpy(), target.numpy(), atol=1e-4)
    pinned = post.trajectory(z, dofs=["y"], predictive=False).std      # the function's std
    assert float(pinned.max()) < 1e-3
    # with the model's own (larger) noise the mean moves most of the way, not all
    loose = condition_on_viapoints(m, z, target[:, None]).trajectory(z, dofs=["y"]).mean[:, 0]
    moved = ((loose - prior.mean[0, :, 0]) / (target - prior.mean[0, :, 0])).numpy()
    assert np.all((moved > 0.5) & (moved < 1.0))


def test_matches_dense_numpy_conditioning(letter_model):
    m = letter_model
    N, yd = m.n_basis, m.dof_names.index("y")
    z = np.array([0.25, 0.6])
    v = np.array([0.9, 1.4])
    noise = 1e-3
    post = condition_on_viapoints(m, z, v, dofs=["y"], noise=noise)
    mu = m.means_[0].numpy()
    S = m.covariances_[0].numpy()
    H = np.zeros((2, mu.size))
    H[:, yd * N:(yd + 1) * N] = m.basis(torch.as_tensor(z)).numpy()
    G = S @ H.T @ np.linalg.inv(H @ S @ H.T + noise * np.eye(2))      # eq. (5), dense
    np.testing.assert_allclose(post.means[0].numpy(), mu + G @ (v - H @ mu), atol=1e-9)
    np.testing.assert_allclose(post.covariances[0].numpy(), S - G @ H @ S, atol=1e-9)


def test_posterior_chain_equals_joint_conditioning(letter_model):
    m = letter_model
    x_obs = torch.tensor([[1.0]], dtype=torch.float64)
    one = torch.ones(1, dtype=torch.float64)
    human = m.condition(one, x_obs, noise=1e-4)
    chained = condition_on_viapoints(human, [0.4], [[0.8]], noise=1e-4)
    # the same two observations at once: x at phase 1, y at phase 0.4 (NaN = missing)
    values = torch.tensor([[1.0, float("nan")], [float("nan"), 0.8]], dtype=torch.float64)
    joint = m.condition(torch.tensor([1.0, 0.4], dtype=torch.float64), values,
                        dofs=["x", "y"], noise=1e-4)
    np.testing.assert_allclose(chained.means.numpy(), joint.means.numpy(), atol=1e-8)
    np.testing.assert_allclose(chained.log_likelihood.numpy(), joint.log_likelihood.numpy(),
                               atol=1e-8)


def test_default_dofs_are_the_robots(letter_model):
    a = condition_on_viapoints(letter_model, [0.5], [[1.0]], noise=1e-4)
    b = letter_model.condition(torch.tensor([0.5], dtype=torch.float64),
                               torch.tensor([[1.0]], dtype=torch.float64), dofs=["y"],
                               noise=1e-4)
    assert torch.equal(a.means, b.means)


@pytest.mark.parametrize("phase", [-0.1, 1.2, float("nan"), float("inf")])
def test_viapoint_outside_the_phase_range(letter_model, phase):
    with pytest.raises(ValueError, match="phase"):
        condition_on_viapoints(letter_model, [0.5, phase], [[1.0], [1.0]])


def test_bad_viapoint_input(letter_model):
    with pytest.raises(ValueError, match="shape"):
        condition_on_viapoints(letter_model, [0.2, 0.5], [[1.0, 2.0]])
    with pytest.raises(ValueError, match="finite"):
        condition_on_viapoints(letter_model, [0.2], [[float("nan")]])
    with pytest.raises(ValueError, match="non-empty"):
        condition_on_viapoints(letter_model, [], [])
    with pytest.raises(TypeError, match="InteractionProMP"):
        condition_on_viapoints("model", [0.2], [[1.0]])
    with pytest.raises(RuntimeError, match="not fitted"):
        condition_on_viapoints(tp.InteractionProMP(), [0.2], [[1.0]])
    with pytest.raises(ValueError, match="noise"):
        condition_on_viapoints(letter_model, [0.2], [[1.0]], noise=-1.0)
