"""The bands' recording noise and variance scale chosen on the folds' pooled covariances
(:mod:`torchpromp.model.band_choice`): the observation noise, the means and the recognition
stay the grid's; the scoring with a recording noise apart equals the per-candidate loop."""

from __future__ import annotations

import pytest
import torch

import torchpromp as tp
from tests.unit.test_selection_speed2 import mixture_inputs, scoring_problem
from torchpromp.model import selection
from torchpromp.model.layout import Layout
from torchpromp.model.selection import candidate_covariances
from torchpromp.model.selection_scoring import (
    batched_scores,
    mixture_log_density,
    predictive_score,
    stack_folds,
)

pytestmark = pytest.mark.usefixtures("one_thread")

F64 = torch.float64


def two_noise_layout(lay: Layout, obs: float, band: float, residual, scale: float) -> Layout:
    """``lay`` with ``obs * residual`` as observation noise and ``band * residual`` as the
    noise of a new recording (written out here, not :func:`selection.noise_layout`)."""
    return Layout(lay.basis, lay.dof_names, lay.observed, obs * residual, lay.velocity_noise,
                  lay.duration, band * residual, scale)


@pytest.mark.parametrize("K,P,prefix,ragged", [(2, 2, 0.5, True), (1, 3, 1.0, False)])
def test_recording_grid_equals_the_per_candidate_loop(K, P, prefix, ragged):
    model, lay, logw, means, scatter, weight_var, residual, queries = scoring_problem(
        K, P, prefix, ragged)
    unit = two_noise_layout(lay, 1.0, 1.0, residual, 1.0)
    grid = [(r, s) for s in (0.0, 0.5, 1.0) for r in (1e-3, 1e-1)]
    obs, bands, scales = 5.0, (1.0, 20.0, 100.0), (1.0, 2.0)
    got = batched_scores(unit, logw, means, scatter, weight_var, grid, *stack_folds(queries),
                         [obs] * len(bands), scales, recording_grid=bands)
    plain = batched_scores(unit, logw, means, scatter, weight_var, grid, *stack_folds(queries),
                           [obs], scales)
    for c, (r, s) in enumerate(grid):
        covs = candidate_covariances(scatter, s, r, weight_var, model.n_dofs, model.n_basis)
        for i, scale in enumerate(scales):
            for j, b in enumerate(bands):
                lay_b = two_noise_layout(lay, obs, b, residual, scale)
                ref = sum(predictive_score(lay_b, logw[f], means[f], covs[f], *queries[f])
                          for f in range(len(queries)))
                assert float(got[i, j, c]) == pytest.approx(ref, rel=1e-9, abs=1e-9)
            # a recording noise equal to the observation noise is the plain scoring
            assert float(plain[i, 0, c]) != pytest.approx(float(got[i, 0, c]), rel=1e-6)
    same = batched_scores(unit, logw, means, scatter, weight_var, grid, *stack_folds(queries),
                          [obs], scales, recording_grid=[obs])
    assert torch.equal(same, plain)
    # one observation noise, the recording noises on its grid: the same scores
    one = batched_scores(unit, logw, means, scatter, weight_var, grid, *stack_folds(queries),
                         [obs], scales, recording_grid=bands)
    torch.testing.assert_close(one, got, rtol=1e-12, atol=1e-9)
    with pytest.raises(ValueError, match="3 recording noises for 2 noises"):
        batched_scores(unit, logw, means, scatter, weight_var, grid, *stack_folds(queries),
                       [obs, 2 * obs], scales, recording_grid=bands)


def test_map_band_scores_the_most_probable_component_alone():
    probs, means, prior, cond, corrected, recording, target, ok = mixture_inputs(3, 3)
    K = probs.shape[-1]
    hard = torch.nn.functional.one_hot(probs.argmax(-1), K).to(F64)
    got = mixture_log_density(probs, means, prior, cond, corrected, recording, target, ok,
                              map_band=True)
    ref = mixture_log_density(hard, means, prior, cond, corrected, recording, target, ok)
    soft = mixture_log_density(probs, means, prior, cond, corrected, recording, target, ok)
    assert torch.equal(got, ref) and not torch.allclose(got, soft)


@pytest.fixture(scope="module")
def handover():
    """two_agent seed 0 (4 tasks, 12 + 12 DoFs), n_basis=8: the bands' noise chosen below
    the observation noise."""
    demos = tp.sim.two_agent(seed=0)
    test = tp.sim.two_agent(seed=0, split="test")
    model = tp.InteractionProMP(n_components=4, n_basis=8, random_state=0).fit(demos)
    return demos, test, model


def test_the_band_is_chosen_on_the_pooled_covariances(handover):
    """The pooled prior is kept: the bands' noise and c are the best of the default band's
    held-out scores on the pooled folds, among the values up to the grid's (the pooled
    covariances are the wider ones); reg, s and the observation noise are the grid's."""
    _, _, model = handover
    sel = model.selection_
    reg, s, noise, q, c, pooling, band = model.selected_values()
    grid_c = sel.grid_best[4]
    assert pooling and set(sel.band_scores) == {(v, k) for v in selection.NOISE_GRID
                                                for k in selection.SCALE_GRID
                                                if v <= noise and k <= grid_c}
    assert sel.band_scores[(band, c)] == max(sel.band_scores.values())
    assert sel.grid_best[:4] == (reg, s, noise, q)
    assert sel.scores[sel.grid_best] == max(sel.scores.values())
    assert (model.band_noise_scale_, sel.band_noise) == (band, band)
    # recorded: the most probable component's band (eq. 20) takes 2x where the grid
    # took 5x (scored on the moment-matched mixture instead it takes 1x)
    assert (band, c, noise, grid_c) == (2.0, 1.0, 5.0, 1.0)
    torch.testing.assert_close(model.residual_var_ * noise, model.obs_noise_ * band)
    assert f"(bands {band:.3g}x)" in repr(model)


