"""Regression tests of the hostile-input audit of the simulators, the pipeline, the command
lines and the kinematics (README "Reliability").

Each case was found by probing ``tp.sim.*``, ``torchpromp.pipeline`` (quality, prediction,
metrics, crossval, model selection, plotting, report), ``train.py`` / ``evaluate.py`` and
``tp.kinematics`` with arguments a user plausibly gives: float or string seeds and counts,
NaN durations and rates, negative noise, empty or mismatched data, a model where a factory
belongs, DoFs in another order, NaN targets, misspelled config options, damaged data files.
Before, they crashed deep inside NumPy / torch / Hydra, or returned a silently wrong
result; now each is one ``ValueError`` / ``TypeError`` naming the argument, or the right
result. Valid calls generate bit-identical data.
"""

from __future__ import annotations

import functools
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.pipeline import crossval, metrics, model_selection, plotting, prediction, quality
from torchpromp.pipeline.cli import CONFIG_DIR, check_overrides
from torchpromp.pipeline.report import evaluate_model
from torchpromp.robotics import (
    cartesian_error,
    inverse_kinematics,
    inverse_kinematics_trajectory,
    load_robot,
)

pytestmark = pytest.mark.usefixtures("one_thread")

ROOT = Path(__file__).resolve().parents[2]
NAN = float("nan")
REALISTIC = [tp.sim.two_agent, tp.sim.handover_realistic, tp.sim.weak_coupling]


def same(a, b) -> bool:
    """Bit-identical demonstrations (values, times, labels)."""
    return (len(a) == len(b)
            and all(torch.equal(x, y) for x, y in zip(a.trajectories, b.trajectories))
            and all(torch.equal(x, y) for x, y in zip(a.times, b.times))
            and torch.equal(a.labels, b.labels))


@pytest.fixture(scope="module")
def train():
    return tp.sim.weak_coupling(seed=0, split="train", coupling=0.5)


@pytest.fixture(scope="module")
def test(train):
    return tp.sim.weak_coupling(seed=0, split="test", coupling=0.5)


@pytest.fixture(scope="module")
def model(train):
    return tp.InteractionProMP(n_components=1, n_basis=8).fit(train)


@pytest.fixture(scope="module")
def robot():
    return load_robot("kuka_lwr4")


FACTORY = functools.partial(tp.InteractionProMP, n_components=1, n_basis=8)


# ============================================================================ simulators
@pytest.mark.parametrize("f", REALISTIC)
@pytest.mark.parametrize(("kw", "err", "name"), [
    ({"seed": 1.5}, TypeError, "seed"), ({"seed": "abc"}, TypeError, "seed"),
    ({"seed": True}, TypeError, "seed"), ({"seed": -1}, ValueError, "seed"),
    ({"demos_per_task": 5}, TypeError, "demos_per_task"),
    ({"demos_per_task": (2.5, 4)}, TypeError, "demos_per_task"),
    ({"demos_per_task": (1, 2, 3)}, TypeError, "demos_per_task"),
    ({"noise": NAN}, ValueError, "noise"), ({"noise": math.inf}, ValueError, "noise"),
    ({"duration": NAN}, ValueError, "duration"), ({"duration": math.inf}, ValueError, "duration"),
    ({"rate": NAN}, ValueError, "rate"), ({"coupling": "0.5"}, TypeError, "coupling"),
])
def test_realistic_scenarios_name_the_bad_argument(f, kw, err, name):
    with pytest.raises(err, match=name):
        f(**kw)


@pytest.mark.parametrize(("kw", "err", "name"), [
    ({"n_tasks": 2.5}, TypeError, "n_tasks"), ({"n_tasks": "3"}, TypeError, "n_tasks"),
    ({"n_tasks": None}, TypeError, "n_tasks"), ({"n_dofs": 1.5}, TypeError, "n_dofs"),
    ({"n_tasks": 0}, ValueError, "n_tasks"),
])
def test_two_agent_counts_are_integers(kw, err, name):
    with pytest.raises(err, match=name):
        tp.sim.two_agent(**kw)


def test_valid_seeds_and_counts_give_the_same_data_as_before():
    ref = tp.sim.two_agent(seed=3, demos_per_task=(3, 4))
    for seed, dpt in ((np.int64(3), (3, 4)), (3.0, [3.0, np.int64(4)])):
        assert same(tp.sim.two_agent(seed=seed, demos_per_task=dpt), ref)
    assert same(tp.sim.toolbox(seed=1, n_demos=[1, 0, 2]), tp.sim.toolbox(seed=1, n_demos=(1, 0, 2)))


