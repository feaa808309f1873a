"""A live recording in other units than the training data is warned about at conditioning."""

from __future__ import annotations

import math
import warnings

import pytest
import torch

import torchpromp as tp
from torchpromp.model.value_range import FAR, far_outside, value_range

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def fitted(one_thread, make_handover_fit):
    return make_handover_fit(2)


def _far_warnings(call):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        call()
    return [str(w.message) for w in caught if "far outside" in str(w.message)]


def test_held_out_demos_are_not_warned_and_millimetres_are(fitted):
    model, test = fitted
    for z, y in zip(test.phases(), test.trajectories):
        n = len(z) // 3
        assert _far_warnings(lambda z=z, y=y, n=n: model.condition(
            z[:n], y[:n, test.observed])) == []
    z, y = test.phases()[0], test.trajectories[0]
    (msg,) = _far_warnings(lambda: model.condition(z[:9], 1000 * y[:9, test.observed]))
    assert "not millimetres" in msg and test.dof_names[test.observed[0]] in msg
    # batched queries, time-stamped observations and recognition go through condition too
    batch = torch.stack([1000 * y[:9, test.observed]] * 4)
    assert _far_warnings(lambda: model.recognize(z[:9].expand(4, 9), batch))
    assert _far_warnings(lambda: model.condition(None, 1000 * y[:9, test.observed],
                                                 times=test.times[0][:9],
                                                 estimate_phase=True))


def test_far_outside_reads_the_median_and_skips_missing_entries(fitted):
    model, _ = fitted
    centre, half = value_range(model)
    assert centre.shape == half.shape == (model.n_dofs,) and (half > 0).all()
    obs, names = model.observed, model.dof_names
    ok = torch.tensor(centre[obs]).repeat(5, 1)
    assert far_outside(centre, half, ok, obs, names) == []
    bad = ok.clone()
    bad[:, 0] = torch.tensor(centre[obs[0]] + 2 * FAR * half[obs[0]])
    assert far_outside(centre, half, bad, obs, names) == [names[obs[0]]]
    one_wild = ok.clone()
    one_wild[0, 0] = 1e9                                   # one outlier: the median holds
    assert far_outside(centre, half, one_wild, obs, names) == []
    bad[:2, 0] = math.nan                                  # missing entries do not vote
    assert far_outside(centre, half, bad, obs, names) == [names[obs[0]]]


def test_values_shrunk_towards_zero_are_named_only_where_zero_is_outside_the_band():
    """The other unit direction: values about 1000x smaller than the model's (metres given
    to a model in millimetres) are named where the band excludes zero by more than
    ZERO_OUTSIDE half-spans; a DoF whose band holds zero, or values only 10x smaller (cm),
    are not (a reference built by hand)."""
    import numpy as np

    from torchpromp.model.value_range import SHRUNK, ZERO_OUTSIDE

    centre = np.array([300.0, 5.0, 300.0])            # mm; DoF 1's band holds zero
    half = np.array([50.0, 100.0, 50.0])
    names, dofs = ["x", "y", "z"], [0, 1, 2]
    assert ZERO_OUTSIDE * half[0] < centre[0] and SHRUNK > 20
    metres = torch.tensor([[0.30, 0.005, 0.31], [0.29, 0.004, 0.30], [0.31, 0.006, 0.29]])
    assert far_outside(centre, half, metres, dofs, names) == ["x", "z"]
    assert far_outside(centre, half, 100 * metres, dofs, names) == []    # cm: 10x, too close
    assert far_outside(centre, half, 1000 * metres, dofs, names) == []   # the right unit
    held = 1000 * metres
    held[:, 2] = 0.3                                       # one DoF in metres, one batch
    assert far_outside(centre, half, torch.stack([1000 * metres, held]), dofs,
                       names) == ["z"]


def test_the_range_follows_a_refit(fitted):
    test = fitted[1]
    m = tp.InteractionProMP(1, n_basis=6).fit(test)
    z, y = test.phases()[0], test.trajectories[0]
    assert _far_warnings(lambda: m.condition(z[:5], y[:5, test.observed])) == []
    scaled = tp.Demonstrations([1000 * t for t in test.trajectories], test.times,
                               dof_names=test.dof_names, observed=test.observed)
    m.fit(scaled)                                          # now trained in millimetres
    assert _far_warnings(lambda: m.condition(z[:5], 1000 * y[:5, test.observed])) == []
    # metres given to a model in millimetres sit a few half-spans from the centre, but
    # near zero where the model never is: named for the DoFs whose band excludes zero
    centre, half = value_range(m)
    away = [test.dof_names[d] for d in test.observed if abs(centre[d]) > 3 * half[d]]
    assert away, "the scenario has an observed DoF whose band excludes zero"
    (msg,) = _far_warnings(lambda: m.condition(z[:5], y[:5, test.observed]))
    assert all(name in msg for name in away[:3]) and "nearer zero" in msg


def test_the_streaming_conditioner_checks_its_first_updates(fitted):
    model, test = fitted
    z, y = test.phases()[0], test.trajectories[0][:, test.observed]
    online = tp.OnlineConditioner(model)
    assert _far_warnings(lambda: [online.update(float(z[k]), y[k]) for k in range(5)]) == []
    online.reset()
    from torchpromp.model.online import UNIT_CHECKS

    got = _far_warnings(lambda: [online.update(float(z[k]), 1000 * y[k]) for k in range(5)])
    assert len(got) == UNIT_CHECKS                    # the first updates only: no cost after
