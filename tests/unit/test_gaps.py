"""Missing samples (NaN) in recordings: ``missing="interpolate"`` (torchpromp.data.gaps)."""

import logging

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import torchpromp as tp
from torchpromp.data import Demonstrations, demonstrations_from_csv_dir
from torchpromp.data.gaps import fill_gaps, longest_gap
from torchpromp.pipeline.config_schema import ConfigError, validate_config


def reference_fill(t, y):
    """Dense numpy reference: ``np.interp`` per DoF (linear inside, held at the ends)."""
    out = y.copy()
    for d in range(y.shape[1]):
        known = ~np.isnan(y[:, d])
        out[~known, d] = np.interp(t[~known], t[known], y[known, d])
    return out


@settings(max_examples=60, deadline=None)
@given(T=st.integers(2, 40), D=st.integers(1, 4), seed=st.integers(0, 10_000),
       p=st.floats(0.0, 0.9))
def test_fill_equals_numpy_interp_and_keeps_every_measured_value(T, D, seed, p):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.01, 0.1, T))
    y = rng.normal(size=(T, D))
    lost = rng.uniform(size=(T, D)) < p
    lost[rng.integers(T, size=D), np.arange(D)] = False          # one measured per DoF
    y_nan = np.where(lost, np.nan, y)
    filled, mask = fill_gaps(torch.from_numpy(t), torch.from_numpy(y_nan))
    assert torch.equal(mask, torch.from_numpy(lost))
    np.testing.assert_allclose(filled.numpy(), reference_fill(t, y_nan), rtol=0, atol=1e-12)
    assert np.array_equal(filled.numpy()[~lost], y[~lost])       # measured values exact
    assert torch.isfinite(filled).all()


def test_fill_does_not_modify_its_input_and_returns_the_input_without_gaps():
    t = torch.arange(5, dtype=torch.float64)
    y = torch.tensor([[0.0], [float("nan")], [2.0], [float("nan")], [float("nan")]])
    before = y.clone()
    filled, mask = fill_gaps(t, y)
    assert torch.equal(torch.isnan(y), torch.isnan(before))
    assert filled.flatten().tolist() == [0.0, 1.0, 2.0, 2.0, 2.0]
    assert mask.flatten().tolist() == [False, True, False, True, True]
    full = torch.ones(5, 1)
    assert fill_gaps(t, full)[0] is full


def test_infinite_and_never_measured_are_errors_naming_the_place():
    t = torch.arange(4, dtype=torch.float64)
    y = torch.zeros(4, 3)
    y[2, 1] = float("inf")
    with pytest.raises(ValueError, match=r"demo 7: infinite value inf at time step 2, DoF 1 "
                                         r"\('b'\).*corrupt"):
        fill_gaps(t, y, "demo 7", ["a", "b", "c"])
    y = torch.zeros(4, 3)
    y[:, 2] = float("nan")
    with pytest.raises(ValueError, match=r"DoF 2 \('c'\) has no measured sample"):
        fill_gaps(t, y, "demo 7", ["a", "b", "c"])


def test_longest_gap_measures_from_the_sample_before_to_the_sample_after():
    t = torch.tensor([0.0, 0.1, 0.2, 0.4, 0.8, 1.0], dtype=torch.float64)
    mask = torch.zeros(6, 2, dtype=torch.bool)
    mask[1:3, 0] = True                                  # 0.0 -> 0.4: 0.4 s
    mask[3:5, 1] = True                                  # 0.2 -> 1.0: 0.8 s
    span, dof, step = longest_gap(t, mask)
    assert (round(span, 12), dof, step) == (0.8, 1, 3)
    assert longest_gap(t, torch.zeros(6, 2, dtype=torch.bool)) == (0.0, -1, -1)


def _gapped(seed=3):
    d = tp.sim.two_agent(seed=seed, split="train", n_tasks=2)
    Y = [y.clone() for y in d.trajectories]
    Y[2][20:40, 0:3] = float("nan")                      # an occluded marker, 0.4 s
    Y[0][:3, 14] = float("nan")                          # missing at the start
    Y[1][-2:, 20] = float("nan")                         # and at the end
    return d, Y


def test_demonstrations_refuse_nan_by_default_and_say_how_to_fill():
    d, Y = _gapped()
    with pytest.raises(ValueError, match=r"demo 0: non-finite value nan at time step 0, DoF 14 "
                                         r".*missing='interpolate'"):
        Demonstrations(Y, d.times, observed=d.observed)
    with pytest.raises(ValueError, match="missing must be one of"):
        Demonstrations(Y, d.times, observed=d.observed, missing="drop")
    Y[4][3, 2] = float("inf")
    with pytest.raises(ValueError, match=r"demo 4: non-finite value inf") as err:
        Demonstrations(Y, d.times, observed=d.observed, missing="interpolate")
    assert "interpolate'" not in str(err.value).split("non-finite")[1]


def test_interpolated_demonstrations_record_what_they_filled(caplog):
    d, Y = _gapped()
    with caplog.at_level(logging.INFO, logger="torchpromp.data.demonstrations"):
        dd = Demonstrations(Y, d.times, observed=d.observed, labels=d.labels,
                            missing="interpolate")
    assert "filled 65 missing entries" in caplog.text
    assert "longest gap" in caplog.text and "demo 2" in caplog.text
    assert [int(m.sum()) for m in dd.filled[:4]] == [3, 2, 60, 0]
    assert all(torch.isfinite(y).all() for y in dd.trajectories)
    for y, y0, m in zip(dd.trajectories, Y, dd.filled):
        assert torch.equal(y[~m], y0[~m])
    assert dd[[0, 2]].filled[1].sum() == 60
    assert dd[[3, 4]].filled is None
    assert Demonstrations(d.trajectories, d.times, missing="interpolate").filled is None