@pytest.mark.parametrize(("call", "err", "name"), [
    (lambda: tp.sim.reaching(repeats=0), ValueError, "repeats"),
    (lambda: tp.sim.reaching(repeats=-1), ValueError, "repeats"),
    (lambda: tp.sim.reaching(repeats=1.5), TypeError, "repeats"),
    (lambda: tp.sim.reaching(duration=0.0), ValueError, "duration"),
    (lambda: tp.sim.reaching(rate=0.0), ValueError, "rate"),
    (lambda: tp.sim.reaching(noise=-0.002), ValueError, "noise"),
    (lambda: tp.sim.reaching(noise=NAN), ValueError, "noise"),
    (lambda: tp.sim.reaching(seed=1.5), TypeError, "seed"),
    (lambda: tp.sim.handover(n_demos=0), ValueError, "n_demos"),
    (lambda: tp.sim.handover(n_demos=2.5), TypeError, "n_demos"),
    (lambda: tp.sim.handover(n_demos=2, rate=NAN), ValueError, "rate"),
    (lambda: tp.sim.toolbox(n_demos=(0, 0, 0)), ValueError, "n_demos"),
    (lambda: tp.sim.toolbox(n_demos=(2, 2, 2, 2)), ValueError, "n_demos"),
    (lambda: tp.sim.toolbox(n_demos=5), TypeError, "n_demos"),
    (lambda: tp.sim.toolbox(n_demos=(-1, 2, 2)), ValueError, r"n_demos\[0\]"),
    (lambda: tp.sim.toolbox(n_demos=(1, 1, 1), duration=NAN), ValueError, "duration"),
    (lambda: tp.sim.pole(n_side_only=0, n_both=0), ValueError, "n_side_only and n_both"),
    (lambda: tp.sim.pole(n_side_only=-1), ValueError, "n_side_only"),
    (lambda: tp.sim.pole(n_both=1.5), TypeError, "n_both"),
    (lambda: tp.sim.letter_a(n_demos=0), ValueError, "n_demos"),
    (lambda: tp.sim.letter_a(variability=-1.0), ValueError, "variability"),
    (lambda: tp.sim.letter_a(noise=math.inf), ValueError, "noise"),
    (lambda: tp.sim.planar_arm(dt=0.0), ValueError, "dt"),
    (lambda: tp.sim.planar_arm(duration=-1.0), ValueError, "duration"),
    (lambda: tp.sim.planar_arm(n_per_target=0), ValueError, "n_per_target"),
    (lambda: tp.sim.planar_arm(target_noise=NAN), ValueError, "target_noise"),
    (lambda: tp.sim.planar_arm(target_noise=-0.1), ValueError, "target_noise"),
    (lambda: tp.sim.PlanarArm().rollout([0, 0, 0], [0, 0, 0], np.zeros((5, 3)), dt=0.0),
     ValueError, "dt"),
    (lambda: tp.sim.PlanarArm().rollout([0, 0, 0], [0, 0, 0], np.zeros((5, 3)), dt=0.01,
                                        substeps=0), ValueError, "substeps"),
    (lambda: tp.sim.PlanarArm().rollout([0, 0, 0], [0, 0, 0], np.zeros(5), dt=0.01),
     ValueError, "torques"),
])
def test_paper_scenarios_name_the_bad_argument(call, err, name):
    with pytest.raises(err, match=name):
        call()


def test_time_scale_refuses_infinite_factor_and_non_demos(train):
    with pytest.raises(ValueError, match="factor"):
        tp.sim.time_scale(train, math.inf)
    with pytest.raises(TypeError, match="demos"):
        tp.sim.time_scale(list(train.trajectories), 2.0)


# ============================================================================ quality
@pytest.mark.parametrize(("kw", "err", "name"), [
    ({"levels": 0.9}, TypeError, "levels"), ({"levels": ()}, ValueError, "levels"),
    ({"levels": [NAN]}, ValueError, "levels"),
    ({"observed_fraction": "half"}, TypeError, "observed_fraction"),
    ({"label_samples": 0}, ValueError, "label_samples"),
    ({"label_samples": 2.5}, TypeError, "label_samples"),
])
def test_evaluate_quality_checks_its_arguments(train, test, kw, err, name):
    with pytest.raises(err, match=name):
        quality.evaluate_quality(train, test, FACTORY, **kw)


def test_evaluate_quality_refuses_test_dofs_in_another_order(train, test):
    swapped = tp.Demonstrations(test.trajectories, test.times,
                                dof_names=["a_1", "a_0", "b_0", "b_1"], observed=[0, 1])
    with pytest.raises(ValueError, match=r"the same names in another order \(first at "
                                         r"position 0: 'a_0' for 'a_1'\)"):
        quality.evaluate_quality(train, swapped, FACTORY)