def test_the_means_and_recognition_are_the_grids_only_the_band_moves(handover):
    demos, test, model = handover
    values = model.selected_values()
    same = tp.InteractionProMP(n_components=4, n_basis=8, random_state=0).preset_selection(
        values[:6] + (None,)).fit(demos)                    # the bands' noise = obs noise
    assert same.band_noise_scale_ is None
    torch.testing.assert_close(same.obs_noise_, model.obs_noise_, rtol=0, atol=0)
    torch.testing.assert_close(same.covariances_, model.covariances_, rtol=0, atol=0)
    y = test.trajectories[0]
    n = y.shape[0] // 2
    z = test.phases()[0]
    a = model.condition(z[:n], y[:n, model.observed])
    b = same.condition(z[:n], y[:n, model.observed])
    torch.testing.assert_close(a.probs, b.probs, rtol=0, atol=0)
    ta, tb = a.trajectory(z), b.trajectory(z)
    torch.testing.assert_close(ta.mean, tb.mean, rtol=0, atol=0)
    extra = (model.residual_var_ - same.residual_var_)[model.inferred]
    assert bool((extra < 0).all())                     # the pooled band is narrower
    torch.testing.assert_close(ta.var[:, model.inferred] - tb.var[:, model.inferred],
                               extra.expand(z.shape[0], -1), rtol=1e-9, atol=1e-12)


def test_the_bands_noise_survives_saving_and_presets(handover, tmp_path):
    demos, _, model = handover
    path = tmp_path / "m.pt"
    model.save(path)
    back = tp.InteractionProMP.load(path)
    assert back.band_noise_scale_ == model.band_noise_scale_
    assert back.selected_values() == model.selected_values()
    torch.testing.assert_close(back.residual_var_, model.residual_var_, rtol=0, atol=0)
    fold = tp.InteractionProMP(n_components=4, n_basis=8, random_state=0).preset_selection(
        model.selected_values()).fit(demos)
    assert fold.selected_values() == model.selected_values()
    torch.testing.assert_close(fold.residual_var_, model.residual_var_, rtol=0, atol=0)


def test_the_variance_scale_is_lowered_with_the_band():
    """handover_realistic seed 2: the grid took c = 5, the pooled band 2 (noise 1 both)."""
    demos = tp.sim.handover_realistic(seed=2)
    model = tp.InteractionProMP(n_components=3, n_basis=8, random_state=0).fit(demos)
    assert model.selection_.grid_best[2:] == (1.0, None, 5.0)
    assert (model.band_noise_scale_, model.variance_scale_) == (1.0, 2.0)
    assert set(model.selection_.band_scores) == {(1.0, 1.0), (1.0, 2.0), (1.0, 5.0)}


def test_one_component_keeps_the_grids_noise_for_its_band():
    """No pooled prior with K = 1: the bands use the observation noise (as before)."""
    demos = tp.sim.weak_coupling(seed=0)
    model = tp.InteractionProMP(n_components=1, n_basis=8, random_state=0).fit(demos)
    assert model.band_noise_scale_ is None and model.selection_.band_scores == {}
    torch.testing.assert_close(model.residual_var_, model.obs_noise_)


def test_train_py_fit_keeps_the_bands_noise(handover):
    """train.py's (sharded) fit presets the full fit's choice, the bands' noise included."""
    from torchpromp.pipeline.training import choice_summary, fit

    demos, _, model = handover
    sharded = fit(tp.InteractionProMP(n_components=4, n_basis=8, random_state=0), demos)
    assert sharded.band_noise_scale_ == model.band_noise_scale_ == 2.0
    torch.testing.assert_close(sharded.residual_var_, model.residual_var_, rtol=1e-12,
                               atol=0)
    assert "the bands' noise 2 x" in choice_summary(sharded)


def test_a_file_of_before_the_bands_noise_loads_with_its_own_bands(handover, tmp_path):
    """A model file without ``band_noise_scale_`` (written before it existed) loads with
    None there and its stored ``residual_var_``: its bands are the ones it was saved with."""
    import json

    from torchpromp.model.serialization import checksum

    _, _, model = handover
    path = tmp_path / "m.pt"
    model.save(path)
    payload = torch.load(path, weights_only=True)
    meta = json.loads(payload["metadata"])
    del meta["band_noise_scale_"]
    payload["metadata"] = json.dumps(meta)
    payload["sha256"] = checksum(payload["metadata"], payload["state"])
    torch.save(payload, path)
    back = tp.InteractionProMP.load(path)
    assert back.band_noise_scale_ is None and model.band_noise_scale_ == 2.0
    torch.testing.assert_close(back.residual_var_, model.residual_var_, rtol=0, atol=0)
