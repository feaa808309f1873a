"""The live evaluation: the timing estimated from time stamps, against the offline case."""

from __future__ import annotations

import json

import pytest
import torch

import torchpromp as tp
from torchpromp.pipeline.live_quality import live_quality
from torchpromp.pipeline.prediction import observation_indices
from torchpromp.pipeline.report import evaluate_model

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def fitted(one_thread, make_handover_fit):
    return make_handover_fit(3)


def test_one_demo_equals_the_hand_computation(fitted):
    model, test = fitted
    one = test[[2]]
    got = live_quality(model, one, [0.5], n_obs=8, progress=False)["0.5"]
    t, y, z = one.times[0], one.trajectories[0], one.phases()[0]
    idx = observation_indices(y.shape[0], 0.5, None, 8)
    post = tp.condition_with_phase(model, t[idx], y[idx][:, model.observed])
    est = post.phase_estimate
    tr = post.trajectory(((t - est.t0) / (est.alpha * est.duration)).clamp(0, 1),
                         model.inferred)
    truth = y[:, model.inferred]
    assert got["live_rms"] == pytest.approx(float((tr.mean - truth).pow(2).mean().sqrt()),
                                            rel=1e-12)
    off = model.condition(z[idx], y[idx][:, model.observed]).trajectory(z, model.inferred)
    assert got["offline_rms"] == pytest.approx(
        float((off.mean - truth).pow(2).mean().sqrt()), rel=1e-12)
    assert got["alpha_median"] == pytest.approx(est.alpha, rel=1e-6) and got["n_obs"] == 8
    assert got["at_grid_edge"] in (0, 1)
    truth_alpha = float(t[-1] - t[0]) / float(model.duration_)
    assert got["alpha_error_median"] == pytest.approx(abs(est.alpha / truth_alpha - 1))
    cover = float(((tr.mean - truth).abs() <= 1.96 * tr.std).double().mean())
    assert got["live_coverage_95"] == pytest.approx(cover)


def test_evaluate_model_reports_the_live_case(fitted, tmp_path):
    model, test = fitted
    res = evaluate_model(model, test[:4], evaluations=("reconstruction", "live"),
                         out_dir=tmp_path, fractions=(0.5,))
    live = res["live"]["0.5"]
    assert res["live_rms"] == live["live_rms"] > 0
    assert live["live_vs_offline"] == pytest.approx(live["live_rms"] / live["offline_rms"])
    md = (tmp_path / "results.md").read_text()
    assert "## Live: the timing estimated from time stamps" in md
    assert json.loads((tmp_path / "results.json").read_text())["live"]["0.5"] == live
    with pytest.raises(ValueError, match="choose from reconstruction, recognition, figures, live"):
        evaluate_model(model, test[:2], evaluations=("alive",), out_dir=tmp_path)
    torch.testing.assert_close(torch.tensor(live["live_coverage_95"]),
                               torch.tensor(res["live_coverage_95"]))
