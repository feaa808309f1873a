"""from_csv_dir(columns=...): only the named DoF columns are read; the time-column hint."""

from __future__ import annotations

import re

import pytest

import torchpromp as tp
from torchpromp.data.csv import csv_files


def _write(folder, name, header, rows):
    folder.mkdir(exist_ok=True)
    (folder / name).write_text(",".join(header) + "\n"
                               + "".join(",".join(map(str, r)) + "\n" for r in rows))


def test_columns_keeps_the_named_dofs_in_order_and_reads_nothing_else(tmp_path):
    _write(tmp_path, "a.csv", ["time", "frame_id", "hx", "note", "rq"],
           [[0.0, 0, 1.0, "start", 5.0], [0.1, 1, 1.5, "", 5.5], [0.2, 2, 2.0, "end", 6.0]])
    _write(tmp_path, "b.csv", ["rq", "time", "hx", "frame_id", "note"],     # another order
           [[7.0, 0.0, 3.0, 0, "x"], [7.5, 0.2, 3.5, 1, "y"]])
    with pytest.raises(ValueError, match=r"non-numeric value 'start'"):
        tp.Demonstrations.from_csv_dir(tmp_path)         # every column is a DoF by default
    d = tp.Demonstrations.from_csv_dir(tmp_path, columns=["rq", "hx"], observed=["hx"])
    assert d.dof_names == ["rq", "hx"] and d.observed == [1]
    assert d.trajectories[0][:, 0].tolist() == [5.0, 5.5, 6.0]
    assert d.trajectories[1][:, 1].tolist() == [3.0, 3.5]
    with pytest.raises(ValueError, match=r"missing column 'robot'"):
        tp.Demonstrations.from_csv_dir(tmp_path, columns=["hx", "robot"])
    with pytest.raises(ValueError, match=r"includes the time column"):
        tp.Demonstrations.from_csv_dir(tmp_path, columns=["time", "hx"])
    with pytest.raises(ValueError, match=r"more than once"):
        tp.Demonstrations.from_csv_dir(tmp_path, columns=["hx", "hx"])
    with pytest.raises(TypeError, match=r"list of column names"):
        tp.Demonstrations.from_csv_dir(tmp_path, columns="hx")


def test_an_unexpected_column_points_to_columns(tmp_path):
    _write(tmp_path, "a.csv", ["time", "hx"], [[0.0, 1.0], [0.1, 2.0]])
    _write(tmp_path, "b.csv", ["time", "hx", "frame_id"], [[0.0, 1.0, 0], [0.1, 2.0, 1]])
    with pytest.raises(ValueError, match=r"unexpected column 'frame_id'.*columns=\[\.\.\.\]"):
        tp.Demonstrations.from_csv_dir(tmp_path)
    assert tp.Demonstrations.from_csv_dir(tmp_path, columns=["hx"]).n_dofs == 1


def test_missing_time_column_names_the_fix(tmp_path):
    _write(tmp_path, "a.csv", ["timestamp", "hx"], [[0.0, 1.0], [0.1, 2.0]])
    with pytest.raises(ValueError, match=r"give time_column='timestamp' "
                                         r"\(data.time_column=timestamp on the command line\)"):
        tp.Demonstrations.from_csv_dir(tmp_path)
    _write(tmp_path / "other", "a.csv", ["clock", "hx"], [[0.0, 1.0], [0.1, 2.0]])
    with pytest.raises(ValueError, match=r"give time_column=<its name>"):
        tp.Demonstrations.from_csv_dir(tmp_path / "other")
    assert len(tp.Demonstrations.from_csv_dir(tmp_path, time_column="timestamp")) == 1


def test_a_folder_of_two_kinds_of_files_points_to_pattern(tmp_path):
    """Motion capture and robot logs side by side: the robot log lacks the mocap's time
    column, and following a ``time_column`` hint would break every mocap file."""
    for i in range(2):
        _write(tmp_path, f"trial_{i:02d}_mocap.csv", ["time", "hx"], [[0.0, 1.0], [0.1, 2.0]])
        _write(tmp_path, f"trial_{i:02d}_robot.csv", ["stamp", "q1"], [[0.0, 1.0], [0.1, 2.0]])
    with pytest.raises(ValueError, match=r"the folder holds files of different kinds .*"
                                         r"2 files like trial_00_mocap.csv \(columns \['hx', "
                                         r"'time'\]\): pattern='\*_mocap.csv' reads them; 2 "
                                         r"files like trial_00_robot.csv \(columns \['q1', "
                                         r"'stamp'\], no 'time' column\): pattern='\*_robot.csv'"
                                         ) as err:
        tp.Demonstrations.from_csv_dir(tmp_path)
    assert "time_column='stamp'" not in str(err.value)
    assert len(tp.Demonstrations.from_csv_dir(tmp_path, pattern="*_mocap.csv")) == 2
    assert len(tp.Demonstrations.from_csv_dir(tmp_path, pattern="*_robot.csv",
                                              time_column="stamp")) == 2
    # one trial of each: the robot file, read second, names the mocap file's pattern
    for f in tmp_path.glob("trial_01_*"):
        f.unlink()
    with pytest.raises(ValueError, match=r"trial_00_robot.csv: missing time column 'time'.*"
                                         r"which trial_00_mocap.csv has.*"
                                         r"pattern='\*_mocap.csv' \(data.pattern"):
        tp.Demonstrations.from_csv_dir(tmp_path)


