"""Phase (speed) estimation: batch (core.phase, model.phase_estimation) and online."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import torchpromp as tp
from torchpromp import sim
from torchpromp.core.phase import (
    MIN_SPEED_LOG_STD,
    candidate_phases,
    check_grid,
    component_speed_log_prior,
    default_speed_factors,
    duration_log_stats,
    duration_log_std,
    offset_log_prior,
    refine_grid,
    speed_log_prior,
)
from torchpromp.model.online_phase import PhaseEstimatingOnlineConditioner
from torchpromp.model.phase_estimation import (
    condition_with_phase,
    estimate_phase,
    resolve_component_speeds,
    resolve_speed_prior,
)

pytestmark = pytest.mark.usefixtures("one_thread")

OFFSET = 0.6        # the unknown start time of the replayed movements [s]


def reach_demos(seed=0, n_per_task=6, rate=50.0):
    """Two reaching tasks, a 2-DoF human (min-jerk, no timing warp: each demo's phase is
    exactly t / duration) and a 2-DoF robot; durations 2-3 s. Returns Demonstrations."""
    rng = np.random.default_rng(seed)
    goals = np.array([[0.6, 0.3], [0.4, -0.35]])
    trajs, times, labels = [], [], []
    for task in range(2):
        for _ in range(n_per_task):
            dur = rng.uniform(2.0, 3.0)
            t = np.linspace(0.0, dur, round(dur * rate) + 1)
            z = t / dur
            s = 10 * z ** 3 - 15 * z ** 4 + 6 * z ** 5
            g = goals[task] + 0.03 * rng.normal(size=2)
            human = s[:, None] * g + 0.1 * np.sin(np.pi * z)[:, None] * [1.0, -0.5]
            robot = np.stack([s * (1.0 + g[0]), s * (g[1] - 0.5) + 0.2 * np.sin(np.pi * z)], 1)
            y = np.concatenate([human, robot], 1) + 0.001 * rng.normal(size=(t.size, 4))
            trajs.append(y)
            times.append(t)
            labels.append(task)
    return tp.Demonstrations(trajs, times, dof_names=["hx", "hy", "r1", "r2"],
                             observed=["hx", "hy"], labels=labels)


@pytest.fixture(scope="module")
def setup(one_thread):
    demos = reach_demos()
    test_ids = [0, 6]
    train = demos[[i for i in range(len(demos)) if i not in test_ids]]
    model = tp.InteractionProMP(n_components=2, n_basis=10, reg_covar=1e-2, obs_noise=1e-3,
                                n_init=1).fit(train)
    return model, demos, test_ids


def replay(demos, i, rate, n_obs=25, fraction=1.0):
    """Demo i played ``rate`` times as long, starting at OFFSET: (times, human values)."""
    s = sim.time_scale(demos[[i]], 1.0 / rate)
    t = s.times[0] + OFFSET
    y = s.trajectories[0][:, demos.observed]
    last = max(1, round(fraction * (t.shape[0] - 1)))
    idx = torch.linspace(0, last, n_obs).round().long()
    return t[idx], y[idx]


@pytest.mark.parametrize("rate", [0.75, 1.0, 1.25])
def test_recovers_known_speed_and_offset(setup, rate):
    """The likelihood alone (flat prior) recovers the factor within 5 %; the default learned
    prior within 6 % (it shrinks towards the demos' speeds; see the next test)."""
    model, demos, test_ids = setup
    for i in test_ids:
        t, y = replay(demos, i, rate)
        truth = rate * float(demos.durations[i]) / float(model.duration_)
        auto = estimate_phase(model, t, y)
        assert abs(auto.alpha / truth - 1) < 0.06, (i, auto.alpha, truth)
        est = estimate_phase(model, t, y, speed_prior_std=None)
        truth = rate * float(demos.durations[i]) / float(model.duration_)
        assert abs(est.alpha / truth - 1) < 0.05, (i, est.alpha, truth)
        assert abs(est.t0 - OFFSET) < 0.05 * float(model.duration_), (i, est.t0)
        # the truth lies within 3 posterior standard deviations
        assert abs(est.alpha_mean - truth) < 3 * est.alpha_std + 0.01
        assert est.phases.shape == t.shape
        z = ((t - est.t0) / (est.alpha * est.duration)).clamp(0, 1)
        torch.testing.assert_close(est.phases, z, rtol=0, atol=1e-12)


def test_batched_grid_equals_loop_over_candidates(setup):
    model, demos, _ = setup
    t, y = replay(demos, 0, 1.25, n_obs=8, fraction=0.6)
    alphas, offsets = [0.8, 1.0, 1.3], [0.4, 0.6]
    est = estimate_phase(model, t, y, speed_factors=alphas, offsets=offsets, refine=False,
                         speed_prior_std=None)
    logw = torch.log(model.weights_)
    for a_i, a in enumerate(alphas):
        for o_i, o in enumerate(offsets):
            z = ((t - o) / (a * float(model.duration_))).clamp(0, 1)
            ll = model.condition(z, y).log_likelihood
            torch.testing.assert_close(est.component_log_likelihood[a_i, o_i], ll,
                                       rtol=0, atol=1e-10)
            assert abs(float(est.log_likelihood[a_i, o_i]) -
                       float(torch.logsumexp(ll + logw, -1))) < 1e-10
    # recognition marginalizes the (flat) timing; the timing is component C's best
    lk = torch.logsumexp(est.component_log_likelihood.reshape(-1, 2), 0) - math.log(6)
    torch.testing.assert_close(est.component_log_marginal, lk, rtol=0, atol=1e-10)
    torch.testing.assert_close(est.component_probs, torch.softmax(lk + logw, 0), rtol=0,
                               atol=1e-12)
    C = int(est.component_probs.argmax())
    i, j = divmod(int(est.component_log_likelihood[..., C].argmax()), 2)
    assert (est.alpha, est.t0, est.component) == (alphas[i], offsets[j], C)


def test_refinement_improves_on_the_coarse_grid(setup):
    model, demos, test_ids = setup
    t, y = replay(demos, test_ids[0], 1.1)
    coarse = estimate_phase(model, t, y, refine=False)
    fine = estimate_phase(model, t, y, refine=True)
    assert float(fine.log_likelihood.max()) >= float(coarse.log_likelihood.max()) - 1e-9
    assert fine.speed_factors.shape[0] == 11
    assert fine.alpha_std >= coarse.alpha_std - 1e-12       # the max rule (module notes)
    torch.testing.assert_close(fine.coarse_log_likelihood, coarse.log_likelihood)


def test_more_observations_lower_the_uncertainty(setup):
    model, demos, test_ids = setup
    few = estimate_phase(model, *replay(demos, test_ids[1], 1.0, n_obs=3, fraction=0.3))
    many = estimate_phase(model, *replay(demos, test_ids[1], 1.0, n_obs=30))
    assert many.alpha_std < few.alpha_std
    assert many.t0_std < few.t0_std


def test_condition_with_phase_attaches_the_estimate(setup):
    model, demos, test_ids = setup
    t, y = replay(demos, test_ids[1], 0.75, n_obs=10, fraction=0.5)
    post = condition_with_phase(model, t, y)
    est = post.phase_estimate
    ref = model.condition(est.phases, y)
    torch.testing.assert_close(post.probs, est.component_probs, rtol=0, atol=0)
    assert int(post.component) == est.component == int(ref.component)
    torch.testing.assert_close(post.means, ref.means, rtol=0, atol=1e-12)
    z = torch.linspace(0, 1, 20, dtype=torch.float64)
    torch.testing.assert_close(post.trajectory(z).mean, ref.trajectory(z).mean,
                               rtol=0, atol=1e-12)
    assert int(post.component) == int(model.condition(
        demos.phases()[test_ids[1]], demos.trajectories[test_ids[1]][:, :2]).component)


def test_phase_at_reads_clock_times_and_time_at_inverts_it(setup):
    """``phase_at`` gives the observations' own phases at their time stamps, clips outside
    the movement, and ``time_at`` maps phases back to clock times."""
    model, demos, test_ids = setup
    t, y = replay(demos, test_ids[0], 1.25, n_obs=12, fraction=0.6)
    est = estimate_phase(model, t, y)
    torch.testing.assert_close(est.phase_at(t), est.phases, rtol=0, atol=1e-15)
    end = est.t0 + est.alpha * est.duration
    inside = torch.linspace(est.t0, end, 7, dtype=torch.float64)
    torch.testing.assert_close(est.time_at(est.phase_at(inside)), inside, rtol=0, atol=1e-12)
    assert est.phase_at([est.t0 - 1.0, end + 1.0]).tolist() == [0.0, 1.0]
    assert float(est.time_at(1.0)) == pytest.approx(end)
    assert est.phase_at(float(t[3])).shape == (1,)
    with pytest.raises(ValueError, match="finite"):
        est.phase_at([0.0, float("nan")])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        est.time_at([0.5, 1.5])


def test_estimation_beats_the_nominal_phase_at_a_wrong_speed(setup):
    """Observing the first half of a 25 % slower movement: the estimated phases give a
    smaller robot prediction error than the nominal phases (t - t0) / T_mean."""
    model, demos, test_ids = setup
    z_out = torch.linspace(0, 1, 50, dtype=torch.float64)
    errs_est, errs_nom = [], []
    for i in test_ids:
        t, y = replay(demos, i, 1.25, n_obs=10, fraction=0.5)
        truth = demos.trajectories[i][-1, 2:]
        post = condition_with_phase(model, t, y)
        nominal = ((t - OFFSET) / float(model.duration_)).clamp(0, 1)
        errs_est.append(float((post.trajectory(z_out, [2, 3]).mean[-1] - truth).norm()))
        errs_nom.append(float((model.condition(nominal, y).trajectory(z_out, [2, 3]).mean[-1]
                               - truth).norm()))
    assert sum(errs_est) < sum(errs_nom)


def test_online_converges_to_the_batch_estimate(setup):
    model, demos, test_ids = setup
    t, y = replay(demos, test_ids[0], 1.25, n_obs=12)
    grid = {"speed_factors": torch.linspace(0.9, 1.7, 9), "offsets": [0.3, 0.45, 0.6, 0.75]}
    on = PhaseEstimatingOnlineConditioner(model, prune_margin=None, **grid)   # every pair
    torch.testing.assert_close(on.probs, model.weights_)
    for k in range(t.shape[0]):
        on.update(float(t[k]), y[k])
    batch = estimate_phase(model, t, y, refine=False, **grid)
    torch.testing.assert_close(on.grid_log_likelihood, batch.component_log_likelihood,
                               rtol=0, atol=1e-8)
    est = on.phase_estimate
    assert (est.alpha, est.t0) == (batch.alpha, batch.t0)
    assert est.alpha_std == pytest.approx(batch.alpha_std, abs=1e-9)
    post = condition_with_phase(model, t, y, refine=False, **grid)
    torch.testing.assert_close(on.probs, post.probs, rtol=0, atol=1e-9)
    torch.testing.assert_close(on.mean(), post.trajectory(on.phase_out, [2, 3]).mean,
                               rtol=0, atol=1e-9)
    assert on.n_observations == 12 and on.component == int(post.component)
    assert on.n_active == 9 * 4 * model.n_components


def test_online_pruning_drops_only_negligible_candidates(setup):
    """The default prune_margin stops updating the candidate-component pairs that are 30
    nats below the best in recognition and timing alike: the kept ones read the batch
    estimator's log-likelihoods, the estimate and the prediction do not move, and the
    number updated falls as the movement is seen."""
    model, demos, test_ids = setup
    t, y = replay(demos, test_ids[0], 1.25, n_obs=25)
    grid = {"speed_factors": torch.linspace(0.6, 2.0, 15),
            "offsets": torch.linspace(0.0, 1.2, 13)}
    on = PhaseEstimatingOnlineConditioner(model, **grid)
    total = 15 * 13 * model.n_components
    counts = []
    for k in range(t.shape[0]):
        on.update(float(t[k]), y[k])
        counts.append(on.n_active)
    batch = estimate_phase(model, t, y, refine=False, **grid)
    kept = torch.isfinite(on.grid_log_likelihood)
    assert counts[-1] == int(kept.sum()) < total // 4 and counts == sorted(counts, reverse=True)
    torch.testing.assert_close(on.grid_log_likelihood[kept],
                               batch.component_log_likelihood[kept], rtol=0, atol=1e-8)
    # what was dropped is negligible: the batch estimate of the whole grid is that of the
    # kept pairs (recognition, timing moments, prediction)
    est = on.phase_estimate
    assert (est.alpha, est.t0, est.component) == (batch.alpha, batch.t0, batch.component)
    assert est.alpha_std == pytest.approx(batch.alpha_std, abs=1e-9)
    post = condition_with_phase(model, t, y, refine=False, **grid)
    torch.testing.assert_close(on.probs, post.probs, rtol=0, atol=1e-9)
    torch.testing.assert_close(on.mean(), post.trajectory(on.phase_out, [2, 3]).mean,
                               rtol=0, atol=1e-9)
    assert on.n_states <= on.n_active
    # the prediction at clock times: the trajectory at the estimate's phases of them
    times = torch.tensor([float(t[-1]), float(t[-1]) + 0.5])
    now = on.trajectory_at(times)
    ref = on.trajectory(est.phase_at(times))
    torch.testing.assert_close(now.mean, ref.mean)
    torch.testing.assert_close(now.std, ref.std)
    torch.testing.assert_close(on.mean(est.phase_at(times)), ref.mean)
    assert now.mean.shape == (2, len(on.out_dofs))
    with pytest.raises(RuntimeError, match="no observations"):
        PhaseEstimatingOnlineConditioner(model).trajectory_at([0.0])
    with pytest.raises(ValueError, match="prune_margin must be a positive"):
        PhaseEstimatingOnlineConditioner(model, prune_margin=0)
    with pytest.raises(TypeError, match="prune_margin must be a number"):
        PhaseEstimatingOnlineConditioner(model, prune_margin="30")


def test_online_default_offsets_follow_the_first_observation(setup):
    model, demos, test_ids = setup
    t, y = replay(demos, test_ids[1], 1.0, n_obs=6, fraction=0.4)
    on = PhaseEstimatingOnlineConditioner(model, speed_factors=[0.9, 1.0, 1.1])
    with pytest.raises(RuntimeError, match="no observations"):
        _ = on.phase_estimate
    for k in range(6):
        on.update(float(t[k]), y[k])
    # the live grid's 17 offsets (core.phase_grid.LIVE_GRID), placed as the batch's
    batch = estimate_phase(model, t, y, speed_factors=[0.9, 1.0, 1.1], refine=False,
                           n_offsets=17)
    torch.testing.assert_close(on.offsets, batch.offsets)
    on.reset()
    assert on.offsets is None and on.n_observations == 0


def test_online_default_grid_is_the_live_grid_and_equals_the_batch_on_it(setup):
    """The live default: 15 speeds over [0.5, 2] x 17 offsets (the batch estimator keeps
    29 x 51 and refines); on that grid the stream equals the batch estimator."""
    model, demos, test_ids = setup
    t, y = replay(demos, test_ids[0], 1.0, n_obs=6, fraction=0.5)
    on = PhaseEstimatingOnlineConditioner(model, prune_margin=None, timing_spacing=None)
    for k in range(6):
        on.update(float(t[k]), y[k])
    assert on.grid_log_likelihood.shape == (15, 17, model.n_components)
    torch.testing.assert_close(on.speed_factors, torch.logspace(math.log10(0.5), math.log10(2),
                                                                15, dtype=torch.float64))
    batch = estimate_phase(model, t, y, speed_factors=on.speed_factors.numpy(), n_offsets=17,
                           refine=False, timing_spacing=None)
    torch.testing.assert_close(on.grid_log_likelihood, batch.component_log_likelihood, rtol=1e-9,
                               atol=1e-7)
    assert estimate_phase(model, t, y, refine=False).log_likelihood.shape[:2] == (29, 51)


def test_online_n_offsets_makes_a_coarse_grid_around_the_first_observation(setup):
    """Live, the start time is not known before the first sample: n_offsets sets how many
    default offsets (relative to it) there are, as the README's coarse grid needs."""
    from torchpromp.core.phase import default_offsets

    model, demos, test_ids = setup
    t, y = replay(demos, test_ids[1], 1.0, n_obs=4, fraction=0.4)
    on = PhaseEstimatingOnlineConditioner(model, speed_factors=[0.9, 1.0, 1.1], n_offsets=9,
                                          prune_margin=None)
    for k in range(4):
        on.update(float(t[k]) + 40.0, y[k])                 # a clock that started earlier
    assert on.grid_log_likelihood.shape == (3, 9, model.n_components)
    torch.testing.assert_close(on.offsets, default_offsets(float(t[0]) + 40.0,
                                                           float(model.duration_), n=9))
    batch = estimate_phase(model, t + 40.0, y, speed_factors=[0.9, 1.0, 1.1], refine=False,
                           offsets=on.offsets)
    torch.testing.assert_close(on.grid_log_likelihood, batch.component_log_likelihood,
                               rtol=0, atol=1e-8)
    with pytest.raises(ValueError, match="not both"):
        PhaseEstimatingOnlineConditioner(model, offsets=[0.0, 0.1], n_offsets=3)
    with pytest.raises(ValueError, match="n_offsets"):
        PhaseEstimatingOnlineConditioner(model, n_offsets=0)
    with pytest.raises(ValueError, match="at most 10000 start times"):
        PhaseEstimatingOnlineConditioner(model, n_offsets=10**9)
    with pytest.raises(ValueError, match="more than this machine's memory"):   # 1.4 TB
        PhaseEstimatingOnlineConditioner(model, speed_factors=np.geomspace(0.5, 2, 10**4),
                                         n_offsets=10**4)
    one = PhaseEstimatingOnlineConditioner(model, speed_factors=[1.0], n_offsets=1)
    one.update(float(t[0]), y[0])
    assert one.offsets.tolist() == [float(t[0])]     # the start: the first observation


def test_online_warns_about_a_large_state(setup, caplog, monkeypatch):
    """A candidate state above ``STATE_WARN_BYTES`` is logged when the conditioner is made,
    with its size and a grid that fits; a smaller one is not."""
    from torchpromp.model import stream_checks
    model = setup[0]
    PN = len(model.observed) * model.n_basis
    nbytes = 9 * 4 * model.n_components * PN * PN * 8           # a 9 x 4 grid, float64
    grid = {"speed_factors": torch.linspace(0.9, 1.7, 9), "offsets": [0.3, 0.45, 0.6, 0.75]}
    monkeypatch.setattr(stream_checks, "STATE_WARN_BYTES", nbytes)
    with caplog.at_level("WARNING", logger="torchpromp.model.online_phase"):
        PhaseEstimatingOnlineConditioner(model, **grid)
    assert not caplog.records
    monkeypatch.setattr(stream_checks, "STATE_WARN_BYTES", nbytes - 1)
    with caplog.at_level("WARNING", logger="torchpromp.model.online_phase"):
        PhaseEstimatingOnlineConditioner(model, **grid)
    (rec,) = caplog.records
    assert "9 x 4 candidates" in rec.getMessage() and "fit in" in rec.getMessage()


def test_online_bad_input_leaves_the_state(setup):
    model = setup[0]
    on = PhaseEstimatingOnlineConditioner(model, speed_factors=[1.0], offsets=[0.0])
    on.update(0.5, [0.1, 0.0])
    before = on.grid_log_likelihood.clone()
    with pytest.raises(ValueError, match="2 numbers"):
        on.update(0.6, [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="finite"):
        on.update(math.nan, [0.1, 0.2])
    with pytest.raises(ValueError, match="finite"):
        on.update(0.6, [math.inf, 0.2])
    assert torch.equal(on.grid_log_likelihood, before) and on.n_observations == 1
    with pytest.raises(ValueError, match="non-negative"):
        PhaseEstimatingOnlineConditioner(model, noise=-1.0)


@pytest.mark.parametrize("grid, match", [([], "empty"), ([1.0, 0.0], "> 0"),
                                         ([-0.5], "> 0"), ([1.0, math.nan], "finite"),
                                         ([[1.0, 2.0]], "1-D")])
def test_bad_speed_grid(setup, grid, match):
    model, demos, _ = setup
    t, y = replay(demos, 0, 1.0, n_obs=5)
    with pytest.raises(ValueError, match=match):
        estimate_phase(model, t, y, speed_factors=grid)
    with pytest.raises(ValueError, match=match):
        PhaseEstimatingOnlineConditioner(model, speed_factors=grid)


def test_bad_observations(setup):
    model, demos, _ = setup
    t, y = replay(demos, 0, 1.0, n_obs=5)
    with pytest.raises(ValueError, match="no observations"):
        estimate_phase(model, [], y[:0])
    with pytest.raises(ValueError, match="shape"):
        estimate_phase(model, t, y[:3])
    with pytest.raises(ValueError, match="finite"):
        estimate_phase(model, torch.tensor([0.0, math.inf, 1, 2, 3]), y)
    with pytest.raises(ValueError, match="empty"):
        estimate_phase(model, t, y, offsets=[])
    with pytest.raises(TypeError, match="speed_factors"):
        estimate_phase(model, t, y, speed_factors="fast")


def test_missing_values_are_ignored(setup):
    """A NaN entry is missing: the grid equals conditioning with that entry absent."""
    model, demos, test_ids = setup
    t, y = replay(demos, test_ids[0], 1.0, n_obs=10)
    y_nan = y.clone()
    y_nan[3, 1] = math.nan
    grid = {"speed_factors": [0.9, 1.1], "offsets": [0.5, 0.6], "refine": False}
    a = estimate_phase(model, t, y_nan, **grid)
    c = estimate_phase(model, t, y, **grid)
    assert bool(torch.isfinite(a.log_likelihood).all())
    assert not torch.allclose(a.log_likelihood, c.log_likelihood)
    # the same entry dropped: observe DoF hy at the other 9 times only
    keep = [k for k in range(10) if k != 3]
    for ai, al in enumerate(grid["speed_factors"]):
        for oi, o in enumerate(grid["offsets"]):
            z = ((t - o) / (al * float(model.duration_))).clamp(0, 1)
            post = model.condition(z, y[:, :1], dofs=["hx"]).condition(
                z[keep], y[keep, 1:], dofs=["hy"])
            torch.testing.assert_close(a.component_log_likelihood[ai, oi],
                                       post.log_likelihood, rtol=0, atol=1e-8)


def test_deterministic(setup):
    model, demos, test_ids = setup
    t, y = replay(demos, test_ids[1], 1.25, n_obs=10, fraction=0.5)
    a, b = estimate_phase(model, t, y), estimate_phase(model, t, y)
    assert (a.alpha, a.t0, a.alpha_std, a.t0_std) == (b.alpha, b.t0, b.alpha_std, b.t0_std)
    assert torch.equal(a.log_likelihood, b.log_likelihood)
    assert torch.equal(t, replay(demos, test_ids[1], 1.25, n_obs=10, fraction=0.5)[0])


def test_refine_grid_spans_the_neighbours():
    g = torch.tensor([0.5, 1.0, 2.0], dtype=torch.float64)
    torch.testing.assert_close(refine_grid(g, 1, 5), torch.linspace(0.5, 2.0, 5,
                                                                     dtype=torch.float64))
    torch.testing.assert_close(refine_grid(g, 0, 3), torch.tensor([0.5, 0.75, 1.0],
                                                                   dtype=torch.float64))
    assert refine_grid(g[:1], 0).tolist() == [0.5]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-10, 10), min_size=1, max_size=6),
       st.lists(st.floats(0.1, 5), min_size=1, max_size=4),
       st.lists(st.floats(-3, 3), min_size=1, max_size=4))
