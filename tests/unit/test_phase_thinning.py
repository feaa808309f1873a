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
    timing_entries,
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


def timing_rows(times, values, spacing):
    """The rows of :func:`timing_entries` (for streams whose rows are observed whole)."""
    return timing_entries(times, values, spacing)[0]


def test_entries_one_per_dof_and_bin_in_time_order():
    t = torch.tensor([0.35, 0.0, 0.05, 0.1, 0.12, 0.29, 0.3, 0.31], dtype=torch.float64)
    v = torch.ones(8, 2, dtype=torch.float64)
    v[2] = math.nan                                   # unobserved: takes no bin
    v[3, 0] = math.nan                                # DoF 1 only: DoF 0 of that bin is row 4
    rows, keep = timing_entries(t, v, 0.1)
    # bins of 0.1 s: 0.0 | 0.1, 0.12 | 0.29 | 0.3, 0.31 | 0.35 (the first of each DoF)
    assert rows.tolist() == [1, 3, 4, 5, 6]
    assert keep.tolist() == [[True, True], [False, True], [True, False], [True, True],
                             [True, True]]
    rows, keep = timing_entries(t, v, None)
    assert rows.tolist() == [1, 3, 4, 5, 6, 7, 0] and keep.sum() == 13
    assert timing_rows(t[:1], v[:1], 0.1).tolist() == [0]


def test_sensors_that_see_different_dofs_keep_every_dof(handover):
    """Two merged streams, one seeing DoF 0 and one the others 5 ms later: every bin keeps
    an observation of each DoF (a bin's first *row* would hold DoF 0 only)."""
    model, test = handover
    t, v, _ = resampled(test, 9, 60)
    ta, tb = t, t + 0.005
    va, vb = v.clone(), v.clone()
    va[:, 1:] = math.nan
    vb[:, 0] = math.nan
    tt, vv = torch.cat([ta, tb]), torch.cat([va, vb])
    rows, keep = timing_entries(tt - tt[0], vv, 0.05)
    assert keep.sum(0).min() > 0.8 * keep.sum(0).max()
    merged = tp.estimate_phase(model, tt, vv, timing_spacing=0.05)
    whole = tp.estimate_phase(model, t, v, timing_spacing=0.05)
    assert merged.component == whole.component
    assert merged.alpha == pytest.approx(whole.alpha, rel=0.05)
    on = PhaseEstimatingOnlineConditioner(model, speed_factors=np.geomspace(0.6, 1.6, 7),
                                          n_offsets=7, timing_spacing=0.05)
    order = torch.argsort(tt, stable=True)
    for k in order.tolist():
        on.update(float(tt[k]), vv[k])
    batch = tp.estimate_phase(model, tt, vv, refine=False, timing_spacing=0.05,
                              speed_factors=np.geomspace(0.6, 1.6, 7), n_offsets=7)
    assert on.n_timing_observations == rows.numel()
    torch.testing.assert_close(on.phase_estimate.component_probs, batch.component_probs)


def test_spacing_and_calibration_density_agree():
    assert resolve_spacing("auto", 2.8) == pytest.approx(0.1)
    assert resolve_spacing("auto", 2.8, 0.5) == pytest.approx(0.05)   # the default grid's
    assert resolve_spacing(None, 2.8) is None
    assert resolve_spacing(0.05, 2.8) == 0.05
    # the temperature is calibrated on the density the estimator thins to
    assert (timing_calibration.N_POINTS - 1) / timing_calibration.PREFIX == \
        CALIBRATION_SAMPLES_PER_DURATION
    for ok in (np.float32(0.05), np.int64(1), torch.tensor(0.05), 1):
        assert resolve_spacing(ok, 2.8) == pytest.approx(float(ok))
    for bad, err in (("fast", ValueError), (0, ValueError), (-1.0, ValueError),
                     (math.nan, ValueError), (math.inf, ValueError), (True, TypeError),
                     ([0.1], TypeError), (5e-324, ValueError), (10**400, ValueError),
                     (np.bool_(True), TypeError), (torch.tensor([0.1]), TypeError)):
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
    P = v.shape[1]
    assert f"reads {rows.numel() * P} of {200 * P} observed entries" in caplog.text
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
    """Time stamps in minutes put many densely sampled observations in a sliver of the
    movement: a warning asks about the units, on any grid. In seconds nothing is said, nor
    for a short window of a 240 Hz stream, nor for a few samples."""
    model, test = handover
    t, v, _ = resampled(test, 0, 120)                                         # 100 Hz
    with caplog.at_level(logging.WARNING, logger="torchpromp.model.phase_estimation"):
        tp.estimate_phase(model, t, v, refine=False)
        window = t[0] + torch.arange(10, dtype=torch.float64) / 240           # 240 Hz
        tp.estimate_phase(model, window, v[:10], refine=False)
        tp.estimate_phase(model, t[:4] / 60, v[:4], refine=False)            # 4 rows: too few
        assert "span" not in caplog.text
        tp.estimate_phase(model, t / 60, v, refine=False)
        assert "120 observations span" in caplog.text and "minutes" in caplog.text
        caplog.clear()
        full = test.times[0].double()
        tp.estimate_phase(model, full / 60, test.trajectories[0][:, list(test.observed)],
                          refine=False, speed_factors=np.geomspace(0.3, 2, 15))
    assert "minutes" in caplog.text


