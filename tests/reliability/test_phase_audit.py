"""Regressions of the audit of phase estimation and its streaming form (2026-12-24, eighth
session; docs/notes/reliability.md, "Fourth audit"): float32 models with long sequences and
epoch time stamps, occluded starts, streams out of order, and the checks of the timing
arguments."""

import logging
import math

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.core.compression import compress_positions, may_be_exact
from torchpromp.model.online_phase import PhaseEstimatingOnlineConditioner

EPOCH = 1.7e9       # Unix time stamps [s]: float32 spacing there is 128 s


def two_tasks(seed=0):
    """Two tasks of 2 s and 3 s (4 demos each, 50 Hz): one observed and one inferred DoF."""
    rng = np.random.default_rng(seed)
    ys, ts, labels = [], [], []
    for task, (dur, amp) in enumerate(((2.0, 1.0), (3.0, -1.0))):
        for _ in range(4):
            d = dur * rng.uniform(0.9, 1.1)
            t = np.arange(0, d, 0.02)
            s = np.clip(t / d, 0, 1)
            h = amp * (10 * s**3 - 15 * s**4 + 6 * s**5) + rng.normal(0, 0.01, t.size)
            ys.append(np.stack([h, 0.5 * h + rng.normal(0, 0.01, t.size)], 1))
            ts.append(t)
            labels.append(task)
    return tp.Demonstrations(ys, times=ts, dof_names=["h", "r"], observed=["h"],
                             labels=labels)


@pytest.fixture(scope="module")
def models(one_thread):
    demos = two_tasks()
    m = tp.InteractionProMP(n_components=2, n_basis=8, random_state=0).fit(demos)
    m32 = tp.InteractionProMP(n_components=2, n_basis=8, random_state=0).fit(demos)
    return demos, m, m32.to(torch.float32)