def test_candidate_phases_property(times, alphas, offsets):
    t = torch.tensor(times, dtype=torch.float64)
    a = check_grid(alphas, "speed_factors", True)
    o = check_grid(offsets, "offsets", False)
    z = candidate_phases(t, a, o, 2.0)
    assert z.shape == (a.numel(), o.numel(), t.numel())
    assert bool(((z >= 0) & (z <= 1)).all())
    ref = np.clip((np.asarray(times)[None, None] - o.numpy()[None, :, None])
                  / (2.0 * a.numpy()[:, None, None]), 0, 1)
    np.testing.assert_allclose(z.numpy(), ref, rtol=0, atol=1e-12)
    assert bool((a[1:] > a[:-1]).all())


def test_speed_prior_pulls_towards_one_and_rejects_bad_values(setup):
    model, demos, test_ids = setup
    t, y = replay(demos, test_ids[0], 1.5, n_obs=4, fraction=0.3)
    flat = estimate_phase(model, t, y, refine=False, speed_prior_std=None)
    prior = estimate_phase(model, t, y, refine=False, speed_prior_std=0.05,
                           speed_prior_floor=0.0)
    assert abs(math.log(prior.alpha)) <= abs(math.log(flat.alpha))
    assert abs(math.log(prior.alpha)) < 0.15
    torch.testing.assert_close(prior.log_likelihood, flat.log_likelihood)  # data term only
    for bad in (0.0, -1.0, math.inf, "wide", True):
        with pytest.raises(ValueError, match="speed_prior_std"):
            estimate_phase(model, t, y, speed_prior_std=bad)
    for bad in (-0.1, 1.5, "x"):
        with pytest.raises(ValueError, match="speed_prior_floor"):
            estimate_phase(model, t, y, speed_prior_floor=bad)


