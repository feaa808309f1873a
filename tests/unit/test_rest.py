"""tp.data.trim_rest: the rest before and after the movement, found in units of noise."""

import logging
from pathlib import Path

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.data.rest import movement_start, noise_levels

pytestmark = pytest.mark.usefixtures("one_thread")


def minjerk(u):
    u = np.clip(u, 0, 1)
    return 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5


def lab(seed=0, n=8, mm=False):
    """A hand (3 noisy DoFs, m or mm), a marker that only jitters, and a noise-free robot
    joint that starts 0.3 s after the hand and stops 0.4 s after it; 0.2-0.8 s of rest
    before, 0.1-0.5 s after. Returns the demos and each one's (start, hand end, robot end)."""
    rng = np.random.default_rng(seed)
    trajs, times, truth = [], [], []
    for i in range(n):
        rest, dur, hold = rng.uniform(0.2, 0.8), rng.uniform(1.5, 2.5), rng.uniform(0.1, 0.5)
        t = np.arange(0, rest + dur + 0.4 + hold, 1 / 120) + rng.normal(0, 1e-4)
        t.sort()
        goal = rng.normal([0.4, 0.2, 0.3], 0.05)
        hand = minjerk((t - rest) / dur)[:, None] * goal + rng.normal(0, 0.0015, (len(t), 3))
        hand = hand * (1000 if mm else 1)
        jitter = rng.normal(0, 0.002, (len(t), 1))
        robot = 1.2 * minjerk((t - rest - 0.3) / (dur + 0.1))[:, None]
        trajs.append(np.hstack([hand, jitter, robot]))
        times.append(t)
        truth.append((rest, rest + dur, rest + 0.4 + dur))
    demos = tp.Demonstrations(trajs, times, dof_names=["hx", "hy", "hz", "jit", "q1"],
                              observed=["hx", "hy", "hz", "jit"], labels=[i % 2 for i in range(n)],
                              sources=[f"take_{i}.csv" for i in range(n)])
    return demos, truth


def test_the_cut_follows_the_movement_and_is_the_same_for_every_demo(caplog):
    demos, truth = lab()
    with caplog.at_level(logging.INFO, logger="torchpromp.data.rest"):
        out = tp.data.trim_rest(demos)
    starts, ends = [], []
    for t_in, t_out, (s, e_hand, e_robot) in zip(demos.times, out.times, truth):
        dur = e_hand - s
        a, b = float(t_out[0] - t_in[0]), float(t_out[-1] - t_in[0])
        starts.append((a - s) / dur)
        ends.append((e_robot - b) / dur)
    starts, ends = np.array(starts), np.array(ends)
    # after the rest and before much of the movement; the robot's end is kept
    assert starts.min() > 0 and starts.max() < 0.15, starts
    assert ends.min() > -0.02 and ends.max() < 0.15, ends
    assert starts.std() < 0.03 and ends.std() < 0.03, (starts, ends)
    assert "trim_rest: cut" in caplog.text and "from 8 demos" in caplog.text
    # everything else is kept
    assert out.dof_names == demos.dof_names and out.observed == demos.observed
    assert torch.equal(out.labels, demos.labels) and out.sources == demos.sources
    i = int(torch.searchsorted(demos.times[0], out.times[0][0]))
    assert torch.equal(out.trajectories[0], demos.trajectories[0][i:i + len(out.times[0])])


def test_units_do_not_move_the_cut():
    m, _ = lab(seed=1)
    mm, _ = lab(seed=1, mm=True)
    a, b = tp.data.trim_rest(m), tp.data.trim_rest(mm)
    assert [len(t) for t in a.times] == [len(t) for t in b.times]
    assert all(torch.equal(x[0], y[0]) for x, y in zip(a.times, b.times))


def test_margin_keeps_rest_and_a_demo_without_rest_is_kept_whole():
    demos, _ = lab(seed=2)
    tight, wide = tp.data.trim_rest(demos), tp.data.trim_rest(demos, margin=0.1)
    for a, b, full in zip(tight.times, wide.times, demos.times):
        assert float(a[0] - b[0]) == pytest.approx(0.1, abs=0.01)
        assert float(b[-1] - a[-1]) == pytest.approx(min(0.1, float(full[-1] - a[-1])),
                                                     abs=0.01)
    # trimmed again: at most one window more (its start is at the edge of the noise)
    again = tp.data.trim_rest(tight)
    starts = [float(x[0] - y[0]) for x, y in zip(again.times, tight.times)]
    assert max(starts) <= 0.1 + 1e-9, starts
    # a recording that starts in the middle of the movement keeps its first sample
    demos, truth = lab(seed=4)
    moving = [int(np.searchsorted(t.numpy(), s + 0.3 * (e - s))) for t, (s, e, _) in
              zip(demos.times, truth)]
    cut = tp.Demonstrations([y[i:] for y, i in zip(demos.trajectories, moving)],
                            [t[i:] for t, i in zip(demos.times, moving)], observed=[0, 1, 2, 3])
    assert all(torch.equal(a[0], b[0]) for a, b in zip(tp.data.trim_rest(cut).times, cut.times))
    still = tp.Demonstrations([np.ones((50, 2))], observed=[0])
    assert len(tp.data.trim_rest(still).times[0]) == 50  # never moves: nothing is cut


