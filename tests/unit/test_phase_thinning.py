"""The timing likelihood reads at most one observation per time bin
(``core/phase_thinning``): the estimate no longer drifts with the sampling rate, the online
estimator keeps the rows the batch one keeps, and the arguments are checked."""

import logging
import math

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.core.phase_thinning import (
    CALIBRATION_SAMPLES_PER_DURATION,
    resolve_spacing,
    thinned_noise,
    timing_rows,
)
from torchpromp.model import timing_calibration
from torchpromp.model.online_phase import PhaseEstimatingOnlineConditioner


@pytest.fixture(scope="module")
def handover(one_thread):
    """``handover_realistic`` seed 1 (3 tasks, 28 demos) and its test split."""
    train = tp.sim.handover_realistic(seed=1, split="train")
    test = tp.sim.handover_realistic(seed=1, split="test")
    model = tp.InteractionProMP(n_components=3, n_basis=20).fit(train)
    return model, test


def resampled(test, i, n, fraction=0.5):
    """The first ``fraction`` of test demo i at n evenly spaced times (linear
    interpolation of its recorded samples): ``(times (n,), values (n, P), duration)``."""
    y, t = test.trajectories[i].double(), test.times[i].double()
    T = float(t[-1] - t[0])
    tq = t[0] + torch.linspace(0, fraction * T, n, dtype=torch.float64)
    v = torch.stack([torch.from_numpy(np.interp(tq.numpy(), t.numpy(), y[:, d].numpy()))
                     for d in test.observed], -1)
    return tq, v, T


def test_rows_one_per_bin_in_time_order_skipping_unobserved():
    t = torch.tensor([0.35, 0.0, 0.05, 0.1, 0.12, 0.29, 0.3, 0.31], dtype=torch.float64)
    v = torch.ones(8, 2, dtype=torch.float64)
    v[2] = math.nan                                   # unobserved: takes no bin
    v[3, 0] = math.nan                                # partly observed: read
    rows = timing_rows(t, v, 0.1)
    # bins of 0.1 s: 0.0 | 0.1, 0.12 | 0.29 | 0.3, 0.31 | 0.35 (the first of each)
    assert rows.tolist() == [1, 3, 5, 6]
    assert timing_rows(t, v, None).tolist() == [1, 3, 4, 5, 6, 7, 0]
    assert timing_rows(t[:1], v[:1], 0.1).tolist() == [0]


def test_spacing_and_calibration_density_agree():
    assert resolve_spacing("auto", 2.8) == pytest.approx(0.1)
    assert resolve_spacing("auto", 2.8, 0.5) == pytest.approx(0.05)   # the default grid's
    assert resolve_spacing(None, 2.8) is None
    assert resolve_spacing(0.05, 2.8) == 0.05
    # the temperature is calibrated on the density the estimator thins to
    assert (timing_calibration.N_POINTS - 1) / timing_calibration.PREFIX == \
        CALIBRATION_SAMPLES_PER_DURATION
    for bad, err in (("fast", ValueError), (0, ValueError), (-1.0, ValueError),
                     (math.nan, ValueError), (math.inf, ValueError), (True, TypeError),
                     ([0.1], TypeError)):
        with pytest.raises(err, match="timing_spacing"):
            resolve_spacing(bad, 2.8)


def test_dense_sampling_does_not_drift_the_estimate(handover):
    """1000 samples of the same half movement: without thinning the speed reads 6-17 %
    slow (the correlated errors of many samples outweigh the prior); thinned it stays
    with the 30-sample estimate, and the phases cover every observation."""
    model, test = handover
    D = float(model.duration_)
    for i in (3, 15):
        t30, v30, T = resampled(test, i, 30)
        t, v, _ = resampled(test, i, 1000)
        sparse = tp.estimate_phase(model, t30, v30).alpha * D / T
        dense = tp.estimate_phase(model, t, v)
        whole = tp.estimate_phase(model, t, v, timing_spacing=None).alpha * D / T
        assert abs(dense.alpha * D / T - sparse) < 0.025
        assert abs(whole - 1) > 0.05 and abs(dense.alpha * D / T - 1) < abs(whole - 1) / 2
        assert dense.phases.shape == (1000,)


