"""Each inferred DoF's noise of a new recording, chosen by the held-out selection
(``recording_noise_scale_``; :func:`torchpromp.model.selection.select_regularization`)."""

from __future__ import annotations

import importlib.util
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

import torchpromp as tp

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def two_agent():
    """``two_agent(seed=0)``, 12 + 12 DoFs, and its fit with the defaults."""
    demos = tp.sim.two_agent(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return demos, tp.InteractionProMP(n_components=3, n_basis=10).fit(demos)


def test_the_band_noise_of_each_inferred_dof_is_its_own_multiple(two_agent):
    demos, model = two_agent
    rec = model.recording_noise_scale_
    assert rec is not None and len(rec) == len(model.inferred)
    assert len(set(rec)) > 1 and any(u != model.noise_scale_ for u in rec)
    assert model.selected_values()[6] == rec
    assert model.selection_.recording_noise == rec
    inf, obs = list(model.inferred), list(model.observed)
    # obs_noise_ is noise_scale_ x the demos' residual variance for every DoF; a new
    # recording's noise is the inferred DoFs' own multiples of it, the observed DoFs' noise
    unit = model.obs_noise_ / model.noise_scale_
    want = torch.as_tensor(rec, dtype=unit.dtype) * unit[inf]
    assert torch.allclose(model.residual_var_[inf], want, rtol=1e-12, atol=0)
    assert torch.allclose(model.residual_var_[obs], model.obs_noise_[obs], rtol=1e-12, atol=0)
    # the predictive band reads it: the band's variance minus the weight-only one
    z = torch.linspace(0, 1, 7, dtype=torch.float64)
    post = model.condition(demos.phases()[0][:3], demos.trajectories[0][:3][:, obs])
    wide, narrow = post.trajectory(z, inf), post.trajectory(z, inf, predictive=False)
    assert torch.allclose(wide.var - narrow.var, want.expand_as(wide.var), rtol=1e-9,
                          atol=1e-15)


def test_a_numeric_obs_noise_keeps_the_residual_variance(make_two_task_demos):
    model = tp.InteractionProMP(n_components=2, n_basis=8, n_init=1,
                                obs_noise=1e-3).fit(make_two_task_demos(seed=3))
    assert model.recording_noise_scale_ is None


def test_presets_and_files_carry_the_multiples(two_agent, tmp_path):
    demos, model = two_agent
    fold = tp.InteractionProMP(n_components=3, n_basis=10)
    fold.preset_selection(model.selected_values()).fit(demos)
    assert fold.recording_noise_scale_ == model.recording_noise_scale_
    assert torch.equal(fold.residual_var_, model.residual_var_)
    model.save(tmp_path / "m.pt")
    back = tp.InteractionProMP.load(tmp_path / "m.pt")
    assert back.recording_noise_scale_ == model.recording_noise_scale_
    assert back.selected_values() == model.selected_values()
    # an older preset (6 values) means noise_scale_ for every DoF
    old = tp.InteractionProMP(n_components=3, n_basis=10)
    old.preset_selection(model.selected_values()[:6]).fit(demos)
    assert old.recording_noise_scale_ is None
    assert torch.allclose(old.residual_var_, old.obs_noise_, rtol=1e-12, atol=0)
    # a preset that does not fit the data is named
    bad = tp.InteractionProMP(n_components=3, n_basis=10)
    with pytest.raises(ValueError, match="recording_noise_scale_.*12 positive numbers"):
        bad.preset_selection(model.selected_values()[:6] + ((1.0, 2.0),)).fit(demos)


def _big_lab():
    path = Path(__file__).resolve().parents[2] / "scripts" / "big_lab.py"
    spec = importlib.util.spec_from_file_location("big_lab_generator", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_a_gripper_no_longer_widens_the_joints_bands():
    """The lab of ``scripts/big_lab.py`` (6 tasks x 15 recordings, 7 joints in degrees and
    a 0/1 gripper): the joint choice of one noise multiple for observations and bands took
    10 x the residual variance and the joints' 95 % bands covered 99-100 % of the held-out
    recordings; each DoF's own multiple brings them to nominal (the recording's noise of
    the joints 1 x)."""
    lab = _big_lab()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        raw_train, raw_test = lab.data_sets()
        train = tp.data.continuous_quaternions(raw_train)
        test = tp.data.continuous_quaternions(raw_test, reference=raw_train)
        model = tp.InteractionProMP(n_components=6, n_basis=20).fit(train)
        shared = tp.InteractionProMP(n_components=6, n_basis=20).preset_selection(
            model.selected_values()[:6]).fit(train)

    def coverage(m):
        joints = [m.dof_names.index(n) for n in lab.ROBOT[:7]]
        inside = []
        for z, y in zip(test.phases(), test.trajectories):
            seen = z <= 0.3
            d = m.condition(z[seen], y[seen][:, test.observed]).trajectory(z, dofs=joints)
            inside.append(float(((d.mean - y[:, joints]).abs() <= 1.96 * d.std).double().mean()))
        return float(np.mean(inside))

    joints = [list(model.inferred).index(model.dof_names.index(n)) for n in lab.ROBOT[:7]]
    assert max(model.recording_noise_scale_[j] for j in joints) < model.noise_scale_
    assert coverage(shared) > 0.99
    assert 0.93 <= coverage(model) <= 0.985
