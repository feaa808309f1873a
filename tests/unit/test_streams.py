"""tp.data.merge_streams / streams_from_csv_dir: a motion-capture and a robot stream of the
same trials, at other rates and on other clocks, merged onto the first's time stamps."""

import logging
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

import torchpromp as tp

pytestmark = pytest.mark.usefixtures("one_thread")


def human(t):
    return np.stack([np.sin(t), 0.5 * np.cos(2 * t)], 1)


def robot(t):
    return np.stack([0.3 * t ** 2, np.sin(3 * t), 1.0 + 0.1 * t + 0.05 * np.sin(t)], 1)


def lab(n=3, robot_clock=0.0, seed=0):
    """The human at 120 Hz with jitter from 0 to ~2 s; the robot at 250 Hz from -0.1 to
    ~2.2 s of the same moments, its clock ``robot_clock`` seconds ahead; each trial's
    duration differs. Files named ``trial_0i_mocap`` / ``trial_0i_robot``."""
    rng = np.random.default_rng(seed)
    hs, rs = [], []
    for i in range(n):
        dur = 2.0 + 0.2 * i
        th = np.sort(np.arange(0, dur, 1 / 120) + rng.normal(0, 1e-4, int(np.ceil(dur * 120))))
        th -= th[0]
        tr = np.arange(-0.1, dur + 0.2, 1 / 250)
        hs.append((th, human(th)))
        rs.append((tr + robot_clock, robot(tr)))
    H = tp.Demonstrations([y for _, y in hs], [t for t, _ in hs], dof_names=["hx", "hy"],
                          labels=[["plate", "screw"][i % 2] for i in range(n)],
                          sources=[f"trial_{i:02d}_mocap.csv" for i in range(n)])
    R = tp.Demonstrations([y for _, y in rs], [t for t, _ in rs], dof_names=["q1", "q2", "q3"],
                          sources=[f"trial_{i:02d}_robot.csv" for i in range(n)])
    return H, R


def test_the_second_stream_is_read_at_the_first_streams_times(caplog):
    H, R = lab()
    with caplog.at_level(logging.INFO, logger="torchpromp.data.streams"):
        out = tp.data.merge_streams(H, R)
    assert out.dof_names == ["hx", "hy", "q1", "q2", "q3"] and out.observed == [0, 1]
    assert out.label_names == ["plate", "screw"] and out.labels.tolist() == [0, 1, 0]
    assert out.sources[1] == "trial_01_mocap.csv + trial_01_robot.csv"
    for i in range(len(H)):
        t = out.times[i].numpy()
        assert torch.equal(out.times[i], H.times[i])          # the robot covers the human
        np.testing.assert_array_equal(out.trajectories[i][:, :2].numpy(),
                                      H.trajectories[i].numpy())
        # linear interpolation of 250 Hz samples: within h^2/8 max|f''| of the signal
        np.testing.assert_allclose(out.trajectories[i][:, 2:].numpy(), robot(t), atol=2e-5)
    assert "merge_streams: 3 demos, 2 + 3 DoFs" in caplog.text
    # fitted like any other demonstrations: the robot's DoFs are the inferred ones
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                    # 3 demos of 2 tasks, K = 1
        model = tp.InteractionProMP(n_components=1, n_basis=6).fit(out)
    assert list(model.inferred) == [2, 3, 4]


def test_other_clocks_start_and_offsets():
    H, R = lab(robot_clock=100.0)                     # the robot's clock 100 s ahead
    with pytest.raises(ValueError, match=r"demo 0 \(trial_00_mocap.csv\) spans 0\.\.1\.99.* "
                                         r"s and its second stream 99\.9\.\.102\..* s: they "
                                         r"overlap on 0\.0% of it .*clock='start'"):
        tp.data.merge_streams(H, R)
    by_offset = tp.data.merge_streams(H, R, clock=-100.0)
    shared = tp.data.merge_streams(*lab())
    for a, b in zip(by_offset.trajectories, shared.trajectories):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
    # "start": the robot's first sample (0.1 s before the human's) is moved onto the
    # human's first, so the robot reads 0.1 s late, and the human's samples after the
    # robot's last are left out
    start = tp.data.merge_streams(H, R, clock="start")
    t = start.times[0].numpy()
    np.testing.assert_allclose(start.trajectories[0][:, 2:].numpy(), robot(t - 0.1), atol=2e-5)
    per_demo = tp.data.merge_streams(H, R, clock=[-100.0, -100.0, -100.0])
    assert all(torch.equal(a, b) for a, b in zip(per_demo.trajectories, by_offset.trajectories))
    def first(n):
        return tp.Demonstrations([y[:n] for y in R.trajectories], [t[:n] for t in R.times],
                                 dof_names=R.dof_names, sources=R.sources)

    with pytest.warns(UserWarning, match="covers only"):
        part = tp.data.merge_streams(H, first(400), clock=-100.0)  # the robot's first 1.5 s
    assert 1.49 <= float(part.times[0][-1]) <= 1.5 and float(part.times[0][0]) == 0.0
    with pytest.raises(ValueError, match=r"overlap on 34\.7% of it"):          # its first 0.7 s
        tp.data.merge_streams(H, first(200), clock=-100.0)


