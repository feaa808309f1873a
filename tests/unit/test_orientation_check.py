"""Observed quaternion DoFs in another sign convention than the training demos' are named
at run time (``torchpromp.model.orientation_check``, through ``warn_far_outside``)."""

from __future__ import annotations

import warnings

import pytest
import torch

import torchpromp as tp
from tests.unit.test_orientation import rotation_demos
from torchpromp.model.orientation_check import learned_quaternions

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def model():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return tp.InteractionProMP(n_components=1, n_basis=10).fit(rotation_demos(n=8))


def _messages(call) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        call()
    return [str(w.message) for w in caught]


def test_the_learned_quaternion_is_found(model):
    groups = learned_quaternions(model)
    assert [cols for cols, _ in groups] == [[3, 4, 5, 6]]
    ref = groups[0][1]
    assert ref.shape[1] == 4 and abs(float((ref ** 2).sum(-1).mean()) - 1) < 1e-9


def test_negated_observations_are_named_and_hurt(model):
    test, flipped = rotation_demos(n=1, seed=5), rotation_demos(n=1, seed=5, negate=(0,))
    z = test.phases()[0][:40]
    y, y_neg = (d.trajectories[0][:40, d.observed] for d in (test, flipped))
    assert not any("quaternion" in m for m in _messages(lambda: model.condition(z, y)))
    got = _messages(lambda: model.condition(z, y_neg))
    assert any("['qw', 'qx', 'qy', 'qz'] point into the other hemisphere" in m for m in got)
    # what the warning is about: the same orientations, a far worse robot
    truth = test.trajectories[0][:, model.inferred]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        err = [float((model.condition(z, v).trajectory(test.phases()[0], model.inferred).mean
                      - truth).pow(2).mean().sqrt()) for v in (y, y_neg)]
    assert err[1] > 10 * err[0]
    # the other paths that read live values: phase estimation and the streaming update
    t = test.times[0][:40]
    got = _messages(lambda: model.condition(None, y_neg, times=t, estimate_phase=True))
    assert any("other hemisphere" in m for m in got)
    online = tp.OnlineConditioner(model, phase_out=torch.linspace(0, 1, 10))
    got = _messages(lambda: online.update(float(z[0]), y_neg[0]))
    assert any("other hemisphere" in m for m in got)
    live = tp.PhaseEstimatingOnlineConditioner(model)
    got = _messages(lambda: live.update(float(t[0]), y_neg[0]))
    assert any("other hemisphere" in m for m in got)
    live = tp.PhaseEstimatingOnlineConditioner(model)              # and not for q
    assert not any("quaternion" in m for m in _messages(lambda: live.update(float(t[0]), y[0])))


def test_a_switch_between_observations_is_named(model):
    test = rotation_demos(n=1, seed=5)
    z, y = test.phases()[0][:40], test.trajectories[0][:40, test.observed].clone()
    y[25:, 3:7] *= -1                                 # the export switches to -q
    got = _messages(lambda: model.condition(z, y))
    assert any("switch between q and -q (the same orientation) between observations 24 "
               "and 25" in m for m in got)


def test_no_quaternion_no_check():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = tp.InteractionProMP(n_components=1, n_basis=8).fit(tp.sim.weak_coupling(seed=0))
    assert learned_quaternions(m) == []