@pytest.fixture
def slow_clock(monkeypatch):
    """A clock on which each timing update of the streaming conditioner takes 0.2 s."""
    import itertools
    import types

    from torchpromp.model import online_phase

    ticks = itertools.count()
    monkeypatch.setattr(online_phase, "time",
                        types.SimpleNamespace(perf_counter=lambda: 0.2 * next(ticks)))


LAG_GRID = {"speed_factors": [0.9, 1.0, 1.1], "n_offsets": 3}


def test_online_says_once_when_it_cannot_keep_up(handover, caplog, slow_clock):
    """A live loop more than LAG_WARN_SECONDS (0.5 s) behind is logged once: at 0.2 s per
    update, 6 samples within 6 us are behind; at their own pace (seconds apart) they are
    not."""
    model, test = handover
    t, v, _ = resampled(test, 3, 6)
    with caplog.at_level(logging.WARNING, logger="torchpromp.model.online_phase"):
        on = PhaseEstimatingOnlineConditioner(model, **LAG_GRID)
        for tk, vk in zip(t, v):
            on.update(float(tk), vk)
        assert "behind" not in caplog.text
        on = PhaseEstimatingOnlineConditioner(model, timing_spacing=None, **LAG_GRID)
        for k, vk in enumerate(v):
            on.update(1e-6 * k, vk)
    assert caplog.text.count("behind the stream") == 1
    assert "dofs=[...]" in caplog.text and "worker thread" in caplog.text
    assert "coarser grid" not in caplog.text           # 3 x 3 is coarser than the advice


def test_a_pause_in_the_stream_saves_no_time_up(handover, caplog, slow_clock):
    """The lag is a live loop's queue: it drains with the stream's time but never below
    empty, so a 5 s occlusion does not hide updates that later fall behind (an audit)."""
    model, test = handover
    _, v, _ = resampled(test, 3, 8)
    with caplog.at_level(logging.WARNING, logger="torchpromp.model.online_phase"):
        on = PhaseEstimatingOnlineConditioner(model, timing_spacing=None, **LAG_GRID)
        on.update(0.0, v[0])
        for k in range(1, 8):                 # 5 s of nothing, then 0.2 s per 1 ms sample
            on.update(5.0 + 1e-3 * k, v[k])
    assert caplog.text.count("behind the stream") == 1


def test_condition_points_estimate_phase_keywords_to_phase_options(handover):
    model, test = handover
    t, v, _ = resampled(test, 0, 20)
    with pytest.raises(TypeError, match=r"phase_options=\{'timing_spacing'"):
        model.condition(None, v, times=t, estimate_phase=True, timing_spacing=None)
    with pytest.raises(TypeError, match="unexpected keyword argument 'bogus'$"):
        model.condition(None, v, times=t, estimate_phase=True, bogus=1)
    post = model.condition(None, v, times=t, estimate_phase=True,
                           phase_options={"timing_spacing": None})
    assert post.phase_estimate.phases.shape == (20,)


def test_a_slow_first_update_is_said_as_such(caplog):
    """A probe read "behind the stream at 0 s after its first observation"."""
    from torchpromp.model.stream_checks import LagMonitor

    with caplog.at_level(logging.WARNING, logger="torchpromp.model.online_phase"):
        LagMonitor().add(1.2, 10.0, 0.0, (15, 17), 1020)
        late = LagMonitor()
        late.add(0.3, 10.0, 0.0, (15, 17), 1020)
        late.add(0.4, 10.1, 0.1, (15, 17), 1020)
    first, second = [r.getMessage() for r in caplog.records]
    assert "1.2 s behind the stream by its first update alone" in first
    assert "n_offsets=9: 3.1x fewer candidates" in first        # 255 against 81
    assert "0.6 s behind the stream 0.1 s after its first observation" in second