def test_learned_speed_prior_density_and_fitted_spread(setup):
    """Component k's prior is (1 - eps) N(log a; c_k, s_k^2) + eps U(log a) (a numpy
    reference); the fit stores c_k (its demos' mean log duration relative to all demos'),
    s_k = s sqrt(1 + 1/n_k) and s, the spread of the log durations pooled within the
    components (here the two tasks, recognized with certainty)."""
    model, demos, test_ids = setup
    train = [i for i in range(len(demos)) if i not in test_ids]
    x = np.log(demos.durations[train].numpy())
    lab = demos.labels[train].numpy()
    phases = demos.phases()
    comp = {int(la): int(model.recognize(phases[i], demos.trajectories[i][:, demos.observed])
                         .argmax()) for la, i in zip(lab, train)}     # task -> component
    K = model.n_components
    m = np.array([x[lab == la].mean() for la in sorted(comp)])
    s = math.sqrt(sum(((x[lab == la] - m[j]) ** 2).sum() for j, la in enumerate(sorted(comp)))
                  / (len(x) - K))
    assert model.duration_log_std_ == pytest.approx(s, rel=1e-6)
    for j, la in enumerate(sorted(comp)):
        k = comp[la]
        n_k = int((lab == la).sum())
        assert model.speed_log_means_[k] == pytest.approx(m[j] - x.mean(), abs=1e-6)
        assert model.speed_log_stds_[k] == pytest.approx(s * math.sqrt(1 + 1 / n_k), rel=1e-6)
    a = default_speed_factors()
    eps, c = 0.05, 0.2
    la = np.log(a.numpy())
    ref = (1 - eps) * np.exp(-0.5 * ((la - c) / s) ** 2) / (s * np.sqrt(2 * np.pi)) \
        + eps / np.log(4.0)
    np.testing.assert_allclose(speed_log_prior(a, s, eps, centre=c).exp().numpy(), ref,
                               rtol=1e-12)
    both = component_speed_log_prior(a, [c, -c], [s, 2 * s], eps)
    np.testing.assert_allclose(both[:, 0].exp().numpy(), ref, rtol=1e-12)
    torch.testing.assert_close(both[:, 1], speed_log_prior(a, 2 * s, eps, centre=-c))
    assert torch.equal(speed_log_prior(a, None), torch.zeros_like(a))
    assert duration_log_std([3.0]) == MIN_SPEED_LOG_STD == duration_log_std([2.0, 2.0])


