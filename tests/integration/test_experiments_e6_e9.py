"""E6 (Sect. 3.4, Fig. 4-5: Interaction ProMP vs Interaction DMP) and E9 (Appendix,
Fig. 21: smooth alignment vs DTW) in quick mode: keys, JSON, figures and the property each
experiment is about."""

from __future__ import annotations

import json

import pytest

from tests.conftest import check_figures
from torchpromp.pipeline.experiments import runner as ex

pytestmark = pytest.mark.usefixtures("one_thread")


def test_e6_quick(tmp_path):
    res = ex.run_experiment("E6", tmp_path, quick=True)
    json.dumps(res)
    check_figures(res, tmp_path)
    n = len(res["noise_levels"])
    assert n >= 2 and res["noise_levels"][0] == 0.0
    for key in ("promp_rms", "dmp_rms", "dmp_diag_rms", "promp_rms_std", "dmp_rms_std",
                "promp_over_dmp"):
        assert len(res[key]) == n, key
        assert all(v >= 0 for v in res[key]), key
    assert res["n_sparse"] == 4 and len(res["sparse_promp_rms_trials"]) == res["n_trials"]
    # four sparse observations: conditioning on positions beats finite differences (Fig. 4)
    assert res["sparse_promp_rms"] < res["sparse_dmp_rms"]
    # and observing the human helps the ProMP (better than its prior mean)
    assert res["promp_rms"][0] < res["prior_rms"]
    # independent finite-difference accelerations degrade with noise faster than ProMP
    assert (res["dmp_diag_rms"][-1] - res["dmp_diag_rms"][0]
            > res["promp_rms"][-1] - res["promp_rms"][0])
    assert res["paper_promp_over_dmp_max"] == 0.5


def test_e9_quick(tmp_path):
    res = ex.run_experiment("e9_alignment", tmp_path, quick=True)
    json.dumps(res)
    check_figures(res, tmp_path)
    s, d = res["smooth"], res["dtw"]
    for m in (s, d):
        assert len(m["cost_per_demo"]) == res["n_demos"]
    # the Appendix's warp is continuous and never stalls; DTW repeats samples (Fig. 21a)
    assert s["repeated_fraction"] == 0.0 and d["repeated_fraction"] > 0.02
    assert s["max_warp_curvature"] < 0.5
    assert d["max_warp_curvature"] >= 1.0
    assert d["max_step_ratio"] > s["max_step_ratio"]
    assert s["cost"] < d["cost"]
    assert s["warp_error_samples"] < 5.0


def test_registered_in_run_all():
    import inspect

    default = inspect.signature(ex.run_all).parameters["experiments"].default
    assert "E6" in default and "E9" in default
    assert ex.experiment_key("e6_sparse") == "E6" and ex.experiment_key("E9") == "E9"
    for key in ("E6", "E9"):
        assert key in ex.PAPER_CONTEXT