def test_evaluate_quality_refuses_nan_written_into_a_test_demo(train, test):
    bad = test[[0, 1]]
    bad.trajectories[1][5, 2] = NAN
    with pytest.raises(ValueError, match=r"test demo 1: .*time step 5, DoF 2 \('b_0'\)"):
        quality.evaluate_quality(train, bad, FACTORY)


def test_evaluate_quality_wants_a_factory(train, test):
    with pytest.raises(TypeError, match="model_factory .* got the model InteractionProMP"):
        quality.evaluate_quality(train, test, tp.InteractionProMP(1, n_basis=8))
    with pytest.raises(TypeError, match="model_factory returned NoneType"):
        quality.evaluate_quality(train, test, lambda: None)
    # the class itself stays a valid factory
    res = quality.evaluate_quality(train, test[[0]], tp.InteractionProMP, levels=[0.9])
    assert res["n_test"] == 1 and math.isfinite(res["rms_conditioned"])


def test_loo_and_combine_quality_check_their_inputs(train, test):
    with pytest.raises(TypeError, match="Demonstrations"):
        quality.loo_quality(list(train.trajectories), FACTORY)
    one = quality.evaluate_quality(train, test[[0]], FACTORY)
    with pytest.raises(TypeError, match=r"wrap it: combine_quality\(\[result\]\)"):
        quality.combine_quality(one)
    with pytest.raises(ValueError, match=r"results\[1\] lacks"):
        quality.combine_quality([one, {}])
    assert quality.combine_quality([one, one])["n_test"] == 2


# ============================================================================ prediction
def test_predict_inferred_refuses_demos_with_other_dofs(model, test):
    other = tp.sim.handover_realistic(seed=0, demos_per_task=(1, 1))
    with pytest.raises(ValueError, match="6 DoFs .* the model 4"):
        prediction.predict_inferred(model, other)
    swapped = tp.Demonstrations(test.trajectories, test.times,
                                dof_names=["a_1", "a_0", "b_0", "b_1"], observed=[0, 1])
    with pytest.raises(ValueError, match="another order"):
        prediction.predict_inferred(model, swapped)


@pytest.mark.parametrize(("kw", "err", "match"), [
    ({"samples": [[10 ** 6]]}, ValueError, "demo 0: samples: index 1000000"),
    ({"n_obs": 0}, ValueError, "n_obs"), ({"n_obs": -2}, ValueError, "n_obs"),
    ({"n_obs": 2.5}, TypeError, "n_obs"),
    ({"observed_phases": [np.linspace(0, 1, 3)]}, ValueError, r"observed_phases\[0\]"),
])
def test_predict_inferred_names_bad_observations(model, test, kw, err, match):
    with pytest.raises(err, match=match):
        prediction.predict_inferred(model, test[[0]], **kw)


def test_predict_inferred_refuses_nan_observed_phases(model, test):
    z = test.phases()[0].clone()
    z[3] = NAN
    with pytest.raises(ValueError, match="NaN or inf"):
        prediction.predict_inferred(model, test[[0]], observed_phases=[z])


# ============================================================================ metrics
def test_rms_and_joint_rms_check_shapes_and_never_invent_zero():
    with pytest.raises(ValueError, match=r"\(5, 2\) and truth of shape \(4, 2\)"):
        metrics.rms(torch.zeros(5, 2), torch.zeros(4, 2))
    assert math.isnan(float(metrics.rms(torch.full((3,), NAN), torch.zeros(3))))
    per_row = metrics.rms(torch.tensor([[NAN, NAN], [3.0, NAN]]), 0.0, dim=-1)
    assert math.isnan(float(per_row[0])) and float(per_row[1]) == 3.0
    assert float(metrics.rms([2.0, NAN], [0.0, 0.0])) == 2.0           # unchanged
    with pytest.raises(ValueError, match="3 preds for 2 truths"):
        metrics.joint_rms([torch.zeros(5, 2)] * 3, [torch.zeros(5, 2)] * 2)
    with pytest.raises(ValueError, match="no preds"):
        metrics.joint_rms([], [])
    with pytest.raises(ValueError, match="demo 1"):
        metrics.joint_rms([torch.zeros(5, 2)] * 2, [torch.zeros(5, 2), torch.zeros(4, 2)])


def test_cartesian_metrics_names_the_demo_of_a_length_mismatch(robot):
    with pytest.raises(ValueError, match="demo 1: 5 predicted samples for 6 true"):
        metrics.cartesian_metrics(robot, [torch.zeros(4, 7), torch.zeros(5, 7)],
                                  [torch.zeros(4, 7), torch.zeros(6, 7)])