def test_duration_log_stats_against_numpy():
    """Soft responsibilities: weighted centres about the mean log duration, the pooled
    within spread over M - K degrees of freedom, predictive spreads; one component is the
    std of all the log durations with centre 0; an empty component gets centre 0 and the
    pooled spread; bad shapes are refused."""
    rng = np.random.default_rng(4)
    d = rng.uniform(1.0, 4.0, 9)
    r = rng.dirichlet(np.ones(3), 9)
    x = np.log(d)
    nk = r.sum(0)
    m = (r * x[:, None]).sum(0) / nk
    s = math.sqrt((r * (x[:, None] - m) ** 2).sum() / (9 - 3))
    c, sk, pooled = duration_log_stats(d, torch.tensor(r))
    np.testing.assert_allclose(c.numpy(), m - x.mean(), rtol=1e-12, atol=1e-14)
    assert pooled == pytest.approx(s, rel=1e-12)
    np.testing.assert_allclose(sk.numpy(), s * np.sqrt(1 + 1 / nk), rtol=1e-12)
    c1, s1, p1 = duration_log_stats(d, torch.ones(9, 1))
    assert float(s1[0]) == pytest.approx(p1 * math.sqrt(1 + 1 / 9), rel=1e-12)
    assert abs(float(c1[0])) < 1e-14 and p1 == pytest.approx(duration_log_std(d), rel=1e-12)
    r0 = np.concatenate([r[:, :2] / r[:, :2].sum(1, keepdims=True), np.zeros((9, 1))], 1)
    c0, s0, p0 = duration_log_stats(d, torch.tensor(r0))
    assert float(c0[2]) == 0.0 and float(s0[2]) == pytest.approx(p0)
    with pytest.raises(ValueError, match="responsibilities"):
        duration_log_stats(d, torch.ones(8, 2))


