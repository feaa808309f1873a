"""The paper's experiments (torchpromp.experiments) in quick mode: each runs, returns its
keys (JSON-serializable) and writes non-empty PNG figures; run_all writes paper.md/json."""

from __future__ import annotations

import json

import pytest

from tests.conftest import check_figures
from torchpromp.pipeline.experiments import runner as ex

KEYS = {
    "E1": ["max_error_m", "mean_error_m", "errors_m", "paper_max_error_m"],
    "E2": ["rms_by_n_components", "rms_std_by_n_components", "selected_n_components",
           "recognition_rate"],
    "E3": ["n_demos", "promp_error_m", "nn_error_m", "promp_error_std_m", "nn_error_std_m"],
    "E4": ["rms_by_n_components", "rms_std_by_n_components"],
    "E5": ["speed_factors", "error_m", "correct_task_prob", "end_traj_error_m"],
}


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.mark.parametrize("name", ["E1", "E2", "E3", "E4", "E5"])
def test_experiment_quick(name, tmp_path):
    res = ex.run_experiment(name, tmp_path, quick=True)
    for key in KEYS[name]:
        assert key in res, key
    json.dumps(res)
    check_figures(res, tmp_path)
    if name == "E5":
        assert res["speed_factors"] == [0.75, 1.0, 1.25, 1.5]
        assert len(res["error_m"]) == len(res["correct_task_prob"]) == 4
        assert all(0.0 <= p <= 1.0 + 1e-9 for p in res["correct_task_prob"])
    if name == "E3":
        assert len(res["promp_error_m"]) == len(res["nn_error_m"]) == len(res["n_demos"])


def test_run_experiment_names():
    assert ex.experiment_key("e2") == "E2"
    assert ex.experiment_key("e2_toolbox") == "E2"
    assert ex.experiment_key("E5_SPEED") == "E5"
    with pytest.raises(ValueError, match="unknown experiment"):
        ex.experiment_key("E99")


def test_select_n_components_rule():
    from torchpromp.pipeline.model_selection import smallest_within_tolerance as rule

    assert rule([1, 2, 3, 4], [1.0, 0.5, 0.42, 0.41]) == 3
    assert rule([1, 2, 3], [1.0, 0.5, 0.6]) == 2
    assert rule([1, 2, 3], [float("nan"), 0.5, 0.49]) == 2


def test_e1_full_size_accuracy(tmp_path):
    # the full E1 is cheap: 9 training demos, 11 test reaches
    res = ex.e1_reaching(tmp_path)
    assert len(res["errors_m"]) == 11
    assert res["max_error_m"] < 0.05


@pytest.mark.slow
def test_run_all_quick_writes_paper_files(tmp_path):
    res = ex.run_all(tmp_path, quick=True)
    paper = json.loads((tmp_path / "paper.json").read_text())
    for key, fields in KEYS.items():
        for f in fields:
            if f in ("mean_error_m", "errors_m", "paper_max_error_m", "promp_error_std_m",
                     "nn_error_std_m", "rms_std_by_n_components"):
                continue
            assert f in paper[key], (key, f)
    md = (tmp_path / "paper.md").read_text()
    for key in KEYS:
        assert f"| {key} |" in md
    assert "![E1](e1_posterior.png)" in md
    assert res["total_seconds"] > 0


def test_one_module_per_experiment_and_aliases():
    import importlib

    import torchpromp.pipeline.experiments as pkg

    assert {"E1", "E2", "E3", "E4", "E5"} <= set(pkg.EXPERIMENTS)
    for key, mod in [("E1", "e1_reaching"), ("E2", "e2_toolbox"), ("E3", "e3_nearest_neighbor"),
                     ("E4", "e4_pole"), ("E5", "e5_speed")]:
        m = importlib.import_module(f"torchpromp.pipeline.experiments.{mod}")
        assert pkg.EXPERIMENTS[key] is getattr(m, mod) is getattr(ex, mod)
    import torchpromp as tp

    old = tp.experiments                      # the flat-layout alias
    for name in ("EXPERIMENTS", "run_all", "run_experiment",
                 "first_idx", "N_OBS"):
        assert getattr(old, name) is getattr(ex, name), name
    for name in ("rms", "joint_rms", "cartesian_metrics", "predict_inferred", "loocv",
                 "fit_subsets", "component_labels", "evaluate_model", "observation_indices"):
        assert callable(getattr(tp.evaluation, name)), name


def test_run_all_logs_and_shows_progress(tmp_path, monkeypatch, caplog):
    import io
    import logging

    from torchpromp.pipeline import progress

    bars = []

    def recording_bar(total, desc, enabled=True, rank=None, unit="it", delay=None):
        bar = progress.progress_bar(total, desc, enabled, rank, unit, delay=0.0)
        if hasattr(bar, "fp"):
            bar.fp = io.StringIO()
        bars.append(bar)
        return bar

    monkeypatch.setattr(ex, "progress_bar", recording_bar)
    with caplog.at_level(logging.INFO, logger="torchpromp.pipeline.experiments"):
        res = ex.run_all(tmp_path, quick=True, experiments=("E1",))
    assert bars and bars[0].n == bars[0].total == 1
    assert "E1 done" in caplog.text and "paper.md" in caplog.text
    assert (tmp_path / "paper.md").exists() and res["E1"]["seconds"] > 0