@pytest.mark.parametrize(("change", "error", "match"), [
    (lambda H, R: (H, R[[0, 1]]), ValueError, "the first stream has 3 demos, the second 2"),
    (lambda H, R: (H, tp.Demonstrations(R.trajectories, R.times, dof_names=["hx", "q2", "q3"])),
     ValueError, r"DoF name\(s\) \['hx'\] in both streams"),
    (lambda H, R: (H, R[[1, 0, 2]]), ValueError, (r"demo 0 pairs 'trial_00_mocap.csv' with "
                                                  r"'trial_01_robot.csv'.*check_names=False")),
    (lambda H, R: (H, R.trajectories), TypeError, "must be torchpromp.Demonstrations"),
])
def test_bad_pairs_are_named(change, error, match):
    with pytest.raises(error, match=match):
        tp.data.merge_streams(*change(*lab()))


@pytest.mark.parametrize(("clock", "error", "match"), [
    ("later", ValueError, "clock must be one of"),
    (True, TypeError, "clock must be"),
    (np.True_, TypeError, "clock must be"),
    (["start"], ValueError, r"clock must be 'shared', 'start' or seconds"),
    ({"x": 1.0}, TypeError, "clock must be"),
    ([0.0, 1.0], ValueError, "one finite number or 3"),
    (float("nan"), ValueError, "one finite number"),
])
def test_bad_clocks_are_named(clock, error, match):
    with pytest.raises(error, match=match):
        tp.data.merge_streams(*lab(), clock=clock)


def test_swapped_files_pass_when_asked_and_observed_may_be_given():
    H, R = lab()
    out = tp.data.merge_streams(H, R[[1, 0, 2]], check_names=False, observed=["hx", "q1"])
    assert out.observed == [0, 2]


def test_a_folder_of_two_streams(tmp_path):
    """``streams_from_csv_dir`` (``data=csv_streams``) is ``merge_streams`` of the two
    kinds of files read by their patterns; ``rest="trim"`` trims the merged demos."""
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    import torchpromp

    H, R = lab()
    tp.data.save_csv_dir(H, tmp_path / "h", prefix="trial_mocap_")
    tp.data.save_csv_dir(R, tmp_path / "r", time_column="stamp", prefix="trial_robot_")
    for f in [*(tmp_path / "h").iterdir(), *(tmp_path / "r").iterdir()]:
        f.rename(tmp_path / f.name)
    with pytest.raises(ValueError, match="different kinds"):
        tp.Demonstrations.from_csv_dir(tmp_path)
    out = tp.data.streams_from_csv_dir(tmp_path, "trial_mocap_*.csv", "trial_robot_*.csv",
                                       second_time_column="stamp", observed=["hx", "hy"],
                                       labels=["plate", "screw", "plate"])
    want = tp.data.merge_streams(H, R)
    assert out.dof_names == want.dof_names and out.label_names == ["plate", "screw"]
    for a, b in zip(out.trajectories, want.trajectories):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
    trimmed = tp.data.streams_from_csv_dir(tmp_path, "trial_mocap_*.csv", "trial_robot_*.csv",
                                           second_time_column="stamp", rest="trim")
    assert [len(t) for t in trimmed.times] == [len(t) for t in tp.data.trim_rest(want).times]
    with pytest.raises(ValueError, match="rest must be 'keep' or 'trim'"):
        tp.data.streams_from_csv_dir(tmp_path, "a", "b", rest="cut")
    with pytest.raises(ValueError, match="clock must be one of"):
        tp.data.streams_from_csv_dir(tmp_path, "trial_mocap_*.csv", "trial_robot_*.csv",
                                     clock="later")
    configs = str(Path(torchpromp.__file__).parent / "configs")
    with initialize_config_dir(config_dir=configs, version_base=None):
        cfg = compose("train", ["data=csv_streams", f"data.path={tmp_path}",
                                "data.pattern=trial_mocap_*.csv",
                                "data.second_pattern=trial_robot_*.csv",
                                "data.second_time_column=stamp", "data.observed=[hx,hy]"])
    from torchpromp.pipeline.config_paths import check_data

    check_data(cfg.data, required=True)
    got = instantiate(cfg.data)
    assert got.dof_names == want.dof_names and got.observed == [0, 1]