def test_start_time_prior_density():
    """The start-time prior is (1 - eps) N(t0; t_first, scale^2) + eps U(t0) over the
    grid's span (a numpy reference); None is flat; a bad spread is refused."""
    o = torch.linspace(-0.4, 1.6, 21, dtype=torch.float64)
    t_first, scale, eps = 0.3, 0.25, 0.05
    x = o.numpy()
    ref = (1 - eps) * np.exp(-0.5 * ((x - t_first) / scale) ** 2) / (scale * np.sqrt(
        2 * np.pi)) + eps / 2.0
    np.testing.assert_allclose(offset_log_prior(o, t_first, scale, eps).exp().numpy(), ref,
                               rtol=1e-12)
    wide = offset_log_prior(o, t_first, scale, eps, support=(-1.0, 3.0)).exp().numpy()
    np.testing.assert_allclose(wide - ref, eps / 4.0 - eps / 2.0, rtol=1e-9)
    assert torch.equal(offset_log_prior(o, t_first, None), torch.zeros_like(o))
    with pytest.raises(ValueError, match="spread"):
        offset_log_prior(o, t_first, 0.0)


@pytest.mark.parametrize("wait", [0.15, 0.3])
def test_start_after_an_idle_wait_is_found(setup, wait):
    """A recording that starts while the human still stands (``wait`` x the mean duration
    at rest, then the demo): the default grid reaches half a duration past the first
    observation and the estimated start is the movement's (within 5 % of the duration),
    where the grid of before ended at 0.1 of a duration."""
    model, demos, test_ids = setup
    D = float(model.duration_)
    for i in test_ids:
        t, y = replay(demos, i, 1.0, n_obs=25)
        before = OFFSET - wait * D + torch.linspace(0, wait * D, 6, dtype=t.dtype)[:-1]
        times = torch.cat([before, t])
        values = torch.cat([y[:1].expand(5, -1), y])
        est = estimate_phase(model, times, values)
        assert abs(est.t0 - OFFSET) < 0.05 * D, (i, wait, est.t0 - OFFSET)
        old = estimate_phase(model, times, values, offsets=float(times[0]) + D * np.linspace(
            -0.5, 0.1, 31))
        assert old.t0 == pytest.approx(float(times[0]) + 0.1 * D, rel=1e-9)   # its edge
        # the prior is the timing's, normalized over the coarse offsets, highest at the
        # first observation
        lp = est.offset_log_prior
        assert float(lp.exp().sum()) == pytest.approx(1.0, rel=1e-12)


