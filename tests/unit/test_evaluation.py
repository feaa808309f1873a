"""torchpromp.evaluation: metrics on known inputs, batched predictions and LOOCV against
plain loops of separate fits, and the checkpoint report of evaluate_model."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from conftest import two_task_demos

import torchpromp as tp
from torchpromp.pipeline.evaluation import (
    cartesian_metrics,
    component_labels,
    evaluate_model,
    fit_subsets,
    joint_rms,
    loocv,
    observation_indices,
    predict_inferred,
    rms,
)
from torchpromp.pipeline.quality import fitted_quality
from torchpromp.pipeline.report import baselines_markdown

# numeric regularization: these tests check that batched fits equal separate ones exactly
KW = {"n_basis": 6, "n_init": 2, "max_iter": 50, "random_state": 3, "reg_covar": 1e-2,
      "obs_noise": 1e-3}
AUTO_KW = {"n_basis": 6, "n_init": 2, "max_iter": 50, "random_state": 3}


pytestmark = pytest.mark.usefixtures("one_thread")


# --------------------------------------------------------------------------- metrics
def test_rms_known_values():
    assert float(rms(torch.tensor([1.0, -1.0, 1.0, -1.0]), 0.0)) == pytest.approx(1.0)
    assert float(rms([[3.0, 4.0]], [[0.0, 0.0]])) == pytest.approx(math.sqrt(12.5))
    # NaN entries are ignored
    assert float(rms([2.0, math.nan], [0.0, 0.0])) == pytest.approx(2.0)
    per_row = rms(torch.tensor([[1.0, 1.0], [2.0, 2.0]]), 0.0, dim=-1)
    assert torch.allclose(per_row, torch.tensor([1.0, 2.0], dtype=torch.float64))
    jr = joint_rms([torch.ones(3, 2), torch.zeros(5, 2)], [torch.zeros(3, 2), torch.zeros(5, 2)])
    assert jr.tolist() == pytest.approx([1.0, 0.0])


class ShiftRobot:
    """A fake 'robot': the end effector is the first three joints."""

    dtype = torch.float64

    def __call__(self, q):
        return q[..., :3]


def test_cartesian_metrics_known_values():
    truth = [torch.zeros(4, 7), torch.zeros(2, 7)]
    pred = [torch.zeros(4, 7), torch.zeros(2, 7)]
    pred[0][:, 0] = torch.tensor([0.0, 0.0, 3.0, 4.0])   # distances 0, 0, 3, 4
    pred[1][:, 1] = torch.tensor([1.0, 2.0])
    cm = cartesian_metrics(ShiftRobot(), pred, truth)
    assert cm["mean"].tolist() == pytest.approx([7 / 4, 1.5])
    assert cm["rms"].tolist() == pytest.approx([math.sqrt(25 / 4), math.sqrt(2.5)])
    assert cm["final"].tolist() == pytest.approx([4.0, 2.0])


def test_cartesian_metrics_lwr4_zero_for_identical():
    robot = tp.kinematics.load_robot("kuka_lwr4")
    q = [0.3 * torch.randn(5, 7, generator=torch.Generator().manual_seed(0))]
    cm = cartesian_metrics(robot, q, q)
    assert float(cm["mean"][0]) == 0.0


def test_observation_indices():
    assert observation_indices(10, 1.0).tolist() == list(range(10))
    assert observation_indices(10, 0.4).tolist() == [0, 1, 2, 3]
    assert observation_indices(10, 0.01).tolist() == [0]
    assert observation_indices(10, samples="last").tolist() == [9]
    assert observation_indices(10, samples=[2, 5]).tolist() == [2, 5]
    thin = observation_indices(101, 1.0, n_obs=5).tolist()
    assert thin == [0, 25, 50, 75, 100]
    with pytest.raises(ValueError):
        observation_indices(10, 0.0)


def test_component_labels_majority():
    # 4 demos, 2 components: demos 0,1 (label 1) -> component 0; demos 2,3 (label 0) -> 1
    resp = torch.tensor([[[0.9, 0.1], [0.8, 0.2], [0.1, 0.9], [0.3, 0.7]]],
                        dtype=torch.float64)
    mask = torch.ones(1, 4, dtype=torch.float64)
    lab = component_labels(resp.log(), mask, [1, 1, 0, 0])
    assert lab.tolist() == [[1, 0]]
    # masked-out demos do not vote
    mask2 = torch.tensor([[1.0, 0.0, 0.0, 1.0]], dtype=torch.float64)
    assert component_labels(resp.log(), mask2, [1, 0, 0, 1]).tolist() == [[1, 1]]
    # a component (a task the scored demos lack) holding under half a demo gets no label
    resp3 = torch.tensor([[[0.9, 0.05, 0.05], [0.8, 0.1, 0.1], [0.1, 0.8, 0.1],
                           [0.2, 0.7, 0.1]]], dtype=torch.float64)
    assert component_labels(resp3.log(), mask, [1, 1, 0, 0]).tolist() == [[1, 0, -1]]


# --------------------------------------------------------------------------- prediction
def test_predict_inferred_batched_equals_single_queries():
    demos = two_task_demos()
    model = tp.InteractionProMP(n_components=2, **KW).fit(demos)
    for fraction in (1.0, 0.4):
        p = predict_inferred(model, demos, fraction, max_bytes=2e5)   # forces several chunks
        for i, (y, z) in enumerate(zip(demos.trajectories, demos.phases())):
            n = max(1, round(fraction * len(z)))
            ref = model.predict(z[:n], y[:n, :1], z)
            assert torch.allclose(p.mean[i], ref, atol=1e-10, rtol=0)
            assert torch.allclose(p.probs[i], model.recognize(z[:n], y[:n, :1]), atol=1e-10)
    # mixture mode = mean of the moment-matched mixture
    pm = predict_inferred(model, demos[3], 0.3, mode="mixture")
    y, z = demos.trajectories[3], demos.phases()[3]
    n = round(0.3 * len(z))
    ref = model.condition(z[:n], y[:n, :1]).trajectory(z, model.inferred, mode="mixture").mean
    assert pm.mean.shape == (len(z), 2)
    assert torch.allclose(pm.mean, ref, atol=1e-10)


def test_predict_inferred_observed_phases_and_samples():
    demos = two_task_demos()
    model = tp.InteractionProMP(n_components=1, **KW).fit(demos)
    y, z = demos.trajectories[0], demos.phases()[0]
    wrong = (1.3 * z).clamp(0, 1)
    idx = torch.tensor([1, 4, 7])
    p = predict_inferred(model, demos[0], observed_phases=[1.3 * z], samples=[idx])
    ref = model.predict(wrong[idx], y[idx, :1], z)
    assert torch.allclose(p.mean, ref, atol=1e-10)
    last = predict_inferred(model, demos[0], samples="last")
    assert torch.allclose(last.mean, model.predict(z[-1:], y[-1:, :1], z), atol=1e-10)


# --------------------------------------------------------------------------- batched fits
def _loop_fit(demos, keep, K, kw=KW):
    return tp.InteractionProMP(n_components=K, **kw).fit(demos[keep])


def test_fit_subsets_equals_separate_fits():
    demos = two_task_demos()
    M = len(demos)
    rng = np.random.default_rng(1)
    masks = torch.zeros(4, M, dtype=torch.float64)
    for b in range(4):
        masks[b, rng.choice(M, size=6 + b, replace=False)] = 1.0
    fits = fit_subsets(demos, masks, 2, KW, max_bytes=1)          # one subset per EM chunk
    fits_one = fit_subsets(demos, masks, 2, KW)                    # all subsets in one EM
    for b in range(4):
        keep = masks[b].nonzero().reshape(-1).tolist()
        ref = _loop_fit(demos, keep, 2)
        for f in (fits, fits_one):
            got = f.models[b]
            assert got.n_iter_ == ref.n_iter_
            for name in ("weights_", "means_", "covariances_", "reg_", "obs_noise_",
                         "velocity_noise_", "duration_"):
                assert torch.allclose(getattr(got, name), getattr(ref, name), atol=1e-8,
                                      rtol=0), name
            assert got.lower_bound_ == pytest.approx(ref.lower_bound_, abs=1e-8)


def test_fit_subsets_reports_too_small_subsets():
    demos = two_task_demos()
    masks = torch.ones(2, len(demos), dtype=torch.float64)
    masks[1, 1:] = 0.0                                              # one demo, K = 2
    fits = fit_subsets(demos, masks, 2, KW)
    assert fits.models[0] is not None and fits.errors[0] == ""
    assert fits.models[1] is None and "fewer than the 2" in fits.errors[1]
    assert torch.isnan(fits.log_resp[1]).all()


def test_fit_subsets_auto_chooses_once_and_equals_preset_fits(make_two_task_demos):
    """With "auto" regularization the choice is made once on all demos; every subset fit
    then equals a separate fit preset with that choice."""
    demos = make_two_task_demos()
    M = len(demos)
    masks = torch.ones(3, M, dtype=torch.float64)
    for b in range(3):
        masks[b, b] = 0
    fits = fit_subsets(demos, masks, 2, AUTO_KW)
    choice = tp.InteractionProMP(n_components=2, **AUTO_KW).fit(demos).selected_values()
    for b in range(3):
        keep = [i for i in range(M) if masks[b, i] > 0]
        ref = tp.InteractionProMP(n_components=2, **AUTO_KW).preset_selection(choice)
        ref.fit(demos[keep])
        got = fits.models[b]
        assert got.selected_values() == choice
        assert torch.allclose(got.covariances_, ref.covariances_, atol=1e-8, rtol=1e-6)
        assert torch.allclose(got.obs_noise_, ref.obs_noise_, rtol=1e-10)


def test_loocv_batched_equals_python_loop():
    demos = two_task_demos(n_per_task=(4, 4))
    M = len(demos)
    res = loocv(demos, [1, 2], KW, fraction=0.6)
    for j, K in enumerate([1, 2]):
        rms_loop, acc_loop, prob_loop = [], [], []
        for b in range(M):
            keep = [i for i in range(M) if i != b]
            model = _loop_fit(demos, keep, K)
            y, z = demos.trajectories[b], demos.phases()[b]
            n = max(1, round(0.6 * len(z)))
            pred = model.predict(z[:n], y[:n, :1], z)
            rms_loop.append(float((pred - y[:, 1:]).pow(2).mean().sqrt()))
            # component -> majority label of its training demos (soft responsibilities)
            W = model.project(demos[keep])
            logp = torch.stack([torch.distributions.MultivariateNormal(
                model.means_[k], model.covariances_[k]).log_prob(W)
                for k in range(K)], -1) + model.weights_.log()
            r = (logp - logp.logsumexp(-1, keepdim=True)).exp()
            votes = r.T @ torch.nn.functional.one_hot(demos.labels[keep], 2).double()
            lab = votes.argmax(-1)
            pr = model.recognize(z[:n], y[:n, :1])
            acc_loop.append(float(lab[pr.argmax()] == demos.labels[b]))
            prob_loop.append(float(pr[lab == demos.labels[b]].sum()))
        assert res["rms_per_fold"][j] == pytest.approx(rms_loop, abs=1e-8)
        assert res["rms"][j] == pytest.approx(np.mean(rms_loop), abs=1e-8)
        assert res["rms_std"][j] == pytest.approx(np.std(rms_loop), abs=1e-8)
        assert res["recognition_accuracy_per_fold"][j] == acc_loop
        assert res["correct_prob_per_fold"][j] == pytest.approx(prob_loop, abs=1e-8)
    assert res["n_failed"] == [0, 0]
    json.dumps(res)


def test_loocv_recognizes_two_tasks():
    demos = two_task_demos()
    res = loocv(demos, [2], KW)
    assert res["recognition_accuracy"][0] == 1.0
    assert res["rms"][0] < 0.1


# --------------------------------------------------------------------------- report
@pytest.fixture(scope="module")
def toolbox_small():
    return tp.sim.toolbox(seed=0, n_demos=(3, 3, 3))


def test_evaluate_model_writes_reports(tmp_path):
    demos = two_task_demos()
    model = tp.InteractionProMP(n_components=2, **KW).fit(demos)
    res = evaluate_model(model, demos, out_dir=tmp_path, fractions=(1.0, 0.4))
    for name in ("results.json", "results.md", "prior_component0.png", "prior_component1.png",
                 "posterior_example.png", "baselines.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    loaded = json.loads((tmp_path / "results.json").read_text())
    assert loaded["reconstruction"]["1.0"]["joint_rms"] == pytest.approx(
        res["reconstruction"]["1.0"]["joint_rms"])
    assert loaded["recognition"]["1.0"]["accuracy"] == 1.0
    assert res["rms"] == loaded["reconstruction"]["1.0"]["joint_rms"]
    assert res["recognition_accuracy"] == 1.0
    assert sorted(loaded["recognition"]["component_labels"]) == [0, 1]
    md = (tmp_path / "results.md").read_text()
    assert "| observed fraction | metric | value |" in md and "joint_rms" in md
    assert "![posterior_example](posterior_example.png)" in md


def test_evaluate_model_cartesian_error_on_kuka(tmp_path, toolbox_small):
    demos = toolbox_small
    model = tp.InteractionProMP(n_components=3, n_basis=8, n_init=1).fit(demos)
    res = evaluate_model(model, demos, evaluations=("reconstruction", "recognition"),
                         out_dir=tmp_path, fractions=(0.4,), n_obs=30)
    rec = res["reconstruction"]["0.4"]
    assert rec["cartesian_mean_m"] > 0 and rec["cartesian_final_m"] >= 0   # LWR 4+ FK (auto)
    assert res["cartesian_error_m"] == rec["cartesian_mean_m"]
    assert 0.0 <= res["recognition"]["0.4"]["accuracy"] <= 1.0
    assert json.loads((tmp_path / "results.json").read_text())["n_demos"] == 9


def test_evaluate_model_without_labels_or_robot(tmp_path):
    demos = two_task_demos()
    demos.labels = None
    model = tp.InteractionProMP(n_components=2, **KW).fit(demos)
    res = evaluate_model(model, demos, evaluations=("reconstruction", "recognition"),
                         out_dir=tmp_path)
    assert res["recognition"] is None
    assert "cartesian_mean_m" not in res["reconstruction"]["1.0"]
    assert (tmp_path / "results.md").read_text().count("no labels") == 1
    with pytest.raises(ValueError):
        evaluate_model(model, demos, evaluations=("nope",), out_dir=tmp_path)
    # every DoF observed: nothing to reconstruct, said before anything is written
    everything = tp.Demonstrations(demos.trajectories, observed=list(range(demos.n_dofs)))
    full = tp.InteractionProMP(n_components=2, **KW).fit(everything)
    with pytest.raises(ValueError, match="no inferred DoFs"):
        evaluate_model(full, everything, evaluations=("reconstruction",),
                       out_dir=tmp_path / "none")
    assert not (tmp_path / "none").exists()


def test_evaluate_model_reports_the_baselines(tmp_path):
    demos = two_task_demos()
    train, test = demos[list(range(0, len(demos), 2))], demos[list(range(1, len(demos), 2))]
    model = tp.InteractionProMP(n_components=2, **KW).fit(train)
    res = evaluate_model(model, test, evaluations=("reconstruction",), out_dir=tmp_path,
                         fractions=(0.5,), train_demos=train)
    e = res["reconstruction"]["0.5"]
    q = fitted_quality(model, test, train, 0.5)
    assert e["prior_rms"] == q["rms_prior"] and e["nn_rms"] == q["rms_nn"]
    assert e["conditioned_vs_prior"] * e["prior_rms"] == pytest.approx(e["joint_rms"], rel=1e-9)
    assert e["coverage_95"] == q["coverage"][0.95]
    assert (res["rms_vs_prior"], res["rms_vs_nn"], res["coverage_95"]) == (
        e["conditioned_vs_prior"], e["conditioned_vs_nn"], e["coverage_95"])
    md = (tmp_path / "results.md").read_text()
    assert "## Against the baselines" in md and "nearest training demo" in md
    # the RMS per inferred DoF: with one inferred DoF it is the joint RMS itself
    names = [model.dof_names[d] for d in model.inferred]
    assert list(e["rms_per_dof"]) == names == ["r1", "r2"]
    assert "RMS per inferred DoF (each in its own units): r1 " in md
    # with one inferred DoF it is the joint RMS itself
    one = [tp.Demonstrations([y[:, :2] for y in d.trajectories], d.times, dof_names=["h", "r1"],
                             observed=[0], labels=d.labels) for d in (train, test)]
    m1 = tp.InteractionProMP(n_components=2, **KW).fit(one[0])
    e1 = evaluate_model(m1, one[1], evaluations=("reconstruction",), out_dir=tmp_path / "one",
                        fractions=(0.5,))["reconstruction"]["0.5"]
    assert e1["rms_per_dof"]["r1"] == pytest.approx(e1["joint_rms"], rel=1e-12)
    # without training demos: no nearest-neighbour entries
    res = evaluate_model(model, test, evaluations=("reconstruction",), out_dir=tmp_path,
                         fractions=(0.5,))
    assert "nn_rms" not in res["reconstruction"]["0.5"] and "rms_vs_nn" not in res


def test_baselines_markdown_warns_when_conditioning_is_worse_than_the_prior():
    ok = {"0.5": {"conditioned_vs_prior": 0.9, "conditioned_vs_nn": 0.8, "coverage_95": 0.95}}
    bad = {"0.5": {"conditioned_vs_prior": 1.2, "coverage_95": 0.7}}
    assert "worse than the task's mean" not in "\n".join(baselines_markdown(ok))
    text = "\n".join(baselines_markdown(bad))
    assert "1.2 x the RMS" in text and "worse than the task's mean" in text
    assert "coupling_shrinkage=1.0" in text and "70.0 %" in text
    assert baselines_markdown({"1.0": {"joint_rms": 0.1}}) == []
    # worse than replaying the nearest training demo, a band too narrow: said as well
    text = "\n".join(baselines_markdown({"0.3": {"conditioned_vs_prior": 0.9,
                                                  "conditioned_vs_nn": 1.22,
                                                  "coverage_95": 0.874}}))
    assert "nearest training demo predicts better" in text
    assert "band is too narrow here** (87.4 %)" in text and "worse than the task's" not in text
    assert "too narrow" not in "\n".join(baselines_markdown(ok))


# --------------------------------------------------------------------------- progress
class _Recorder:
    """Wraps progress_bar: a real tqdm bar shown at once, into a buffer, kept for checks."""

    def __init__(self):
        self.bars = []

    def __call__(self, total, desc, enabled=True, rank=None, unit="it", delay=None):
        import io

        from torchpromp.pipeline.progress import progress_bar

        bar = progress_bar(total, desc, enabled=enabled, rank=rank, unit=unit, delay=0.0)
        if hasattr(bar, "fp"):
            bar.fp = io.StringIO()
        self.bars.append(bar)
        return bar


def test_progress_bar_off_rank_and_delay(monkeypatch):
    pytest.importorskip("tqdm")
    from torchpromp.pipeline.progress import DELAY_SECONDS, NullBar, progress_bar

    assert isinstance(progress_bar(10, "x", enabled=False), NullBar)
    assert isinstance(progress_bar(10, "x", rank=1), NullBar)
    monkeypatch.setenv("RANK", "2")
    assert isinstance(progress_bar(10, "x"), NullBar)
    monkeypatch.delenv("RANK")
    bar = progress_bar(10, "x")              # pytest's stderr is not a terminal: delayed
    assert not isinstance(bar, NullBar) and bar.delay == DELAY_SECONDS
    bar.close()


def test_em_progress_bar_ends_at_iterations_run(monkeypatch):
    from torchpromp.pipeline import training

    rec = _Recorder()
    monkeypatch.setattr(training, "progress_bar", rec)
    demos = two_task_demos()
    model = training.fit(tp.InteractionProMP(n_components=2, **{**KW, "max_iter": 100}), demos)
    (bar,) = rec.bars
    assert model.n_iter_ < 100
    assert bar.n == bar.total == model.n_iter_
    training.fit(tp.InteractionProMP(n_components=2, **KW), demos, progress=False)
    assert len(rec.bars) == 2 and rec.bars[1].n == rec.bars[1].total


def test_sharded_fit_learns_the_same_speed_prior_as_fit():
    """``training.fit`` (the Fabric path, here on one process) sets each component's speed
    prior exactly as ``InteractionProMP.fit`` does."""
    from torchpromp.pipeline import training

    demos = two_task_demos()
    a = training.fit(tp.InteractionProMP(n_components=2, **KW), demos, progress=False)
    b = tp.InteractionProMP(n_components=2, **KW).fit(demos)
    assert a.speed_log_means_ == pytest.approx(b.speed_log_means_, rel=1e-9, abs=1e-12)
    assert a.speed_log_stds_ == pytest.approx(b.speed_log_stds_, rel=1e-9)
    assert a.duration_log_std_ == pytest.approx(b.duration_log_std_, rel=1e-9)
    assert len(a.speed_log_means_) == 2 and a.speed_log_means_[0] != a.speed_log_means_[1]
    assert a.component_labels_ == b.component_labels_ and sorted(a.component_labels_) == [0, 1]


def test_loocv_progress_counts_folds_times_k(monkeypatch):
    from torchpromp.pipeline import crossval

    rec = _Recorder()
    monkeypatch.setattr(crossval, "progress_bar", rec)
    demos = two_task_demos(n_per_task=(3, 3))
    loocv(demos, [1, 2], KW)
    (bar,) = rec.bars
    assert bar.total == bar.n == 2 * len(demos)


def test_fit_subsets_silences_only_convergence_warnings():
    import warnings

    demos = two_task_demos(n_per_task=(3, 3))
    masks = torch.ones(1, len(demos), dtype=torch.float64)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fits = fit_subsets(demos, masks, 2, {**KW, "max_iter": 1})   # stops unconverged
    assert fits.models[0] is not None and not fits.models[0].converged_
    assert not [w for w in caught if issubclass(w.category, tp.ConvergenceWarning)]


def test_choice_summary_names_the_chosen_values():
    from torchpromp.pipeline.training import choice_summary

    demos = two_task_demos()
    model = tp.InteractionProMP(n_components=2, n_basis=8).fit(demos)
    text = choice_summary(model)
    assert f"reg_covar {model.reg_covar_:g}" in text
    assert f"coupling_shrinkage {model.coupling_shrinkage_:g}" in text
    assert f"obs_noise {model.noise_scale_:g} x" in text
    fixed = tp.InteractionProMP(n_components=2, n_basis=8, reg_covar=1e-2, obs_noise=1e-3)
    assert choice_summary(fixed.fit(demos)) == ""
    uncoupled = tp.InteractionProMP(n_components=2, n_basis=8, coupling_shrinkage=1.0)
    assert "predicts each task's mean" in choice_summary(uncoupled.fit(demos))


def test_eval_robot_switches_the_cartesian_error(tmp_path):
    """eval.robot: "auto" uses the KUKA only for DoFs named robot_q1..7; none / null is off."""
    import json

    import torchpromp as tp
    from torchpromp.pipeline.config_schema import EvalConfig
    from torchpromp.pipeline.report import evaluate_model

    demos = tp.Demonstrations.load("toolbox")
    model = tp.InteractionProMP(n_components=3, n_basis=8).fit(demos)
    keys = {}
    for robot in ("auto", "none", None):
        res = evaluate_model(model, demos[[0, 1]], evaluations=["reconstruction"],
                             out_dir=tmp_path / str(robot), robot=robot, fractions=(1.0,))
        keys[robot] = "cartesian_rms_m" in json.dumps(res)
    assert keys == {"auto": True, "none": False, None: False}
    assert EvalConfig().robot == "auto"
