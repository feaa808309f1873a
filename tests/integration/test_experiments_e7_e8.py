"""E7 (via-points + PI^2, Fig. 18-19) and E8 (inverse dynamics, Fig. 20) in quick mode:
they run through the runner, return their documented keys (JSON-serializable), write
figures, show the paper's qualitative effects, and reach paper.json / paper.md."""

from __future__ import annotations

import json

import pytest

from tests.conftest import check_figures
from torchpromp.pipeline.experiments import runner as ex

pytestmark = pytest.mark.usefixtures("one_thread")


def test_e7_quick(tmp_path):
    res = ex.run_experiment("E7", tmp_path, quick=True)
    json.dumps(res)
    check_figures(res, tmp_path)
    assert set(res["figures"]) == {"e7_letters.png", "e7_cost.png"}
    curves = res["cost_by_iteration"]
    assert set(curves) == {"prior", "posterior", "straight_line"}
    assert all(len(c) == res["n_iter"] + 1 for c in curves.values())
    # the via-point posterior starts cheaper than the prior mean (less collision)
    assert curves["posterior"][0] < curves["prior"][0]
    assert res["collision_by_start"]["posterior"] < res["collision_by_start"]["prior"]
    assert res["deviation_by_start"]["prior"] == 0.0
    # PI^2 lowers the cost from every start; the informed starts end lowest
    for c in curves.values():
        assert c[-1] < c[0]
    assert max(curves["prior"][-1], curves["posterior"][-1]) < curves["straight_line"][-1]
    it = res["iterations_to_converge"]
    assert it["posterior"] is not None and it["prior"] is not None
    assert it["posterior"] <= it["prior"]
    assert 0.0 <= res["viapoint"]["phase"] <= 1.0


def test_e7_is_deterministic(tmp_path):
    a = ex.e7_pi2(tmp_path / "a", quick=True, n_iter=4)
    b = ex.e7_pi2(tmp_path / "b", quick=True, n_iter=4)
    assert a["cost_by_iteration"] == b["cost_by_iteration"]


def test_e8_quick(tmp_path):
    res = ex.run_experiment("E8", tmp_path, quick=True)
    json.dumps(res)
    check_figures(res, tmp_path)
    assert res["figures"] == ["e8_inverse_dynamics.png"]
    assert res["n_states"] == 8 and len(res["state_phases"]) == 8
    assert res["pd_torque_error_m"] < res["pd_error_m"] / 3
    assert res["ideal_torque_error_m"] < res["pd_torque_error_m"]
    assert res["paper_pd_error_m"] == 0.153


def test_e7_e8_in_the_paper_report(tmp_path):
    ex.run_all(tmp_path, quick=True, experiments=("E7", "E8"), progress=False)
    paper = json.loads((tmp_path / "paper.json").read_text())
    assert set(paper["E7"]["cost_by_iteration"]) == {"prior", "posterior", "straight_line"}
    for f in ("pd_error_m", "pd_torque_error_m"):
        assert isinstance(paper["E8"][f], float)
    md = (tmp_path / "paper.md").read_text()
    assert "| E7 |" in md and "| E8 |" in md and "![E8](e8_inverse_dynamics.png)" in md


@pytest.mark.parametrize("exp,name", [("e7_pi2", "E7"), ("e8_inverse_dynamics", "E8")])
def test_configs_compose(exp, name, tmp_path):
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    configs = Path(__file__).resolve().parents[2] / "configs"
    with initialize_config_dir(str(configs), version_base="1.3", job_name="test"):
        cfg = compose("evaluate", overrides=[f"experiment={exp}", f"hydra.run.dir={tmp_path}"])
    assert cfg.experiment_name == name and cfg.quick is False
    assert ex.EXPERIMENTS[name].__name__ == exp