def test_speed_spread_survives_save_and_old_files_load(setup, tmp_path):
    model = setup[0]
    model.save(tmp_path / "m.pt")
    back = tp.InteractionProMP.load(tmp_path / "m.pt")
    assert back.duration_log_std_ == model.duration_log_std_
    fresh = tp.InteractionProMP(n_components=2, n_basis=10)
    fresh.load_state_dict(model.state_dict())
    assert fresh.duration_log_std_ == model.duration_log_std_
    # a file without the field (older versions): loads, unknown spread -> flat prior
    payload = torch.load(tmp_path / "m.pt", weights_only=True)
    meta = json.loads(payload["metadata"])
    del meta["duration_log_std_"]
    payload["metadata"] = json.dumps(meta)
    payload.pop("sha256")
    torch.save(payload, tmp_path / "old.pt")
    old = tp.InteractionProMP.load(tmp_path / "old.pt")
    assert old.duration_log_std_ is None
    assert resolve_speed_prior(old) is None and resolve_speed_prior(model) > 0


def test_component_speeds_survive_save_and_older_files_share_one_prior(setup, tmp_path):
    """The per-component speed prior is saved and loaded; a file without it (older
    versions) loads with the shared prior (centre 0, equal columns); tampered values are
    refused with the field's name."""
    model = setup[0]
    model.save(tmp_path / "m.pt")
    back = tp.InteractionProMP.load(tmp_path / "m.pt")
    assert back.speed_log_means_ == model.speed_log_means_
    assert back.speed_log_stds_ == model.speed_log_stds_
    assert resolve_component_speeds(back) == (model.speed_log_means_, model.speed_log_stds_)
    assert resolve_component_speeds(back, 0.2) == (model.speed_log_means_, [0.2, 0.2])
    assert resolve_component_speeds(back, None) is None
    payload = torch.load(tmp_path / "m.pt", weights_only=True)
    payload.pop("sha256")

    def load_with(**fields):
        meta = json.loads(payload["metadata"])
        for k, v in fields.items():
            if v is ...:
                del meta[k]
            else:
                meta[k] = v
        torch.save({**payload, "metadata": json.dumps(meta)}, tmp_path / "x.pt")
        return tp.InteractionProMP.load(tmp_path / "x.pt")

    old = load_with(speed_log_means_=..., speed_log_stds_=...)
    assert old.speed_log_means_ is None and resolve_component_speeds(old) is None
    t, y = replay(setup[1], setup[2][1], 1.0, n_obs=8, fraction=0.5)
    est = estimate_phase(old, t, y, refine=False)
    assert torch.equal(est.component_log_prior[:, 0], est.component_log_prior[:, 1])
    for bad in ({"speed_log_stds_": [0.1, -0.1]}, {"speed_log_means_": [0.0]},
                {"speed_log_stds_": None}, {"speed_log_means_": [0.0, "x"]},
                {"speed_log_stds_": [0.1, 1e308]}, {"speed_log_means_": [0.0, -1e308]}):
        with pytest.raises(ValueError, match="speed_log_"):
            load_with(**bad)
    for bad in (0.0, 1e308, math.nan, -0.1):            # a spread that no fit stores
        with pytest.raises(ValueError, match="duration_log_std_"):
            load_with(duration_log_std_=bad)


