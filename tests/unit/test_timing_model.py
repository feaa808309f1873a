"""The timing model of phase estimation: its ``reg`` and noise are chosen by the held-out
log-density of the *observed* DoFs (``model.selection``), and ``estimate_phase`` and the
online estimator score their candidates (eq. 18) under it, while conditioning keeps the
model's own covariances."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

import torchpromp as tp
from tests.conftest import human_robot_traces
from torchpromp.model.online_phase import PhaseEstimatingOnlineConditioner
from torchpromp.model.phase_estimation import estimate_phase, timing_parameters
from torchpromp.model.selection import REG_GRID

pytestmark = pytest.mark.usefixtures("one_thread")

F64 = torch.float64


def two_task_demos(n=10):
    """Two tasks, a 2-DoF human and a 2-DoF robot partly driven by it; durations 1.6-2.4 s."""
    trajs = human_robot_traces(n, seed=3)
    return tp.Demonstrations(trajs, [torch.linspace(0, 1.6 + 0.08 * i, y.shape[0], dtype=F64)
                                     for i, y in enumerate(trajs)], observed=[0, 1])


@pytest.fixture(scope="module")
def auto_model(one_thread):
    return tp.InteractionProMP(n_components=2, n_basis=6, random_state=0).fit(two_task_demos())


def test_the_fit_stores_the_density_choice(auto_model):
    sel = auto_model.selection_
    assert sel.density_scores and sel.timing_reg in REG_GRID
    allowed = [k for k in sel.density_scores if k[0] <= sel.reg]     # no larger ridge
    best = max(allowed, key=sel.density_scores.get)
    assert sel.timing_reg <= sel.reg
    assert sel.density_scores[best] == pytest.approx(sel.density_scores[(sel.timing_reg,
                                                                          sel.timing_noise)])
    assert auto_model.timing_scales()[:2] == pytest.approx(
        (sel.timing_reg / sel.reg, sel.timing_noise / sel.noise))
    cov, noise = timing_parameters(auto_model)
    rs, ns, _ = auto_model.timing_scales()
    torch.testing.assert_close(cov, auto_model.covariances_
                               + torch.diag_embed((rs - 1.0) * auto_model.reg_))
    torch.testing.assert_close(noise, ns * auto_model.obs_noise_)
    assert bool((torch.linalg.eigvalsh(cov) > 0).all())


def test_numeric_regularization_keeps_the_model_likelihood():
    model = tp.InteractionProMP(n_components=2, n_basis=6, random_state=0, reg_covar=1e-2,
                                obs_noise=1e-3).fit(two_task_demos())
    assert model.timing_scales() == (1.0, 1.0, 1.0)
    cov, noise = timing_parameters(model)
    assert cov is model.covariances_ and torch.equal(noise, model.obs_noise_)


def scaled_copy(model, reg_scale, noise_scale):
    """The model with timing scales set, and a copy whose own covariances and noise are
    that timing model (scales 1): the reference."""
    model = copy.deepcopy(model)
    model.timing_reg_scale_, model.timing_noise_scale_ = reg_scale, noise_scale
    ref = copy.deepcopy(model)
    cov, noise = timing_parameters(model)
    ref.covariances_.copy_(cov)
    ref.obs_noise_.copy_(noise)
    ref.timing_reg_scale_, ref.timing_noise_scale_ = 1.0, 1.0
    return model, ref


def observations(demos, i=1, fraction=0.6, n=8):
    t, y = demos.times[i], demos.trajectories[i][:, demos.observed]
    idx = torch.linspace(0, round(fraction * (t.shape[0] - 1)), n).round().long()
    return t[idx] + 0.3, y[idx]


def test_estimation_scores_the_timing_model_and_conditions_the_model():
    demos = two_task_demos()
    base = tp.InteractionProMP(n_components=2, n_basis=6, random_state=0, reg_covar=1e-1,
                               obs_noise=1e-3).fit(demos)
    model, ref = scaled_copy(base, 0.05, 0.5)
    t, y = observations(demos)
    grid = {"speed_factors": torch.linspace(0.8, 1.3, 6), "offsets": [0.1, 0.2, 0.3, 0.4]}
    est, est_ref = (estimate_phase(m, t, y, refine=False, **grid) for m in (model, ref))
    torch.testing.assert_close(est.component_log_likelihood, est_ref.component_log_likelihood)
    assert (est.alpha, est.t0, est.component) == (est_ref.alpha, est_ref.t0, est_ref.component)
    own = estimate_phase(base, t, y, refine=False, **grid)
    assert not torch.allclose(own.component_log_likelihood, est.component_log_likelihood)
    # online: the same grid likelihoods; the posterior conditions the model itself
    on = PhaseEstimatingOnlineConditioner(model, prune_margin=None, **grid)
    for k in range(t.shape[0]):
        on.update(float(t[k]), y[k])
    torch.testing.assert_close(on.grid_log_likelihood, est.component_log_likelihood,
                               rtol=0, atol=1e-8)
    post = model.condition(est.phases, y)                   # the model's own covariances
    torch.testing.assert_close(on.posterior().means, post.means)


def test_timing_scales_survive_a_model_file(auto_model, tmp_path):
    path = tmp_path / "m.pt"
    auto_model.save(path)
    loaded = tp.InteractionProMP.load(path)
    assert loaded.timing_scales() == auto_model.timing_scales()
    for a, b in zip(timing_parameters(loaded), timing_parameters(auto_model)):
        torch.testing.assert_close(a, b)


@pytest.mark.slow
def test_timing_on_time_warped_two_agent_demos():
    """The case that motivated the timing model (docs/notes/phase_estimation.md): on
    ``two_agent`` (held-out seed 1, non-uniform time warps) the model's own likelihood
    reads half-observed movements about twice as slow as they are; the timing model
    chosen by the fit does not."""
    train = tp.sim.two_agent(seed=1, split="train")
    test = tp.sim.two_agent(seed=1, split="test")
    model = tp.InteractionProMP(n_components=4, n_basis=20).fit(train)
    assert model.selection_.timing_reg < model.reg_covar_
    obs, errs = list(test.observed), {"chosen": [], "own": []}
    chosen = model.timing_scales()[:2]
    # the default grid's range at about half its resolution in each direction (the grid
    # costs 3.4 s per estimate with these 12 observed DoFs; refinement as by default)
    speeds, dur = np.geomspace(0.5, 2.0, 15).tolist(), float(model.duration_)
    for i in range(0, len(test), 7):
        t, y = test.times[i], test.trajectories[i]
        seen = torch.nonzero(t <= 0.5 * float(t[-1])).squeeze(-1)
        idx = seen[torch.linspace(0, len(seen) - 1, 15).long()]
        offsets = (float(t[idx][0]) + dur * np.linspace(-0.5, 0.1, 16)).tolist()
        for name, scales, tau in (("chosen", chosen, 1.0), ("own", (1.0, 1.0), 1.0),
                                  ("default", chosen, "auto")):
            model.timing_reg_scale_, model.timing_noise_scale_ = scales
            est = estimate_phase(model, t[idx], y[idx][:, obs], temperature=tau,
                                 speed_factors=speeds, offsets=offsets)
            errs.setdefault(name, []).append(
                abs(est.alpha * float(model.duration_) / float(t[-1]) - 1))
    assert np.median(errs["chosen"]) < 0.5 < np.median(errs["own"])
    # the calibrated temperature (docs/notes/phase_estimation.md: 0.02 on this seed) reads them better still
    assert model.timing_temperature_ <= 0.1
    assert np.median(errs["default"]) < np.median(errs["chosen"])