def test_the_start_dofs_are_the_human_by_default():
    """The robot (noise-free, starting 0.3 s later) does not move the start; given as the
    start DoFs, it does."""
    demos, truth = lab(seed=3)
    human = tp.data.trim_rest(demos)
    robot = tp.data.trim_rest(demos, dofs=["q1"])
    for h, r, t_in, (s, _, _) in zip(human.times, robot.times, demos.times, truth):
        assert float(h[0] - t_in[0]) < s + 0.3 <= float(r[0] - t_in[0]) + 0.05


def test_noise_levels_and_the_start_trace_back():
    rng = np.random.default_rng(0)
    y = np.cumsum(np.zeros((500, 2)), 0) + rng.normal(0, [0.01, 2.0], (500, 2))
    d = tp.Demonstrations([y[:250], y[250:]], observed=[0])
    assert noise_levels(d) == pytest.approx([0.01, 2.0], rel=0.1)
    x = np.r_[np.zeros(40), np.linspace(0, 10, 21), np.full(40, 10.0)]
    assert movement_start(x, 0.5, 0.1) == 41         # found at 5, traced back to 0 + 1
    assert movement_start(np.zeros(10), 0.5, 0.1) == 0


@pytest.mark.parametrize(("kw", "error", "match"), [
    ({"threshold": 0.0}, ValueError, "threshold"),
    ({"threshold": 1.0}, ValueError, "threshold"),
    ({"window": 0.0}, ValueError, "window"),
    ({"margin": -0.1}, ValueError, "margin"),
    ({"dofs": ["nope"]}, ValueError, "nope"),
])
def test_bad_arguments_are_named(kw, error, match):
    demos, _ = lab(n=2)
    with pytest.raises(error, match=match):
        tp.data.trim_rest(demos, **kw)
    with pytest.raises(TypeError, match="Demonstrations"):
        tp.data.trim_rest([np.zeros((5, 2))])


def test_a_csv_folder_can_be_read_without_its_rest(tmp_path):
    """``from_csv_dir(rest="trim")`` (``data.rest=trim`` on the command line) is
    ``trim_rest`` of the folder as read."""
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    import torchpromp

    demos, _ = lab(seed=5, n=4)
    tp.data.save_csv_dir(demos, tmp_path)
    whole = tp.Demonstrations.from_csv_dir(tmp_path, observed=["hx", "hy", "hz", "jit"])
    cut = tp.Demonstrations.from_csv_dir(tmp_path, observed=["hx", "hy", "hz", "jit"],
                                         rest="trim")
    want = tp.data.trim_rest(whole)
    assert [len(t) for t in cut.times] == [len(t) for t in want.times] != \
        [len(t) for t in whole.times]
    with pytest.raises(ValueError, match="rest must be 'keep' or 'trim', got 'cut'"):
        tp.Demonstrations.from_csv_dir(tmp_path, rest="cut")
    configs = str(Path(torchpromp.__file__).parent / "configs")
    with initialize_config_dir(config_dir=configs, version_base=None):
        cfg = compose("train", ["data=csv_dir", f"data.path={tmp_path}",
                                "data.observed=[hx,hy,hz,jit]", "data.rest=trim"])
    assert [len(t) for t in instantiate(cfg.data).times] == [len(t) for t in want.times]


def test_every_demo_of_the_same_movement_is_cut_alike():
    """Rest read as movement at the first sample once left ~2 % of demos untrimmed: the
    end sample weighed half in the padded average at the edge. 300 copies of one movement
    with fresh noise are now all cut within a window of each other, at both ends."""
    rng = np.random.default_rng(2)
    t = np.arange(200) * 0.01
    s = np.clip((np.arange(200) - 50) / 100, 0, 1)
    move = s * s * (3 - 2 * s)
    for D, window in ((1, 0.1), (3, 0.1), (1, 0.3)):
        ys = [move[:, None] + 0.001 * rng.standard_normal((200, D)) for _ in range(300)]
        out = tp.data.trim_rest(tp.Demonstrations(ys, [t] * 300, observed=list(range(D))),
                                window=window)
        starts = np.array([float(x[0]) for x in out.times])
        ends = np.array([float(x[-1]) for x in out.times])
        assert starts.min() > 0.5 - window and starts.max() < 0.6, (D, window, starts.min())
        assert ends.min() > 1.4 and ends.max() < 1.5 + window, (D, window, ends.max())
        assert np.ptp(starts) <= window and np.ptp(ends) <= window, (D, window)


def test_too_short_demos_empty_dofs_and_dofs_that_never_move(caplog):
    demos, _ = lab(n=2)
    short = tp.Demonstrations([demos.trajectories[0].numpy(), demos.trajectories[1][:5].numpy()],
                              [demos.times[0].numpy(), demos.times[1][:5].numpy()],
                              observed=[0, 1, 2, 3])
    with pytest.raises(ValueError, match=r"demo 1 .*has 5 samples: too few to tell rest "
                                         r"from movement \(need 8\)"):
        tp.data.trim_rest(short)
    with pytest.raises(ValueError, match="dofs is empty"):
        tp.data.trim_rest(demos, dofs=[])
    y = demos.trajectories[0].numpy().copy()
    y[:, 3] = 0.5                                            # a DoF that never changes
    flat = tp.Demonstrations([y], [demos.times[0].numpy()], observed=[3])
    with caplog.at_level(logging.WARNING, logger="torchpromp.data.rest"):
        out = tp.data.trim_rest(flat)
    assert "the DoFs ['dof3'] never change in any demo" in caplog.text
    assert float(out.times[0][0]) == float(demos.times[0][0])       # the start is kept