# ============================================================================ crossval / selection
@pytest.mark.parametrize(("args", "kw", "err", "match"), [
    (("TRAIN", 3), {}, TypeError, "n_components_list"),
    (("LIST", [1]), {}, TypeError, "Demonstrations"),
    (("ONE", [1]), {}, ValueError, "at least 2 demos"),
    (("ALLOBS", [1]), {}, ValueError, "every DoF is observed"),
    (("TRAIN", [2.5]), {}, TypeError, "n_components"),
    (("TRAIN", [1]), {"mode": "best"}, ValueError, "mode"),
    (("TRAIN", [1]), {"n_obs": 0}, ValueError, "n_obs"),
])
def test_loocv_checks_before_fitting(train, args, kw, err, match):
    data = {"TRAIN": train, "LIST": list(train.trajectories), "ONE": train[[0]],
            "ALLOBS": tp.Demonstrations(train.trajectories, train.times,
                                        observed=[0, 1, 2, 3])}[args[0]]
    with pytest.raises(err, match=match):
        crossval.loocv(data, args[1], {"n_basis": 6}, progress=False, **kw)


def test_smallest_within_tolerance_checks_lengths_and_tolerance():
    with pytest.raises(ValueError, match="2 scores for 3 candidates"):
        model_selection.smallest_within_tolerance([1, 2, 3], [1.0, 0.5])
    with pytest.raises(ValueError, match="tolerance"):
        model_selection.smallest_within_tolerance([1, 2], [1.0, 0.5], tolerance=NAN)
    assert model_selection.smallest_within_tolerance([1, 2], [1.0, 0.99]) == 1


# ============================================================================ plotting / report
def test_plots_name_bad_components_points_demos_and_queries(model, test):
    with pytest.raises(ValueError, match="components: 5"):
        plotting.plot_prior(model, components=[5])
    with pytest.raises(ValueError, match="n_points"):
        plotting.plot_prior(model, n_points=0)
    with pytest.raises(ValueError, match="demos: DoFs"):
        plotting.plot_prior(model, demos=tp.sim.handover_realistic(demos_per_task=(1, 1)))
    z = torch.stack([test.phases()[0][:10], test.phases()[1][:10]])
    y = torch.stack([test.trajectories[0][:10, :2], test.trajectories[1][:10, :2]])
    post = model.condition(z, y)
    with pytest.raises(ValueError, match="2 queries: pass query="):
        plotting.plot_posterior(model, post)
    with pytest.raises(ValueError, match="query: 5"):
        plotting.plot_posterior(model, post, query=5)
    fig = plotting.plot_posterior(model, post, query=1, n_points=20)
    assert len(fig.axes) == 4
    plotting.pyplot().close(fig)
    with pytest.raises(ValueError, match="mean has 2 values for the 3 x values"):
        plotting.plot_error_bars([1, 2, 3], [1.0, 2.0], [0.1, 0.1])


def test_evaluate_model_takes_one_evaluation_by_name_and_refuses_no_fraction(model, test,
                                                                             tmp_path):
    res = evaluate_model(model, test, evaluations="reconstruction", out_dir=tmp_path)
    assert set(res) >= {"reconstruction", "rms"} and "figures" not in res
    assert (tmp_path / "results.json").is_file()
    with pytest.raises(ValueError, match="fractions is empty"):
        evaluate_model(model, test, evaluations=("reconstruction",), fractions=[],
                       out_dir=tmp_path)


# ============================================================================ kinematics
def test_load_robot_checks_dtype_and_file(tmp_path):
    for bad in (torch.int64, "float32"):
        with pytest.raises(TypeError, match="floating torch.dtype"):
            load_robot(dtype=bad)
    text = tmp_path / "notes.urdf"
    text.write_text("not xml at all")
    with pytest.raises(ValueError, match="notes.urdf' is not a valid URDF"):
        load_robot(text)
    with pytest.raises(FileNotFoundError, match="is a directory"):
        load_robot(tmp_path)


@pytest.mark.parametrize(("kw", "err", "name"), [
    ({"targets": [NAN, 0.0, 0.5]}, ValueError, "targets: non-finite"),
    ({"q0": [NAN] * 7}, ValueError, "q0: non-finite"),
    ({"damping": NAN}, ValueError, "damping"), ({"tol": NAN}, ValueError, "tol"),
    ({"max_iter": -1}, ValueError, "max_iter"), ({"max_iter": 2.5}, TypeError, "max_iter"),
    ({"max_step": 0.0}, ValueError, "max_step"),
])
def test_inverse_kinematics_refuses_nan_and_bad_options(robot, kw, err, name):
    args = {"targets": [0.5, -0.2, 0.6], **kw}
    with pytest.raises(err, match=name):
        inverse_kinematics(robot, **args)