def test_the_estimate_is_that_of_the_kept_rows(handover, caplog):
    model, test = handover
    t, v, _ = resampled(test, 0, 200)
    rows = timing_rows(t - t[0], v, resolve_spacing("auto", float(model.duration_), 0.5))
    assert 20 <= rows.numel() < 60
    with caplog.at_level(logging.DEBUG, logger="torchpromp.model.phase_estimation"):
        est = tp.estimate_phase(model, t, v)
    assert f"reads {rows.numel()} of 200 observations" in caplog.text
    sub = tp.estimate_phase(model, t[rows], v[rows], timing_spacing=None)
    assert (est.alpha, est.t0, est.component) == (sub.alpha, sub.t0, sub.component)
    torch.testing.assert_close(est.component_probs, sub.component_probs)
    torch.testing.assert_close(est.phases[rows], sub.phases)
    # a sparse stream is read whole: the same numbers as without thinning
    a = tp.estimate_phase(model, t[rows], v[rows])
    assert (a.alpha, a.t0) == (sub.alpha, sub.t0)


def test_whole_sequence_noise_is_reduced_to_the_kept_rows(handover):
    model, test = handover
    t, v, _ = resampled(test, 3, 120)
    P = v.shape[1]
    per_dof = torch.linspace(1e-4, 3e-4, P, dtype=torch.float64)
    whole = torch.diag(per_dof.repeat(120))
    a = tp.estimate_phase(model, t, v, noise=per_dof, refine=False)
    b = tp.estimate_phase(model, t, v, noise=whole, refine=False)
    assert (a.alpha, a.t0) == (b.alpha, b.t0)
    torch.testing.assert_close(a.component_probs, b.component_probs)
    rows = torch.tensor([0, 2])                                     # of n = 3, P = 3
    out = thinned_noise(torch.diag(torch.arange(1.0, 10.0)), rows, 3, 3, torch.ones(3))
    assert torch.equal(torch.diagonal(out), torch.tensor([1.0, 2, 3, 7, 8, 9]))
    assert thinned_noise(0.1, rows, 3, 3, torch.ones(3)) == 0.1
    with pytest.raises(ValueError, match="noise"):
        thinned_noise(torch.eye(5), rows, 3, 3, torch.ones(3))


def test_online_keeps_the_rows_of_the_batch_estimate(handover):
    model, test = handover
    t, v, _ = resampled(test, 9, 90)
    grid = {"speed_factors": np.geomspace(0.6, 1.6, 7), "n_offsets": 7}
    on = PhaseEstimatingOnlineConditioner(model, **grid)
    for tk, vk in zip(t, v):
        on.update(float(tk), vk)
    batch = tp.estimate_phase(model, t, v, refine=False, **grid)
    rows = timing_rows(t - t[0], v, resolve_spacing("auto", float(model.duration_), 0.6))
    assert on.n_observations == 90 and on.n_timing_observations == rows.numel() < 90
    est = on.phase_estimate
    assert (est.alpha, est.component) == (batch.alpha, batch.component)
    assert est.t0 == pytest.approx(batch.t0, abs=1e-9)
    torch.testing.assert_close(est.component_probs, batch.component_probs)
    # every observation is conditioned on for the prediction
    post = on.posterior()
    assert post.phase_estimate.phases.shape == (90,)
    with pytest.raises(ValueError, match="timing_spacing"):
        PhaseEstimatingOnlineConditioner(model, timing_spacing=-1.0, **grid)
    with pytest.raises(ValueError, match="timing_spacing"):
        tp.estimate_phase(model, t, v, timing_spacing="every")


def test_time_stamps_in_minutes_are_named(handover, caplog):
    """Time stamps in minutes put many observations in a sliver of the movement: a warning
    asks about the units; in seconds nothing is said, nor for a few close samples."""
    model, test = handover
    t, v, _ = resampled(test, 0, 40)
    with caplog.at_level(logging.WARNING, logger="torchpromp.model.phase_estimation"):
        tp.estimate_phase(model, t, v, refine=False)
        assert "span" not in caplog.text
        tp.estimate_phase(model, t[:4] * 0.01, v[:4], refine=False)    # 4 rows: too few
        assert "span" not in caplog.text
        tp.estimate_phase(model, t / 60, v, refine=False)
    assert "40 observations span" in caplog.text and "minutes" in caplog.text