def test_marginal_recognition_beats_the_best_candidate_on_an_ambiguous_start(setup):
    """Recognition integrates the timing: with a flat prior over a wide grid, the
    timing-marginalized p(k | y*) equals a brute-force sum over the candidates (numpy)."""
    model, demos, test_ids = setup
    t, y = replay(demos, test_ids[1], 1.0, n_obs=3, fraction=0.15)
    est = estimate_phase(model, t, y, refine=False, speed_prior_std=None)
    ll = est.component_log_likelihood.numpy().reshape(-1, 2)
    w = model.weights_.numpy()
    m = ll.max()
    joint = w * np.exp(ll - m).sum(0)
    np.testing.assert_allclose(est.component_probs.numpy(), joint / joint.sum(), rtol=1e-9)


def test_condition_estimate_phase_keyword(setup):
    model, demos, test_ids = setup
    t, y = replay(demos, test_ids[1], 1.25, n_obs=10, fraction=0.5)
    post = model.condition(None, y, times=t, estimate_phase=True,
                           phase_options={"refine": False})
    ref = condition_with_phase(model, t, y, refine=False)
    torch.testing.assert_close(post.probs, ref.probs, rtol=0, atol=0)
    assert post.phase_estimate.alpha == ref.phase_estimate.alpha
    with pytest.raises(ValueError, match="estimate_phase=True"):
        model.condition(None, y, times=t)
    with pytest.raises(ValueError, match="phase=None"):
        model.condition(post.phase_estimate.phases, y, times=t, estimate_phase=True)
    with pytest.raises(ValueError, match="times"):
        model.condition(None, y, estimate_phase=True)
    with pytest.raises(ValueError, match="velocities"):
        model.condition(None, y, times=t, estimate_phase=True, velocities=y)


def test_fold_and_trained_models_know_the_duration_spread(make_two_task_demos):
    """Batched cross-validation and Fabric training record the speed prior's spread as a
    separate fit on the same demos does."""
    from torchpromp.pipeline.crossval import fit_subsets

    demos = make_two_task_demos(seed=1)
    kw = {"n_basis": 6, "reg_covar": 1e-2, "obs_noise": 1e-3, "n_init": 1}
    masks = torch.ones(1, len(demos), dtype=torch.float64)
    masks[0, 0] = 0.0
    fold = fit_subsets(demos, masks, 2, kw).models[0]
    alone = tp.InteractionProMP(2, **kw).fit(demos[list(range(1, len(demos)))])
    assert fold.duration_log_std_ == pytest.approx(alone.duration_log_std_, rel=1e-9)
    # each component's prior too (the components in the same order: the same EM)
    assert fold.speed_log_means_ == pytest.approx(alone.speed_log_means_, rel=1e-9, abs=1e-12)
    assert fold.speed_log_stds_ == pytest.approx(alone.speed_log_stds_, rel=1e-9)


@pytest.mark.parametrize("rate", [0.75, 1.5])
def test_speed_evidence_is_time_scale_equivariant(setup, rate):
    """Why E10 fails at x0.75 but not at x1.5 (docs/notes/experiments.md, "E10: why x0.75 is missed"): the same
    early samples replayed r times as long, scored on the grids scaled by r, give exactly
    the same likelihoods (so the same flat-prior recognition, and every component's MAP speed
    scaled by r). The data carry the same evidence at every rate; only the speed prior, fixed
    around the demos' speed, and the grid's fixed bounds see the rate."""
    model, demos, test_ids = setup
    dur = float(model.duration_)
    base = torch.linspace(0.6, 1.6, 9, dtype=torch.float64)
    rel = dur * torch.linspace(-0.3, 0.1, 9, dtype=torch.float64)
    for i in test_ids:
        t1, y1 = replay(demos, i, 1.0, n_obs=6, fraction=0.25)
        tr, yr = replay(demos, i, rate, n_obs=6, fraction=0.25)
        torch.testing.assert_close(tr - OFFSET, rate * (t1 - OFFSET), rtol=1e-12, atol=1e-12)
        one = estimate_phase(model, t1, y1, speed_factors=base, offsets=float(t1[0]) + rel,
                             refine=False, speed_prior_std=None)
        r = estimate_phase(model, tr, yr, speed_factors=rate * base,
                           offsets=float(tr[0]) + rate * rel, refine=False,
                           speed_prior_std=None)
        torch.testing.assert_close(r.component_log_likelihood, one.component_log_likelihood,
                                   rtol=1e-9, atol=1e-8)
        torch.testing.assert_close(r.component_probs, one.component_probs, rtol=1e-9,
                                   atol=1e-10)
        torch.testing.assert_close(r.component_alpha, rate * one.component_alpha)
        # the learned prior is what differs: it stays centred on each component's speed
        auto = estimate_phase(model, tr, yr, speed_factors=rate * base,
                              offsets=float(tr[0]) + rate * rel, refine=False)
        lp = component_speed_log_prior(rate * base, model.speed_log_means_,
                                       model.speed_log_stds_)
        torch.testing.assert_close(auto.component_log_prior, lp - torch.logsumexp(lp, 0))
        torch.testing.assert_close(auto.log_prior, auto.component_log_prior[:, auto.component])