def test_gaps_change_only_the_weights_near_them():
    d, Y = _gapped()
    dd = Demonstrations(Y, d.times, observed=d.observed, missing="interpolate")
    model = tp.InteractionProMP(n_components=2, n_basis=15, reg_covar=1e-2, obs_noise=1e-3)
    W_full = model.project(d).reshape(len(d), 24, 15)
    W_gap = model.project(dd).reshape(len(d), 24, 15)
    rel = (W_gap - W_full).abs() / W_full.std(0)           # in units of the demos' spread
    changed = torch.zeros(len(d), 24, dtype=torch.bool)
    changed[2, 0:3] = changed[0, 14] = changed[1, 20] = True
    assert torch.equal(W_full[~changed], W_gap[~changed])   # other DoFs and demos: exact
    centers = torch.linspace(0, 1, 15, dtype=torch.float64)
    z = d.phases()[2]
    far = (centers < z[20] - 0.25) | (centers > z[39] + 0.25)   # the gap is at z[20:40]
    assert float(rel[2, 0:3][:, far].max()) < 1e-2
    assert float(rel[2, 0:3][:, ~far].max()) > 0.05         # the gap itself is a change
    assert float(rel.mean()) < 1e-2


def write(path, text):
    path.write_text(text, encoding="utf-8")


def test_csv_cells_left_empty_or_nan_are_missing_samples(tmp_path):
    write(tmp_path / "a.csv", "time,a,b\n0,1,2\n1,,4\n2,3,nan\n3,4,8\n")
    write(tmp_path / "b.csv", "time,a,b\n0,1,2\n1,2,3\n")
    with pytest.raises(ValueError, match=r"a\.csv, line 3, column 'a': empty cell.*"
                                         r"missing='interpolate'"):
        demonstrations_from_csv_dir(tmp_path)
    d = demonstrations_from_csv_dir(tmp_path, missing="interpolate")
    assert d.trajectories[0].tolist() == [[1.0, 2.0], [2.0, 4.0], [3.0, 6.0], [4.0, 8.0]]
    assert d.filled[0].nonzero().tolist() == [[1, 0], [2, 1]]
    assert not d.filled[1].any()
    again = Demonstrations.from_csv_dir(tmp_path, missing="interpolate")
    assert torch.equal(again.trajectories[0], d.trajectories[0])
    write(tmp_path / "c.csv", "time,a,b\n0,1,2\n,2,3\n")          # the time is never missing
    with pytest.raises(ValueError, match=r"c\.csv, line 3, column 'time': empty cell$"):
        demonstrations_from_csv_dir(tmp_path, missing="interpolate")
    write(tmp_path / "c.csv", "time,a,b\n0,1,inf\n1,2,3\n")
    with pytest.raises(ValueError, match=r"c\.csv, line 2, column 'b': non-finite value 'inf'"):
        demonstrations_from_csv_dir(tmp_path, missing="interpolate")
    with pytest.raises(ValueError, match="missing must be one of"):
        demonstrations_from_csv_dir(tmp_path, missing="zero")


def test_config_checks_data_missing(tmp_path):
    from hydra import compose, initialize_config_dir

    from torchpromp.pipeline.cli import CONFIG_DIR
    write(tmp_path / "a.csv", "time,human_x,robot_q\n0,1,2\n1,,3\n")
    base = ["data=csv_dir", f"data.path={tmp_path}", "data.observed=[human_x]"]
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        bad = compose("train", [*base, "data.missing=zero"])
        ok = compose("train", [*base, "data.missing=interpolate"])
    with pytest.raises(ConfigError, match=r"data.missing: 'zero' is not one of"):
        validate_config(bad, "train", cuda_count=0, cpu_count=2)
    validate_config(ok, "train", cuda_count=0, cpu_count=2)
    assert ok.data.missing == "interpolate"
    from hydra.utils import instantiate
    demos = instantiate(ok.data)                        # what torchpromp-train loads
    assert demos.trajectories[0][:, 0].tolist() == [1.0, 1.0]
    assert demos.filled[0].nonzero().tolist() == [[1, 0]]


def test_a_gap_over_a_quarter_of_its_demo_is_warned_about_a_shorter_one_is_not():
    import warnings

    t = torch.linspace(0.0, 2.0, 201, dtype=torch.float64)
    base = torch.stack([torch.sin(t), torch.cos(t)], 1)
    short, long = base.clone(), base.clone()
    short[50:96, 1] = float("nan")                       # 0.47 s of 2 s: 23.5 %
    long[40:121, 0] = float("nan")                       # 0.82 s: 41 %
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Demonstrations([base, short], [t, t], missing="interpolate")
    with pytest.warns(UserWarning, match=r"demo 1, DoF 'dof0': 0\.82 s \(41 % of the demo\) "
                                         r"from time step 40") as said:
        Demonstrations([base, long, short], [t, t, t], missing="interpolate",
                       dof_names=["dof0", "dof1"])
    assert len(said) == 1 and "demo 2" not in str(said[0].message)