@pytest.mark.parametrize(("names", "want"), [
    (["mocap_01", "mocap_02", "robot_01", "robot_02"], ["mocap_*.csv", "robot_*.csv"]),
    (["alice_mocap", "alice_robot", "bob_mocap", "bob_robot"], ["*_mocap.csv", "*_robot.csv"]),
    (["trial_00_arm", "trial_00_mocap", "trial_01_arm", "trial_01_mocap"],
     ["*_arm.csv", "*_mocap.csv"]),
])
def test_each_kind_of_file_gets_a_pattern_that_reads_it(tmp_path, names, want):
    """Kinds told by a prefix, a suffix without numbers, or an odd kind sorted first (no
    time column: the hint once was ``time_column=``); the robot logs here have a time
    column too, so only their columns differ."""
    for n in names:
        head = ["time", "hx"] if "mocap" in n else (["q1"] if "arm" in n else ["time", "q1"])
        _write(tmp_path, f"{n}.csv", head, [[0.0] * len(head), [0.1] * len(head)])
    with pytest.raises(ValueError, match="different kinds") as err:
        tp.Demonstrations.from_csv_dir(tmp_path)
    found = re.findall(r"pattern='([^']*)' reads them", str(err.value))
    assert found == want
    for g in want:
        assert 2 == len(csv_files(tmp_path, g))
    assert "time_column=" not in str(err.value)
    # with columns= given, extra columns of one kind are no second kind
    for i, extra in enumerate((["note"], [])):
        _write(tmp_path / "ok", f"d{i}.csv", ["time", "hx", *extra],
               [[0.0, 1.0, *([2.0] * len(extra))], [0.1, 2.0, *([2.0] * len(extra))]])
        _write(tmp_path / "ok", f"e{i}.csv", ["time", "hx", *extra],
               [[0.0, 1.0, *([2.0] * len(extra))], [0.1, 2.0, *([2.0] * len(extra))]])
    assert len(tp.Demonstrations.from_csv_dir(tmp_path / "ok", columns=["hx"])) == 4


def test_a_frame_counter_or_second_clock_is_named(tmp_path):
    for i, n in enumerate([12, 15]):
        times = [0.013 * k * (1 + 0.1 * i) + 0.001 * k * k for k in range(n)]   # uneven
        rows = [[t, k + (k > 2), 100 + 2 * t, 0.3 * k * k]         # a dropped frame
                for k, t in enumerate(times)]
        _write(tmp_path, f"d{i}.csv", ["time", "frame_id", "clock2", "hx"], rows)
    with pytest.warns(UserWarning, match=r"\['frame_id', 'clock2'\] rise in integer steps"):
        tp.Demonstrations.from_csv_dir(tmp_path)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tp.Demonstrations.from_csv_dir(tmp_path, columns=["hx"])


def test_labels_in_text_order_of_unpadded_numbers_warn(tmp_path):
    """``trial_10.csv`` sorts before ``trial_2.csv``: a list of labels in trial order
    would label the wrong files; a mapping is safe."""
    for i in (1, 2, 10):
        _write(tmp_path, f"trial_{i}.csv", ["time", "hx"], [[0.0, 1.0], [0.1, 2.0 + i]])
    with pytest.warns(UserWarning, match=r"text order \('trial_10.csv' before 'trial_2.csv'\)"):
        d = tp.Demonstrations.from_csv_dir(tmp_path, labels=["a", "b", "a"])
    assert d.sources == ["trial_1.csv", "trial_10.csv", "trial_2.csv"]
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = tp.Demonstrations.from_csv_dir(tmp_path, labels={"trial_1.csv": "a",
                                                             "trial_2.csv": "b",
                                                             "trial_10.csv": "a"})
        tp.Demonstrations.from_csv_dir(tmp_path)                  # no labels: no warning
    assert [m.label_names[k] for k in m.labels.tolist()] == ["a", "a", "b"]
