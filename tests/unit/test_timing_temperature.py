"""The likelihood temperature of phase estimation (``timing_temperature_``): the tempered
timing posterior, its choice on held-out demos, and where it is kept or passed on."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.core.phase import candidate_phases, speed_log_prior
from torchpromp.model.phase_estimation import estimate_phase
from torchpromp.model.timing_calibration import (
    TEMPERATURE_GRID,
    calibrate_temperature,
    timing_score,
)
from torchpromp.pipeline.crossval import fit_subsets
from torchpromp.sim.recording import time_warp

pytestmark = pytest.mark.usefixtures("one_thread")
F64 = torch.float64


def interaction_demos(warp: float, n: int = 14, seed: int = 0) -> tp.Demonstrations:
    """One task, a 3-DoF human and a 2-DoF robot driven by it, durations 2 s x exp(N(0,
    0.15^2)) at 30 Hz; ``warp`` > 0 plays each demo through a random smooth time warp of that
    strength (``tp.sim``'s), 0 at a uniform speed."""
    rng = np.random.default_rng(seed)
    trajs, times = [], []
    for _ in range(n):
        T = 2.0 * math.exp(rng.normal(0.0, 0.15))
        t = np.arange(0.0, T, 1.0 / 30.0)
        u = t / t[-1]
        z = time_warp(rng, warp)(u) if warp > 0 else u
        a, b = rng.normal(1.0, 0.15, 2)
        h = np.stack([a * np.sin(np.pi * z), b * z ** 2, a * np.sin(2 * np.pi * z) * 0.5], 1)
        r = np.stack([0.8 * a * np.cos(np.pi * z), (a + b) * z], 1)
        y = np.concatenate([h, r], 1) + 0.005 * rng.standard_normal((t.size, 5))
        trajs.append(torch.tensor(y, dtype=F64))
        times.append(torch.tensor(t, dtype=F64))
    return tp.Demonstrations(trajs, times, observed=[0, 1, 2])


@pytest.fixture(scope="module")
def uniform_model():
    demos = interaction_demos(0.0)
    return tp.InteractionProMP(n_components=1, n_basis=10).fit(demos), demos


def test_timing_score_equals_a_dense_reference():
    rng = np.random.default_rng(1)
    ll = rng.normal(0.0, 30.0, 25)
    taus = (1.0, 0.3, 0.01)
    got = timing_score(torch.tensor(ll), 12, taus).numpy()
    for i, tau in enumerate(taus):
        lp = tau * ll - np.log(np.exp(tau * ll - (tau * ll).max()).sum()) - (tau * ll).max()
        assert got[i] == pytest.approx(lp[12], abs=1e-10)


def test_the_temperature_tempers_the_timing_and_not_the_recognition():
    demos = tp.sim.handover(seed=0)
    model = tp.InteractionProMP(n_components=3, n_basis=10, reg_covar=1e-2,
                                obs_noise=1e-3).fit(demos)
    assert model.timing_temperature_ == 1.0                  # numeric values: not chosen
    y, t = demos.trajectories[0], demos.times[0]
    idx = torch.arange(0, y.shape[0] // 2, 4)
    values = y[idx][:, model.observed]
    plain = estimate_phase(model, t[idx], values, refine=False, temperature=1.0)
    for tau in (0.3, 0.02):
        est = estimate_phase(model, t[idx], values, refine=False, temperature=tau)
        assert est.temperature == tau
        torch.testing.assert_close(est.component_probs, plain.component_probs)
        C = est.component
        # the MAP of p(c) p(y* | C, c)^tau on the coarse grid, by hand
        prior = speed_log_prior(est.speed_factors, model.duration_log_std_, 0.05)
        post = tau * plain.component_log_likelihood[..., C] + prior[:, None]
        i, j = divmod(int(post.argmax()), post.shape[1])
        assert est.alpha == float(est.speed_factors[i]) and est.t0 == float(est.offsets[j])
        z = candidate_phases(t[idx], est.speed_factors[i:i + 1], est.offsets[j:j + 1],
                             float(model.duration_))[0, 0]
        torch.testing.assert_close(est.phases, z)
    # a flatter posterior: a wider speed uncertainty
    assert est.alpha_std > plain.alpha_std


def test_online_estimate_uses_the_temperature(uniform_model):
    model, demos = uniform_model
    y, t = demos.trajectories[1], demos.times[1]
    idx = torch.arange(0, y.shape[0] // 2, 3)
    online = tp.PhaseEstimatingOnlineConditioner(model, temperature=0.05)
    for i in idx.tolist():
        online.update(float(t[i]), y[i, model.observed])
    batch = estimate_phase(model, t[idx], y[idx][:, model.observed], refine=False,
                           temperature=0.05)
    est = online.phase_estimate
    assert est.temperature == 0.05
    assert (est.alpha, est.t0) == pytest.approx((batch.alpha, batch.t0), abs=1e-12)


def test_calibration_keeps_a_well_specified_likelihood_and_tempers_a_warped_one(
        uniform_model):
    model, _ = uniform_model
    sel = model.selection_
    assert set(sel.temperature_scores) == set(TEMPERATURE_GRID)
    best = max(sel.temperature_scores.values())
    assert sel.temperature_scores[model.timing_temperature_] == best
    assert model.timing_temperature_ >= 0.5                   # uniform speeds: near 1
    warped = interaction_demos(0.5)
    w_model = tp.InteractionProMP(n_components=1, n_basis=10).fit(warped)
    assert w_model.timing_temperature_ <= 0.2                 # within-demo warps: tempered
    # the choice is that of calibrate_temperature, deterministic
    again = calibrate_temperature(w_model, warped)
    assert again.temperature == w_model.timing_temperature_ and again.n_queries == 14
    assert again.scores == w_model.selection_.temperature_scores
    # and it does not depend on the order of the demos
    perm = list(np.random.default_rng(0).permutation(len(warped)))
    shuffled = warped[perm]
    s_model = tp.InteractionProMP(n_components=1, n_basis=10).fit(shuffled)
    assert s_model.timing_temperature_ == w_model.timing_temperature_
    for tau, score in s_model.selection_.temperature_scores.items():
        assert score == pytest.approx(again.scores[tau], rel=1e-6, abs=1e-8)


def test_many_demos_are_scored_by_the_fit_itself(monkeypatch, uniform_model):
    """Above FOLD_FIT_LIMIT demos no fold is refitted (bounded cost at scale): the score is
    the mean held-out score of the queried demos under the model itself."""
    import torchpromp.model.timing_calibration as tc

    model, demos = uniform_model
    monkeypatch.setattr(tc, "FOLD_FIT_LIMIT", 5)
    monkeypatch.setattr(tc, "MAX_QUERIES", 6)
    fits = []
    monkeypatch.setattr(type(model), "fit", lambda self, *a, **k: fits.append(1))
    got = calibrate_temperature(model, demos)
    assert fits == [] and got.n_queries == 6
    order = tc.demo_ranking(model.project(demos), torch.Generator().manual_seed(0),
                            model.project(demos).var(0))
    pick = torch.linspace(0, len(demos) - 1, 6, dtype=F64).round().long()
    ref = torch.stack([tc.held_out_score(model, demos.times[j], demos.trajectories[j],
                                         TEMPERATURE_GRID) for j in order[pick].tolist()])
    assert list(got.scores.values()) == pytest.approx(ref.mean(0).tolist(), abs=1e-12)


def test_the_temperature_is_saved_preset_and_fixed(tmp_path, uniform_model):
    model, demos = uniform_model
    path = tmp_path / "m.pt"
    model.save(path)
    loaded = tp.InteractionProMP.load(path)
    assert loaded.timing_scales() == model.timing_scales()
    loaded.timing_temperature_ = 0.2                         # as if chosen
    loaded.save(path)
    assert tp.InteractionProMP.load(path).timing_temperature_ == 0.2
    fixed = tp.InteractionProMP(n_components=1, n_basis=10, timing_temperature=0.3).fit(demos)
    assert fixed.timing_temperature_ == 0.3 and fixed.selection_.temperature_scores == {}
    assert fixed.get_params()["timing_temperature"] == 0.3
    # batched subset fits: every fold keeps the temperature chosen on all the demos
    fits = fit_subsets(demos, 1.0 - torch.eye(3, len(demos), dtype=F64), 1, {"n_basis": 10})
    assert all(m.timing_temperature_ == model.timing_temperature_ for m in fits.models)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, "hot", True])
def test_bad_temperatures_are_refused(uniform_model, bad):
    model, demos = uniform_model
    y, t = demos.trajectories[0], demos.times[0]
    with pytest.raises((ValueError, TypeError), match="temperature"):
        estimate_phase(model, t[:5], y[:5, model.observed], temperature=bad)
    with pytest.raises((ValueError, TypeError), match="timing_temperature"):
        tp.InteractionProMP(timing_temperature=bad)