def test_inverse_kinematics_trajectory_names_the_nan_way_point(robot):
    path = torch.tensor([[0.5, -0.2, 0.6], [NAN, 0.0, 0.6]], dtype=torch.float64)
    with pytest.raises(ValueError, match="way-point 1"):
        inverse_kinematics_trajectory(robot, path)
    q, err = inverse_kinematics(load_robot(dtype=torch.float32), [0.5, -0.2, 0.6])
    assert q.dtype == torch.float32 and float(err) < 1e-3               # valid: unchanged


def test_cartesian_error_and_sampling_name_their_arguments(robot):
    with pytest.raises(ValueError, match=r"p_ref of shape \(5, 3\) .* p of shape \(4, 3\)"):
        cartesian_error(torch.zeros(4, 3), torch.zeros(5, 3))
    with pytest.raises(ValueError, match="n must be >= 0"):
        robot.sample_configurations(-1)
    with pytest.raises(TypeError, match="n must be an integer"):
        robot.sample_configurations(2.5)


# ============================================================================ command lines
@pytest.mark.parametrize(("name", "argv", "option"), [
    ("train", ["data=toolbx"], "data=toolbx"),
    ("train", ["experiment=nonexistent"], "experiment=nonexistent"),
    ("evaluate", ["experiment=e99"], "experiment=e99"),
    ("train", ["-m", "logger=tensorbord"], "logger=tensorbord"),
])
def test_misspelled_config_option_is_one_line(capsys, name, argv, option):
    with pytest.raises(SystemExit) as exc:
        check_overrides(CONFIG_DIR, name, argv=argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    group = option.split("=")[0]
    assert err.startswith(f"error: {option}: no such option in the config group '{group}'")
    assert "fix: " in err and "hint:" in err and "Config search path" not in err


def run_cli(script, *args, cwd):
    env = dict(os.environ, HYDRA_FULL_ERROR="0", PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, str(ROOT / script), *args, f"hydra.run.dir={cwd}"],
                          cwd=cwd, env=env, check=False, capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("case", ["foreign_npz", "scenario_argument"])
def test_library_error_while_loading_data_is_one_error_line(tmp_path, case):
    if case == "foreign_npz":
        np.savez(tmp_path / "foreign.npz", a=np.zeros(3))
        args, words = ["data=file", f"data.path={tmp_path / 'foreign.npz'}"], "no 'meta' entry"
    else:
        args, words = ["data=reaching", "+data.repeats=-1"], "reaching: repeats must be >= 1"
    r = run_cli("train.py", *args, cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert lines == [ln for ln in r.stderr.splitlines() if ln.strip()], r.stderr
    assert len(lines) == 1 and lines[0].startswith("error: data: ") and words in lines[0]
    assert "Traceback" not in r.stderr and "Error executing job" not in r.stderr


def test_a_bool_tolerance_of_the_selection_rule_is_refused():
    """``tolerance=True`` was read as 1 (any K within 100 % of the best) by the rule."""
    from torchpromp.pipeline.model_selection import smallest_within_tolerance
    assert smallest_within_tolerance([1, 2, 3], [1.0, 0.92, 0.9], 0.05) == 2
    with pytest.raises(TypeError, match="tolerance"):
        smallest_within_tolerance([1, 2, 3], [1.0, 0.92, 0.9], True)
    with pytest.raises(ValueError, match="tolerance"):
        smallest_within_tolerance([1, 2, 3], [1.0, 0.92, 0.9], float("nan"))


@pytest.mark.parametrize("make", [
    lambda: tp.sim.two_agent(seed=0, rate=1e7),                  # a rate in another unit
    lambda: tp.sim.handover_realistic(seed=0, duration=2.5e6),
    lambda: tp.sim.toolbox(seed=0, rate=1e9),
])
def test_a_huge_number_of_samples_per_demo_is_refused_before_allocating(make):
    with pytest.raises(ValueError, match="samples per demo"):
        make()


def test_ordinary_sampling_still_generates_the_same_data():
    a, b = tp.sim.handover_realistic(seed=3, rate=200.0), tp.sim.handover_realistic(seed=3,
                                                                                  rate=200.0)
    assert all(torch.equal(x, y) for x, y in zip(a.trajectories, b.trajectories))
    assert max(a.lengths) <= 2.5 * 1.25 * 200 + 1
