"""Tests of the realistic scenarios (torchpromp.sim.realistic)."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.sim import realistic
from torchpromp.sim.realistic import (
    REALISTIC_SCENARIOS,
    handover_realistic,
    time_warp,
    two_agent,
    weak_coupling,
)

NOMINAL = {"two_agent": 3.0, "handover_realistic": 2.5, "weak_coupling": 2.0}


def finals(demos, dofs):
    return np.stack([y[-1, dofs].numpy() for y in demos.trajectories])


def durations(demos):
    return np.array([float(t[-1] - t[0]) for t in demos.times])


def test_exported_from_tp_sim():
    assert tp.sim.two_agent is two_agent
    assert tp.sim.handover_realistic is handover_realistic
    assert tp.sim.weak_coupling is weak_coupling
    assert tp.sim.REALISTIC_SCENARIOS == REALISTIC_SCENARIOS
    assert set(REALISTIC_SCENARIOS) == {"two_agent", "handover_realistic", "weak_coupling"}


def test_two_agent_layout():
    d = two_agent(seed=0)
    assert d.n_dofs == 24
    assert d.dof_names == [f"a_{i}" for i in range(12)] + [f"b_{i}" for i in range(12)]
    assert d.observed == list(range(12))
    assert d.labels.shape == (len(d),)
    assert sorted(set(d.labels.tolist())) == [0, 1, 2, 3]
    y = torch.cat(d.trajectories)
    assert 0.3 < float(y.abs().max()) < 2.0  # metres, O(0.1-1)
    d5 = two_agent(seed=0, n_dofs=5, n_tasks=2)
    assert d5.n_dofs == 10 and d5.observed == list(range(5))
    assert sorted(set(d5.labels.tolist())) == [0, 1]


def test_handover_layout():
    d = handover_realistic(seed=0)
    assert d.dof_names == ["human_x", "human_y", "human_z", "robot_x", "robot_y", "robot_z"]
    assert d.observed == [0, 1, 2]
    assert sorted(set(d.labels.tolist())) == [0, 1, 2]
    w = weak_coupling(seed=0)
    assert w.dof_names == ["a_0", "a_1", "b_0", "b_1"] and w.observed == [0, 1]
    assert w.labels.tolist() == [0] * len(w)


@pytest.mark.parametrize("name", sorted(REALISTIC_SCENARIOS))
def test_deterministic_and_seed_dependent(name):
    f = REALISTIC_SCENARIOS[name]
    a, b, c = f(seed=3), f(seed=3), f(seed=4)
    assert len(a) == len(b)
    for ya, yb, ta, tb in zip(a.trajectories, b.trajectories, a.times, b.times):
        assert torch.equal(ya, yb) and torch.equal(ta, tb)
    assert torch.equal(a.labels, b.labels)
    same = len(a) == len(c) and all(
        ya.shape == yc.shape and torch.allclose(ya, yc)
        for ya, yc in zip(a.trajectories, c.trajectories))
    assert not same


@pytest.mark.parametrize("name", sorted(REALISTIC_SCENARIOS))
def test_fast(name):
    t0 = time.perf_counter()
    REALISTIC_SCENARIOS[name](seed=1)
    assert time.perf_counter() - t0 < 1.0


@pytest.mark.parametrize("name", sorted(REALISTIC_SCENARIOS))
def test_demo_counts_within_range(name):
    f = REALISTIC_SCENARIOS[name]
    for seed in range(5):
        for split in ("train", "test"):
            d = f(seed=seed, split=split)
            counts = np.bincount(d.labels.numpy())
            assert counts.min() >= 5 and counts.max() <= 10, counts
            assert torch.all(d.labels[1:] >= d.labels[:-1])  # grouped by task
    d = f(seed=0, demos_per_task=(7, 7))
    assert np.all(np.bincount(d.labels.numpy()) == 7)
    # the count is drawn, not fixed: over seeds and tasks several counts occur
    counts = np.concatenate([np.bincount(f(seed=s).labels.numpy()) for s in range(6)])
    assert len(set(counts.tolist())) >= 3


def test_train_test_differ_but_share_tasks():
    tr, te = two_agent(seed=0, split="train"), two_agent(seed=0, split="test")
    # different per-demo randomness
    assert not all(a.shape == b.shape and torch.allclose(a, b)
                   for a, b in zip(tr.trajectories, te.trajectories))
    # hand marker of agent a: per-task mean final position agrees between the splits ...
    hand = [0, 1, 2]
    mtr = np.stack([finals(tr, hand)[tr.labels.numpy() == k].mean(0) for k in range(4)])
    mte = np.stack([finals(te, hand)[te.labels.numpy() == k].mean(0) for k in range(4)])
    gap = np.linalg.norm(mtr - mte, axis=1)
    assert gap.max() < 0.06, gap
    # ... and the tasks themselves are well apart (so the agreement is not trivial)
    between = np.linalg.norm(mtr[:, None] - mtr[None], axis=2)[~np.eye(4, dtype=bool)]
    assert between.min() > 2 * gap.max(), (between.min(), gap.max())
    # handover: same tasks (robot final positions) in both splits
    hr, he = handover_realistic(seed=0, split="train"), handover_realistic(seed=0, split="test")
    for k in range(3):
        fr = finals(hr, [3, 4, 5])[hr.labels.numpy() == k].mean(0)
        fe = finals(he, [3, 4, 5])[he.labels.numpy() == k].mean(0)
        assert np.linalg.norm(fr - fe) < 0.06


def test_bad_split_and_options():
    with pytest.raises(ValueError, match="split"):
        two_agent(split="validation")
    with pytest.raises(ValueError, match="coupling"):
        weak_coupling(coupling=1.5)
    with pytest.raises(ValueError, match="drop"):
        handover_realistic(drop=1.0)
    with pytest.raises(ValueError, match="demos_per_task"):
        two_agent(demos_per_task=(6, 5))


@pytest.mark.parametrize("name", sorted(REALISTIC_SCENARIOS))
def test_durations_spread_within_bounds(name):
    f = REALISTIC_SCENARIOS[name]
    dur = np.concatenate([durations(f(seed=s, split=sp)) for s in range(3)
                          for sp in ("train", "test")])
    nominal = NOMINAL[name]
    assert dur.min() >= 0.75 * nominal - 1e-9 and dur.max() <= 1.25 * nominal + 1e-9
    assert dur.max() / dur.min() > 1.2
    d = f(seed=0)
    lengths = {y.shape[0] for y in d.trajectories}
    assert len(lengths) > 1  # different sample counts
    # timing=0: every demo lasts exactly the nominal duration
    assert np.allclose(durations(f(seed=0, timing=0.0)), nominal)


@pytest.mark.parametrize("name", sorted(REALISTIC_SCENARIOS))
def test_times_increasing_irregular_and_finite(name):
    f = REALISTIC_SCENARIOS[name]
    d = f(seed=0)  # drop = 0.05 by default
    for y, t in zip(d.trajectories, d.times):
        assert torch.isfinite(y).all() and torch.isfinite(t).all()
        dt = t[1:] - t[:-1]
        assert (dt > 0).all()
        assert float(dt.max() / dt.min()) > 1.5  # gaps where samples were dropped
        assert t[0] == 0.0
    clean = f(seed=0, drop=0.0)
    for t in clean.times:
        dt = t[1:] - t[:-1]
        assert (dt > 0).all()
        assert float(dt.max() - dt.min()) < 1e-9  # regular
    # about 5 % of the samples are gone
    n_full = sum(t.shape[0] for t in clean.times)
    n_drop = sum(t.shape[0] for t in d.times)
    if len(d) == len(clean):
        assert 0.9 * n_full < n_drop < 0.99 * n_full


@pytest.mark.parametrize("name", sorted(REALISTIC_SCENARIOS))
def test_noise_free_data_is_smooth(name):
    f = REALISTIC_SCENARIOS[name]

    def max_second_diff(d):
        return max(float((y[2:] - 2 * y[1:-1] + y[:-2]).abs().max()) for y in d.trajectories)

    smooth = max_second_diff(f(seed=0, noise=0.0, drop=0.0))
    noisy = max_second_diff(f(seed=0, noise=0.005, drop=0.0))
    assert smooth < 0.005
    assert noisy > 3 * smooth


def test_time_warp_monotone_nonuniform():
    rng = np.random.default_rng(0)
    u = np.linspace(0.0, 1.0, 501)
    devs = []
    for _ in range(50):
        w = time_warp(rng, 0.25)(u)
        assert w[0] == pytest.approx(0.0, abs=1e-12) and w[-1] == pytest.approx(1.0, abs=1e-12)
        assert np.all(np.diff(w) > 0)
        devs.append(np.abs(w - u).max())
    assert np.median(devs) > 0.05  # a real, non-uniform warp
    assert np.allclose(time_warp(rng, 0.0)(u), u)


def test_timing_varies_inside_a_task():
    # noise-free, one task: the phase at which agent a passes half-way to its goal varies
    d = weak_coupling(seed=0, demos_per_task=(40, 40), noise=0.0, drop=0.0)
    phases = []
    for y, t in zip(d.trajectories, d.times):
        x = y[:, 0].numpy()
        s = (x - x[0]) / (x[-1] - x[0])
        phases.append(float(t[np.argmax(s >= 0.5)] / t[-1]))
    assert np.std(phases) > 0.03


def test_weak_coupling_zero_is_independent():
    d = weak_coupling(seed=0, demos_per_task=(200, 200), coupling=0.0)
    assert len(d) == 200
    F = finals(d, [0, 1, 2, 3])
    r = np.corrcoef(F.T)[:2, 2:]
    assert np.abs(r).max() < 0.2, r


def test_weak_coupling_one_is_coupled():
    d = weak_coupling(seed=0, demos_per_task=(200, 200), coupling=1.0)
    F = finals(d, [0, 1, 2, 3])
    r = np.corrcoef(F.T)
    assert abs(r[0, 2]) > 0.8 and abs(r[1, 3]) > 0.8, r


def _r2(X, Y):
    """R^2 of the least-squares linear prediction of Y (n, q) from X (n, p)."""
    X1 = np.column_stack([X, np.ones(len(X))])
    coef, *_ = np.linalg.lstsq(X1, Y, rcond=None)
    res = Y - X1 @ coef
    return 1.0 - res.var(0).sum() / Y.var(0).sum()


def test_handover_coupling_fraction():
    # coupling is the fraction of the robot's goal variance explained by the human's goal
    r2 = {}
    for c in (0.0, 0.7, 1.0):
        d = handover_realistic(seed=0, n_tasks=1, demos_per_task=(300, 300), coupling=c)
        r2[c] = _r2(finals(d, [0, 1, 2]), finals(d, [3, 4, 5]))
    assert r2[0.0] < 0.1
    assert 0.55 < r2[0.7] < 0.85
    assert r2[1.0] > 0.9


def test_two_agent_coupling_fraction():
    def r2(c):
        d = two_agent(seed=0, n_tasks=1, demos_per_task=(300, 300), coupling=c)
        return _r2(finals(d, [0, 1, 2]), finals(d, [12, 13, 14]))  # the two hands
    assert r2(0.0) < 0.1
    assert 0.3 < r2(0.5) < 0.7
    assert r2(1.0) > 0.85


def test_generator_seed_accepted():
    a = two_agent(seed=np.random.default_rng(5))
    b = two_agent(seed=np.random.default_rng(5))
    assert all(torch.equal(x, y) for x, y in zip(a.trajectories, b.trajectories))
    assert realistic.__doc__ and "dropped" in realistic.__doc__