def first_half(demos, i=0, n=18):
    t, y = demos.times[i], demos.trajectories[i][:, :1]
    idx = torch.linspace(0, len(t) // 2, n).round().long()
    return t[idx], y[idx]


def test_float32_long_sequences_are_compressed_and_agree_with_float64(models):
    """Ordinary noise is not treated as possibly exact in float32 (the full n x n form of
    1000 samples took 35 s, of 3000 more than 10 min); the compression runs in float64."""
    demos, m, m32 = models
    var = torch.tensor([1e-4], dtype=torch.float32)
    assert not may_be_exact(var, 1.0)                    # 1e-4 of the prior: compress
    assert may_be_exact(torch.tensor([1e-12], dtype=torch.float32), 1.0)
    phi = torch.rand(50, 8, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    y = torch.randn(50, 1, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    mask = torch.ones(50, 1, dtype=torch.bool)
    ref = compress_positions(phi, y, mask, var.double())
    out = compress_positions(phi.float(), y.float(), mask, var)
    for a, b in zip(out, ref):
        assert a.dtype == torch.float32
        torch.testing.assert_close(a, b.float(), rtol=1e-5, atol=1e-5)
    t = torch.linspace(0, 1.2, 600, dtype=torch.float64)
    v = torch.as_tensor(np.interp(t, demos.times[0], demos.trajectories[0][:, 0]))[:, None]
    e64, e32 = tp.estimate_phase(m, t, v), tp.estimate_phase(m32, t, v)
    assert e32.component == e64.component
    assert e32.alpha == pytest.approx(e64.alpha, rel=0.02)


def test_epoch_time_stamps_keep_their_precision(models, caplog):
    """Estimation runs on times relative to the first observation in float64: a float32
    model with Unix time stamps gives the estimate of the same times near 0, shifted, and
    no spurious grid-edge warning."""
    demos, m, m32 = models
    t, v = first_half(demos)
    for model in (m, m32):
        ref = tp.estimate_phase(model, t, v)
        with caplog.at_level(logging.WARNING, logger="torchpromp.model.phase_estimation"):
            est = tp.estimate_phase(model, t + EPOCH, v)
        assert not [r for r in caplog.records if "edge" in r.getMessage()]
        assert est.component == ref.component and est.alpha == ref.alpha
        assert est.t0 - EPOCH == pytest.approx(ref.t0, abs=1e-6)
        assert est.offsets.dtype == torch.float64
        torch.testing.assert_close(est.phase_at(t + EPOCH), ref.phase_at(t), rtol=0,
                                   atol=1e-6)
        on = PhaseEstimatingOnlineConditioner(model, speed_factors=np.geomspace(0.5, 2, 9),
                                              n_offsets=9)
        for tk, vk in zip(t, v):
            on.update(float(tk) + EPOCH, vk)
        batch = tp.estimate_phase(model, t + EPOCH, v, refine=False,
                                  speed_factors=np.geomspace(0.5, 2, 9), n_offsets=9)
        assert on.component == batch.component
        assert on.phase_estimate.t0 == pytest.approx(batch.t0, abs=1e-6)


def test_an_occluded_start_sets_no_grid(models):
    """Rows with every DoF missing (NaN) before the movement carry no timing: the grid and
    the start-time prior are those of the first observed row, in batch and online."""
    demos, m, _ = models
    t, v = first_half(demos)
    ref = tp.estimate_phase(m, t, v)
    lead = torch.arange(-2.0, 0.0, 0.1, dtype=torch.float64)
    nan = torch.full((len(lead), 1), math.nan, dtype=torch.float64)
    est = tp.estimate_phase(m, torch.cat([lead, t]), torch.cat([nan, v]))
    assert (est.alpha, est.t0, est.component) == (ref.alpha, ref.t0, ref.component)
    grid = {"speed_factors": np.geomspace(0.5, 2, 9), "n_offsets": 9}
    a, b = (PhaseEstimatingOnlineConditioner(m, **grid) for _ in range(2))
    for tk in lead:
        a.update(float(tk), [math.nan])
    assert a.n_observations == 0
    for tk, vk in zip(t, v):
        a.update(float(tk), vk)
        b.update(float(tk), vk)
    assert torch.equal(a.grid_log_likelihood, b.grid_log_likelihood)


def test_a_stream_out_of_order_is_refused(models):
    demos, m, _ = models
    t, v = first_half(demos)
    for spacing in (None, "auto"):
        on = PhaseEstimatingOnlineConditioner(m, speed_factors=[1.0], n_offsets=3,
                                              timing_spacing=spacing)
        on.update(float(t[3]), v[3])
        before = on.grid_log_likelihood.clone()
        with pytest.raises(ValueError, match="time order"):
            on.update(float(t[0]), v[0])
        on.update(float(t[3]), v[3])                       # the same time again is allowed
        assert on.n_observations == 2
        # read by the timing only without thinning (the same time bin otherwise)
        assert on.n_timing_observations == (2 if spacing is None else 1)
        assert torch.equal(on.grid_log_likelihood, before) == (spacing is not None)


@pytest.mark.parametrize("bad", [None, 1 + 2j, "0.1", torch.tensor([0.1, 0.2]),
                                 np.array([0.1, 0.2])])
def test_online_time_must_be_one_real_number(models, bad):
    on = PhaseEstimatingOnlineConditioner(models[1], speed_factors=[1.0], n_offsets=3)
    with pytest.raises(TypeError, match="update: time"):
        on.update(bad, [0.0])
    assert on.n_observations == 0


def test_timing_arguments_are_checked_or_read_as_numbers(models):
    demos, m, _ = models
    t, v = first_half(demos)
    ref = tp.estimate_phase(m, t, v, speed_prior_std=0.1, temperature=0.5)
    for kw in ({"speed_prior_std": np.float32(0.1), "temperature": np.float64(0.5)},
               {"speed_prior_std": torch.tensor(0.1), "temperature": torch.tensor(0.5)}):
        est = tp.estimate_phase(m, t, v, **kw)
        assert (est.alpha, est.t0) == pytest.approx((ref.alpha, ref.t0))
    for kw, err, match in (({"max_bytes": math.nan}, TypeError, "max_bytes"),
                           ({"max_bytes": "big"}, TypeError, "max_bytes"),
                           ({"max_bytes": 0}, ValueError, "max_bytes"),
                           ({"refine": "yes"}, TypeError, "refine"),
                           ({"speed_factors": [True, True]}, TypeError, "booleans"),
                           ({"temperature": np.bool_(True)}, ValueError, "temperature")):
        with pytest.raises(err, match=match):
            tp.estimate_phase(m, t, v, **kw)
    with pytest.raises(TypeError, match="fitted torchpromp.InteractionProMP"):
        tp.estimate_phase(None, t, v)
    with pytest.raises(TypeError, match="estimate_phase must be True or False"):
        m.condition(None, v, times=t, estimate_phase="no")


def test_huge_grids_give_finite_spreads(models):
    demos, m, _ = models
    t, v = first_half(demos)
    for kw in ({"speed_factors": [1.0, 1e160]}, {"offsets": [0.0, 1e160]}):
        est = tp.estimate_phase(m, t, v, **kw)
        assert math.isfinite(est.alpha_std) and math.isfinite(est.t0_std)


def test_values_far_outside_the_model_warn(models):
    demos, m, _ = models
    t, v = first_half(demos)
    with pytest.warns(UserWarning, match="far outside"):
        tp.estimate_phase(m, t, v + 1e6)


def test_a_start_after_every_observation_is_named(models, caplog):
    demos, m, _ = models
    t, v = first_half(demos)
    with caplog.at_level(logging.WARNING, logger="torchpromp.model.phase_estimation"):
        tp.estimate_phase(m, t, v, offsets=[float(t[-1]) + 1.0])
    assert any("after every observation" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="torchpromp.model.phase_estimation"):
        tp.estimate_phase(m, t, v)
    assert not any("after every observation" in r.getMessage() for r in caplog.records)


def test_speed_fields_damaged_in_memory_are_named_and_never_saved(models, tmp_path):
    import copy
    demos, m, _ = models
    t, v = first_half(demos)
    for means, stds, match in (([0.0], [0.1, 0.1], "speed_log_means_"),
                               ([0.0, 0.0], [0.1], "speed_log_stds_"),
                               ([0.0, 0.0], [0.0, 0.1], "speed_log_stds_")):
        bad = copy.deepcopy(m)
        bad.speed_log_means_, bad.speed_log_stds_ = means, stds
        with pytest.raises(ValueError, match=match):
            tp.estimate_phase(bad, t, v)
        with pytest.raises(ValueError, match=match):
            bad.save(tmp_path / "bad.pt")
        assert not (tmp_path / "bad.pt").exists()
    half = copy.deepcopy(m)
    half.speed_log_means_ = None                          # the stds alone
    with pytest.raises(ValueError, match="go together"):
        half.save(tmp_path / "half.pt")
    ok = copy.deepcopy(m)
    ok.speed_log_means_ = torch.tensor(m.speed_log_means_, dtype=torch.float64)  # as numbers
    ok.save(tmp_path / "ok.pt")
    assert tp.InteractionProMP.load(tmp_path / "ok.pt").speed_log_means_ == m.speed_log_means_
