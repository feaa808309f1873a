"""odd_demos: a recording in other units or with a clock in ms is named, at fit too."""

from __future__ import annotations

import warnings

import pytest
import torch

import torchpromp as tp
from torchpromp.data.outliers import MIN_DEMOS, odd_demos, residual_outliers

pytestmark = pytest.mark.usefixtures("one_thread")


def _with(demos, i, values=None, times=None):
    ys, ts = list(demos.trajectories), list(demos.times)
    if values is not None:
        ys[i] = values
    if times is not None:
        ts[i] = times
    return tp.Demonstrations(ys, ts, dof_names=demos.dof_names, observed=demos.observed,
                             sources=[f"rec_{j:03d}.csv" for j in range(len(ys))])


@pytest.mark.parametrize("data", ["toolbox", "pole", "two_agent", "handover_realistic",
                                  "weak_coupling"])
def test_real_looking_data_sets_have_no_odd_demo(data):
    demos = (tp.Demonstrations.load(data) if data in ("toolbox",)
             else getattr(tp.sim, data)(seed=3))
    assert odd_demos(demos) == []


def test_a_recording_in_millimetres_is_named():
    demos = tp.sim.two_agent(seed=0)
    odd = _with(demos, 5, values=1000 * demos.trajectories[5])
    (msg,) = odd_demos(odd)
    assert msg.startswith("demo 5 (rec_005.csv): its values are ") and "millimetres" in msg
    small = _with(demos, 2, values=demos.trajectories[2] / 100)       # cm read as m
    (msg,) = odd_demos(small)
    assert "demo 2 (rec_002.csv): its values are 1/1" in msg and "millimetres" not in msg


def test_a_clock_in_milliseconds_is_named():
    demos = tp.sim.handover_realistic(seed=1)
    odd = _with(demos, 0, times=1000 * demos.times[0])
    (msg,) = odd_demos(odd)
    assert msg.startswith("demo 0 (rec_000.csv) lasts") and "milliseconds" in msg


def test_some_columns_in_other_units_are_named_and_too_few_demos_are_not():
    demos = tp.sim.two_agent(seed=0)
    y = demos.trajectories[4].clone()
    y[:, :3] *= 1000                           # 3 of 24 DoFs (one marker) in millimetres
    (msg,) = odd_demos(_with(demos, 4, values=y))
    names = ", ".join(repr(n) for n in demos.dof_names[:3])
    assert msg.startswith("demo 4 (rec_004.csv): its values are ") and names in msg
    few = demos[list(range(MIN_DEMOS - 1))]
    assert odd_demos(_with(few, 0, values=1000 * few.trajectories[0])) == []


def test_an_agent_that_keeps_still_in_most_tasks_is_not_named():
    """A robot at its home pose (values near 0) in two tasks of three and moving in the
    third: the moving demos are compared with every other demo's samples, the moving ones
    among them, so nothing is named."""
    g = torch.Generator().manual_seed(0)
    ys, ts = [], []
    for i in range(12):
        t = torch.linspace(0, 2, 60, dtype=torch.float64)
        z = t / 2
        human = torch.stack([0.5 + 0.3 * z * (i % 3 + 1), 0.2 * torch.sin(3 * z), 0.9 + 0 * z], 1)
        robot = (1e-4 * torch.randn(60, 7, generator=g, dtype=torch.float64) if i % 3 < 2 else
                 torch.stack([0.8 * torch.sin(torch.pi * z * (k + 1) / 3) for k in range(7)], 1))
        ys.append(torch.cat([human, robot], 1))
        ts.append(t)
    demos = tp.Demonstrations(ys, ts, observed=[0, 1, 2])
    assert odd_demos(demos) == []
    small = _with(demos, 0, values=demos.trajectories[0] / 1000)   # in every DoF: named
    assert [m[:22] for m in odd_demos(small)] == ["demo 0 (rec_000.csv): "]


