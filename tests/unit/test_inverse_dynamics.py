"""Interaction ProMP as local inverse dynamics (torchpromp.extensions.inverse_dynamics):
a training reach is reproduced, the unseen reach improves on PD alone, the helpers agree
with NumPy references, and bad input is rejected."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchpromp import sim
from torchpromp.extensions import (
    desired_state_indices,
    feedforward_tracking,
    predict_torques,
    track,
    tracking_error,
)

pytestmark = pytest.mark.usefixtures("one_thread")

Q, U = [0, 1, 2], [3, 4, 5]


def test_training_reach_is_reproduced(arm_model):
    arm, train, model = arm_model
    y, t = train.trajectories[1], train.times[1]
    res = feedforward_tracking(model, arm, t, y[:, Q])
    assert float(res.error_pd.mean()) > 0.05                       # PD alone sags
    assert float(res.error_pd_torque.mean()) < 2e-3               # the demo's own torques
    assert float(res.error_pd_torque.max()) < 5e-3
    rmse = (res.torques - y[:, U]).pow(2).mean(0).sqrt()
    assert bool((rmse < 0.05 * y[:, U].abs().max(0).values).all()), rmse
    assert res.state_indices.tolist() == desired_state_indices(y.shape[0], 8).tolist()


def test_unseen_target_improves_on_pd_alone(arm_model):
    arm, _, model = arm_model
    test = sim.planar_arm(split="test", arm=arm)
    y, t = test.trajectories[0], test.times[0]
    res = feedforward_tracking(model, arm, t, y[:, Q], n_states=8)
    pd, ff = float(res.error_pd.mean()), float(res.error_pd_torque.mean())
    assert 0.05 < pd < 0.3 and ff < pd / 3, (pd, ff)
    assert res.torques.shape == (y.shape[0], 3) and bool((res.torques_std > 0).all())


def test_predict_torques_defaults_and_posterior(arm_model):
    _, train, model = arm_model
    y, z = train.trajectories[0], train.phases()[0]
    idx = desired_state_indices(y.shape[0], 8)
    dist, post = predict_torques(model, z[idx], y[idx][:, Q], z)
    assert dist.dof_names == ["u1", "u2", "u3"] and dist.mean.shape == (y.shape[0], 3)
    same = model.condition(z[idx], y[idx][:, Q]).trajectory(z, dofs=U).mean
    assert torch.equal(dist.mean, same)
    # conditioning on a joint's own positions: its posterior passes through them
    qpost = post.trajectory(z[idx], dofs=Q).mean
    np.testing.assert_allclose(qpost.numpy(), y[idx][:, Q].numpy(), atol=0.02)


def test_track_with_ideal_torques_follows_the_reference(arm_model):
    arm, train, _ = arm_model
    y, t = train.trajectories[2], train.times[2]
    dt = float(t[1] - t[0])
    q = track(arm, y[:, Q], dt, y[:, U])
    assert float(tracking_error(arm, q, y[:, Q]).max()) < 1e-3
    q_pd = track(arm, y[:, Q], dt)                                # PD alone: worse
    assert float(tracking_error(arm, q_pd, y[:, Q]).mean()) > 0.05


def test_tracking_error_against_numpy_forward_kinematics(arm_model):
    arm = arm_model[0]
    rng = np.random.default_rng(0)
    q, qr = rng.uniform(-2, 2, (7, 3)), rng.uniform(-2, 2, (7, 3))
    lengths = np.array([0.5, 0.4, 0.3])

    def fk(q):
        th = np.cumsum(q, axis=1)
        return np.stack([(lengths * np.cos(th)).sum(1), (lengths * np.sin(th)).sum(1)], 1)

    ref = np.linalg.norm(fk(q) - fk(qr), axis=1)
    np.testing.assert_allclose(tracking_error(arm, torch.as_tensor(q), torch.as_tensor(qr)),
                               ref, atol=1e-12)


def test_desired_state_indices():
    assert desired_state_indices(201, 8).tolist() == [0, 29, 57, 86, 114, 143, 171, 200]
    assert desired_state_indices(10, 1).tolist() == [9]
    assert desired_state_indices(5, 5).tolist() == [0, 1, 2, 3, 4]
    for bad in (0, -1, 2.0, True):
        with pytest.raises(ValueError, match="n_states"):
            desired_state_indices(10, bad)
    with pytest.raises(ValueError, match="exceeds"):
        desired_state_indices(4, 5)


def test_bad_input(arm_model):
    arm, train, model = arm_model
    y, t = train.trajectories[0], train.times[0]
    with pytest.raises(TypeError, match="InteractionProMP"):
        predict_torques("model", [0.0], y[:1, Q], [0.0])
    with pytest.raises(ValueError, match="overlap"):
        predict_torques(model, [0.0], y[:1, Q], [0.0], torque_dofs=[2, 3])
    with pytest.raises(ValueError, match="evenly spaced"):
        uneven = t.clone()
        uneven[5] += 0.003
        feedforward_tracking(model, arm, uneven, y[:, Q])
    with pytest.raises(ValueError, match="times"):
        feedforward_tracking(model, arm, t[:-1], y[:, Q])
    with pytest.raises(ValueError, match="torques"):
        track(arm, y[:, Q], 0.01, torch.zeros(3, 3))
    with pytest.raises(ValueError, match="dt"):
        track(arm, y[:, Q], 0.0)
    with pytest.raises(ValueError, match="q_ref"):
        track(arm, y[:, 0], 0.01)