def test_gaps_cuts_and_filled_masks_are_reported(caplog):
    """A dropout of the robot log is a straight line after merging (a warning names it);
    a merge that leaves out much of a demo warns; the first stream's filled masks are
    kept, and the second's carried to the merged stamps."""
    H, R = lab()
    keep = (R.times[0] < 0.8) | (R.times[0] > 1.6)               # 0.8 s without samples
    gappy = tp.Demonstrations([R.trajectories[0][keep], *R.trajectories[1:]],
                              [R.times[0][keep], *R.times[1:]], dof_names=R.dof_names,
                              sources=R.sources)
    with pytest.warns(UserWarning, match=r"second stream of demo 0 \(trial_00_mocap.csv\) "
                                         r"has no sample for 0\.8\d* s from 0\.7\d* s"):
        tp.data.merge_streams(H, gappy)
    late = tp.Demonstrations([y[100:] for y in R.trajectories], [t[100:] for t in R.times],
                             dof_names=R.dof_names, sources=R.sources)    # from 0.3 s on
    with pytest.warns(UserWarning, match=r"covers only 8\d% of demo 0"):
        tp.data.merge_streams(H, late)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                  # the ordinary merge: no warning
        plain = tp.data.merge_streams(H, R)
    assert plain.filled is None
    y = H.trajectories[0].numpy().copy()
    y[10:14, 1] = np.nan                                             # an occluded marker
    holes = tp.Demonstrations([y, *H.trajectories[1:]], H.times, dof_names=H.dof_names,
                              missing="interpolate", sources=H.sources)
    out = tp.data.merge_streams(holes, R)
    assert out.filled[0][:, 1].nonzero().flatten().tolist() == [10, 11, 12, 13]
    assert not out.filled[0][:, [0, 2, 3, 4]].any() and not out.filled[1].any()
    r = R.trajectories[0].numpy().copy()
    r[100:103, 0] = np.nan                       # the robot's 0.300-0.308 s, 3 samples
    rholes = tp.Demonstrations([r, *R.trajectories[1:]], R.times, dof_names=R.dof_names,
                               missing="interpolate", sources=R.sources)
    got = tp.data.merge_streams(H, rholes).filled[0][:, 2].nonzero().flatten()
    t = H.times[0][got]
    assert len(got) >= 1 and bool(((t > 0.296) & (t < 0.312)).all())


def test_the_folder_loader_names_the_second_streams_options(tmp_path):
    H, R = lab()
    frames = tp.Demonstrations([np.hstack([y.numpy(), np.arange(len(y))[:, None]])
                                for y in R.trajectories], R.times,
                               dof_names=[*R.dof_names, "frame"])
    tp.data.save_csv_dir(H, tmp_path / "h", prefix="take_mocap_")
    tp.data.save_csv_dir(frames, tmp_path / "r", time_column="stamp", prefix="take_robot_")
    for f in [*(tmp_path / "h").iterdir(), *(tmp_path / "r").iterdir()]:
        f.rename(tmp_path / f.name)
    with pytest.raises(ValueError, match=r"missing time column 'time'.*second_time_column.* "
                                         r"\(the second stream, 'take_robot_\*.csv'\)"):
        tp.data.streams_from_csv_dir(tmp_path, "take_mocap_*.csv", "take_robot_*.csv")
    with pytest.warns(UserWarning, match=r"\['frame'\].*second_columns=\[\.\.\.\]"):
        tp.data.streams_from_csv_dir(tmp_path, "take_mocap_*.csv", "take_robot_*.csv",
                                     second_time_column="stamp")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = tp.data.streams_from_csv_dir(tmp_path, "take_mocap_*.csv", "take_robot_*.csv",
                                           second_time_column="stamp",
                                           second_columns=["q1", "q2", "q3"])
    assert out.dof_names == ["hx", "hy", "q1", "q2", "q3"]
    with pytest.raises(ValueError, match="both match 'take_mocap_000.csv'"):
        tp.data.streams_from_csv_dir(tmp_path, "take_*.csv", "take_mocap_*.csv")
    (tmp_path / "take_robot_001.csv").rename(tmp_path / "log_robot_x.csv")
    with pytest.raises(ValueError, match="check_names=False"):
        tp.data.streams_from_csv_dir(tmp_path, "take_mocap_*.csv", "*robot_*.csv",
                                     second_time_column="stamp",
                                     second_columns=["q1", "q2", "q3"])
    odd = tp.data.streams_from_csv_dir(tmp_path, "take_mocap_*.csv", "*robot_*.csv",
                                       second_time_column="stamp", check_names=False,
                                       second_columns=["q1", "q2", "q3"])
    assert len(odd) == 3