def test_fit_warns_and_the_lone_component_names_its_demo():
    """With odd_demos="keep" (see test_odd_recordings for the default, which leaves it
    out)."""
    demos = tp.sim.handover_realistic(seed=0)
    odd = _with(demos, 7, values=1000 * demos.trajectories[7])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tp.InteractionProMP(n_components=4, n_basis=8, random_state=0).fit(odd,
                                                                              odd_demos="keep")
    texts = [str(w.message) for w in caught]
    assert sum("demo 7 (rec_007.csv): its values are" in t for t in texts) == 1
    lone = [t for t, w in zip(texts, caught) if w.category is tp.DegenerateComponentWarning]
    assert lone and all("demo 7 (rec_007.csv)" in t for t in lone)
    with warnings.catch_warnings():
        warnings.simplefilter("error")         # the clean data: no such warning
        tp.InteractionProMP(n_components=3, n_basis=8, random_state=0).fit(demos)


def test_several_recordings_in_other_units_are_all_named():
    """Three of 36 demos with the robot's DoFs in degrees: each one alone is ~5x the pooled
    others (the other two among them); compared with the demos outside their group, all
    three are named, each with the other two."""
    demos = tp.sim.two_agent(seed=0)
    ys = list(demos.trajectories)
    for i in (3, 20, 30):
        ys[i] = ys[i].clone()
        ys[i][:, demos.inferred] *= 57.3
    odd = tp.Demonstrations(ys, demos.times, dof_names=demos.dof_names,
                            observed=demos.observed)
    msgs = odd_demos(odd)
    assert [m.split(":")[0] for m in msgs] == ["demo 3", "demo 20", "demo 30"]
    assert "so are demo(s) 20, 30" in msgs[0] and "'b_0'" in msgs[0]
    assert all("x those of the other demos" in m for m in msgs)
    with pytest.warns(UserWarning, match="demo 20"):
        tp.InteractionProMP(n_components=4, n_basis=8).fit(odd)
    # whole files in millimetres: no DoF left to find their tasks by, so by their shapes
    ys = list(demos.trajectories)
    for i in (5, 17, 29):
        ys[i] = 1000 * ys[i]
    mm = tp.Demonstrations(ys, demos.times, dof_names=demos.dof_names,
                           observed=demos.observed)
    assert [m.split(":")[0] for m in odd_demos(mm)] == ["demo 5", "demo 17", "demo 29"]


def _own_fits(demos):
    model = tp.InteractionProMP(n_components=1, n_basis=20)
    model.dof_names = list(demos.dof_names)
    return model.fitted_trajectories(demos, model.project(demos))


@pytest.mark.parametrize("data", ["toolbox", "pole", "two_agent", "handover_realistic",
                                  "weak_coupling"])
def test_clean_data_sets_have_no_residual_outlier(data):
    demos = (tp.Demonstrations.load(data) if data in ("toolbox",)
             else getattr(tp.sim, data)(seed=3))
    assert residual_outliers(demos, _own_fits(demos)) == []


def test_a_flickering_marker_that_sets_the_noise_is_named_at_fit():
    """Every other sample of one coordinate 11 cm off for 60 samples: that demo's residual
    variance is ~60x the median demo's and nearly triples the DoF's noise estimate."""
    demos = tp.sim.two_agent(seed=0)
    y = demos.trajectories[7].clone()
    y[40:100:2, 13] += 0.11
    bad = _with(demos, 7, values=y)
    (msg,) = residual_outliers(bad, _own_fits(bad))
    assert msg.startswith("demo 7 (rec_007.csv): its samples lie far from its own fitted "
                          "trajectory in DoF(s) 'b_1'") and "t = " in msg
    assert "missing='interpolate'" in msg
    with pytest.warns(UserWarning, match="demo 7 .*'b_1'.*noise estimate"):
        tp.InteractionProMP(n_components=4, n_basis=8).fit(bad)
    # one spike is not worth a warning: it hardly moves the noise estimate
    y = demos.trajectories[7].clone()
    y[90, 14] -= 0.05
    spike = _with(demos, 7, values=y)
    assert residual_outliers(spike, _own_fits(spike)) == []


