"""E10 (E5 with phase estimation) in quick mode: keys, JSON, figures, registration, and
the property it is about (the speed no longer changes the result much)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import check_figures
from torchpromp.pipeline.experiments import runner as ex

pytestmark = pytest.mark.usefixtures("one_thread")


def test_e10_quick(tmp_path):
    res = ex.run_experiment("e10_phase", tmp_path, quick=True)
    json.dumps(res)
    assert res["figures"] == ["e10_error.png", "e10_recognition.png"]
    check_figures(res, tmp_path)
    assert not list(tmp_path.glob("e5_*.png"))          # E5's side run writes elsewhere
    rates = res["speed_factors"]
    assert rates == [0.75, 1.0, 1.25, 1.5]
    for key in ("error_m", "error_std_m", "correct_task_prob", "recognition_rate",
                "e5_error_m", "e5_correct_task_prob", "alpha_rel_error", "t0_abs_error_s",
                "alpha_std", "alpha_bias", "error_ratio_to_rate_1",
                "true_timing_correct_task_prob", "flat_prior_correct_task_prob",
                "flat_prior_rival_alpha_ratio"):
        assert len(res[key]) == len(rates), key
        assert all(np.isfinite(res[key])), key
    assert all(0 <= p <= 1 + 1e-9 for p in res["correct_task_prob"])
    assert res["error_ratio_to_rate_1"][1] == pytest.approx(1.0)
    assert isinstance(res["target_met"], bool)
    # E5 knows each test demo's true duration and start (an oracle timing); estimating both
    # from 10 early samples must stay close to it on average over the speeds (quick data:
    # 4 demos per task; the full-size numbers are in the README)
    assert np.mean(res["error_m"]) < 1.5 * np.mean(res["e5_error_m"])
    assert res["speed_prior_std"] == "auto" and res["speed_prior_floor"] == 0.05
    # the cause of the misses (docs/notes/experiments.md): at the true timing the tasks are told apart; with
    # the timing unknown, a wrong task explains the same early samples at a slower speed
    assert min(res["true_timing_correct_task_prob"]) > 0.95
    assert min(res["true_timing_correct_task_prob"]) > max(res["flat_prior_correct_task_prob"])
    assert min(res["flat_prior_rival_alpha_ratio"]) > 1.0
    assert all(abs(b) <= e + 1e-12 for b, e in zip(res["alpha_bias"], res["alpha_rel_error"]))
    # registration: listed in EXPERIMENTS, the report row and the JSON keys
    assert ex.EXPERIMENTS["E10"] is ex.e10_phase
    assert f"target met: {res['target_met']}" in ex.summary("E10", res)
    assert ex.paper_json({"E10": res})["E10"]["speed_factors"] == rates