def test_component_timings_are_each_components_map(setup):
    """``component_alpha`` / ``component_t0``: each component's own MAP candidate (prior
    included; numpy argmax), entry C equal to the reported (refined) timing."""
    model, demos, test_ids = setup
    t, y = replay(demos, test_ids[1], 0.75, n_obs=5, fraction=0.2)
    est = estimate_phase(model, t, y, refine=False)
    score = est.component_log_likelihood.numpy() + est.component_log_prior.numpy()[:, None]
    for k in range(model.n_components):
        i, j = np.unravel_index(np.argmax(score[..., k]), score.shape[:2])
        assert float(est.component_alpha[k]) == float(est.speed_factors[i])
        assert float(est.component_t0[k]) == float(est.offsets[j])
    fine = estimate_phase(model, t, y)
    C = fine.component
    assert (float(fine.component_alpha[C]), float(fine.component_t0[C])) == (fine.alpha,
                                                                             fine.t0)
    others = [k for k in range(model.n_components) if k != C]
    torch.testing.assert_close(fine.component_alpha[others], est.component_alpha[others])


def test_an_estimate_at_the_grids_edge_is_logged(setup, caplog):
    """The MAP timing at a bound of a grid of several candidates is reported (the truth,
    alpha = 1, is outside [0.5, 0.7]); a grid of one value (timing given) is not."""
    model, demos, test_ids = setup
    t, y = replay(demos, test_ids[0], 1.0)
    with caplog.at_level("WARNING", logger="torchpromp.model.phase_estimation"):
        est = estimate_phase(model, t, y, speed_factors=[0.5, 0.6, 0.7])
    assert est.alpha == pytest.approx(0.7)
    assert any("edge of its grid" in r.getMessage() and "alpha" in r.getMessage()
               for r in caplog.records)
    caplog.clear()
    with caplog.at_level("WARNING", logger="torchpromp.model.phase_estimation"):
        estimate_phase(model, t, y, speed_factors=[1.0], offsets=[float(t[0])])
        estimate_phase(model, t, y)
    assert not [r for r in caplog.records if "edge of its grid" in r.getMessage()]


def test_each_tasks_speed_prior_tells_a_short_task_from_a_long_one(tmp_path):
    """Two tasks whose first 40 % are the same motion, one lasting ~2 s and one ~4 s: the
    first 30 % of a new short-task demo fits both tasks equally (each at its own speed), so
    only the durations can tell them apart. Each component's own speed prior does (p of the
    short task > 0.9, the timing near its true speed); one prior shared by both, centred
    between them, cannot (p near 0.5)."""
    rng = np.random.default_rng(2)

    def demo(task, dur):
        t = np.linspace(0.0, dur, round(50 * dur) + 1)
        z = t / dur
        first = np.clip(z / 0.4, 0, 1)
        late = np.clip((z - 0.4) / 0.6, 0, 1)
        s1, s2 = (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5 for u in (first, late))
        goal = (0.8, -0.6)[task] + 0.02 * rng.normal()
        h = 0.3 * s1 + (goal - 0.3) * s2
        y = np.stack([h, 0.5 * s1 + 0.01 * rng.normal(), 2.0 * h + 0.1, (1, -1)[task] * s2],
                     1)
        return t, y + 0.002 * rng.normal(size=y.shape)

    recs = [(k, *demo(k, (2.0, 4.0)[k] * rng.uniform(0.93, 1.07))) for k in (0, 1)
            for _ in range(6)]
    demos = tp.Demonstrations([r[2] for r in recs], [r[1] for r in recs],
                              dof_names=["h1", "h2", "r1", "r2"], observed=["h1", "h2"],
                              labels=[r[0] for r in recs])
    model = tp.InteractionProMP(n_components=2, n_basis=12, n_init=3).fit(demos)
    short = int(model.recognize(demos.phases()[0], demos.trajectories[0][:, :2]).argmax())
    assert short != int(model.recognize(demos.phases()[6], demos.trajectories[6][:, :2])
                        .argmax())
    assert math.exp(model.speed_log_means_[1 - short] - model.speed_log_means_[short]) \
        == pytest.approx(2.0, rel=0.1)
    t, y = demo(0, 2.0)
    idx = np.linspace(0, round(0.3 * (len(t) - 1)), 10).round().astype(int)
    tt, yy = torch.tensor(t[idx]) + 5.0, torch.tensor(y[idx][:, :2])
    own = estimate_phase(model, tt, yy)
    assert float(own.component_probs[short]) > 0.9
    assert own.component == short and own.alpha == pytest.approx(2.0 / float(model.duration_),
                                                                  rel=0.15)
    shared = copy.deepcopy(model)
    shared.speed_log_means_ = shared.speed_log_stds_ = None
    shared.duration_log_std_ = duration_log_std(demos.durations)
    p_shared = float(estimate_phase(shared, tt, yy).component_probs[short])
    assert 0.2 < p_shared < 0.8


def test_the_estimate_prints_in_one_line():
    demos = tp.sim.toolbox(seed=0)
    model = tp.InteractionProMP(n_components=3, n_basis=10).fit(demos)
    t, y = demos.times[0][:20], demos.trajectories[0][:20, demos.observed]
    est = tp.estimate_phase(model, t, y)
    text = repr(est)
    assert "\n" not in text and len(text) < 400
    assert f"alpha={est.alpha:.4g}" in text and f"component={est.component}" in text