def test_a_recording_left_running_is_told_about_its_length():
    """Demo 7 recorded for 8x the median duration (the movement, then the human moving on):
    20 basis functions cannot follow it, its residuals are named, and the message says how
    long it is and that the rest or the extra time is to be cut."""
    demos = tp.sim.two_agent(seed=0)
    y, t = demos.trajectories[7], demos.times[7]
    reps = 8
    long_y = torch.cat([y + 0.05 * k * (k % 2) for k in range(reps)])
    dt = float(t[1] - t[0])
    long_t = t[0] + dt * torch.arange(len(long_y), dtype=t.dtype)
    bad = _with(demos, 7, values=long_y, times=long_t)
    msgs = [m for m in residual_outliers(bad, _own_fits(bad)) if m.startswith("demo 7 ")]
    assert len(msgs) == 1
    ratio = float(bad.durations[7] / bad.durations.median())
    assert f"{ratio:.3g}x the median demo's" in msgs[0] and "trim_rest" in msgs[0]
    # a flagged demo of ordinary length is not told about its length
    y2 = demos.trajectories[7].clone()
    y2[40:100:2, 13] += 0.11
    (msg,) = residual_outliers(_with(demos, 7, values=y2), _own_fits(_with(demos, 7, values=y2)))
    assert "It also lasts" not in msg


def test_an_agent_at_rest_with_exact_fits_is_not_named():
    """A DoF fitted (almost) exactly by every demo but one, e.g. a robot at rest: residuals
    below 1e-6 of the DoF's variance are never named."""
    demos = tp.sim.two_agent(seed=1)
    ys = [y.clone() for y in demos.trajectories]
    for i, y in enumerate(ys):
        y[:, 20] = 0.3 if i else 0.3 + 1e-5 * torch.sin(torch.arange(len(y)) * 1.0)
    flat = _with(demos, 0, values=ys[0])
    flat = tp.Demonstrations(ys, demos.times, dof_names=demos.dof_names,
                             observed=demos.observed)
    assert residual_outliers(flat, _own_fits(flat)) == []


def test_a_task_in_which_a_still_agent_moves_is_not_a_group_in_other_units():
    """The robot at 0 +- 1e-4 rad in every toolbox demo but 4 of one task (37 demos, so
    groups of up to 4 are tested): the movers are one another's nearest neighbours by the
    human's motion, a task, not files in other units. Exact zeros have no scale at all."""
    base = tp.Demonstrations.load("toolbox")
    inf, labels = list(base.inferred), [int(x) for x in base.labels]
    movers = [i for i in range(len(base)) if labels[i] == 0][:4]
    keep = movers + [i for i in range(len(base)) if labels[i] != 0]
    g = torch.Generator().manual_seed(0)
    ys = []
    for i in keep:
        y = base.trajectories[i].clone()
        if i not in movers:
            y[:, inf] = 1e-4 * torch.randn(y[:, inf].shape, generator=g, dtype=y.dtype)
        ys.append(y)
    still = tp.Demonstrations(ys, [base.times[i] for i in keep], dof_names=base.dof_names,
                              observed=base.observed)
    assert odd_demos(still) == []
    zeros = [y.clone() for y in base.trajectories]
    for y in zeros[5:]:
        y[:, inf] = 0.0
    assert odd_demos(tp.Demonstrations(zeros, base.times, dof_names=base.dof_names,
                                       observed=base.observed)) == []


def test_a_file_in_other_units_is_named_beside_a_smaller_one():
    """One joint in degrees in demo 24 (72x the others) and in demo 7, whose task moves that
    joint little (21x): 7 stays below the factor, 24 is still named (it was hidden by 7)."""
    base = tp.Demonstrations.load("toolbox")
    j = next(iter(base.inferred))
    ys = [y.clone() for y in base.trajectories]
    for i in (7, 24):
        ys[i][:, j] *= 57.3
    msgs = odd_demos(tp.Demonstrations(ys, base.times, dof_names=base.dof_names,
                                       observed=base.observed))
    assert [m.split(":")[0] for m in msgs] == ["demo 24"] and "'robot_q1'" in msgs[0]


def test_an_agent_moving_in_few_demos_has_no_residual_outlier():
    """The inferred agent exactly 0 in all demos but 2: no majority of moving demos to
    compare their residuals with; 4 demos (planar_arm) are too few as well."""
    base = tp.sim.two_agent(seed=0)
    ys = [y.clone() for y in base.trajectories]
    for y in ys[2:]:
        y[:, list(base.inferred)] = 0.0
    few = tp.Demonstrations(ys, base.times, dof_names=base.dof_names, observed=base.observed)
    assert residual_outliers(few, _own_fits(few)) == []
    arm = tp.sim.planar_arm(seed=0)
    model = tp.InteractionProMP(n_components=1, n_basis=8)
    model.dof_names = list(arm.dof_names)
    assert residual_outliers(arm, model.fitted_trajectories(arm, model.project(arm))) == []
