"""Hydra configs: composition in-process; train.py -> evaluate.py end to end; bad input.

Composition of config groups, overrides and interpolation is checked in-process
(``hydra.compose``); the scripts run in subprocesses, as a user runs them, where the
subprocess is the point (the round trip, sweeps, DDP, the command-line error messages).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "torchpromp" / "configs"     # packaged; the repository's configs/ links here
GROUPS = ["data", "model", "trainer", "logger", "experiment", "eval", "paths", "hydra"]


def run(script, *args, cwd=ROOT, timeout=600):
    env = dict(os.environ, HYDRA_FULL_ERROR="0", PYTHONWARNINGS="ignore")
    return subprocess.run([sys.executable, str(ROOT / script), *args], cwd=cwd, env=env, check=False,
                          capture_output=True, text=True, timeout=timeout)


def options(group):
    return sorted(p.stem for p in (CONFIGS / group).glob("*.yaml"))


def compose(name, overrides, run_dir):
    """The config ``name`` composed in-process, with the Hydra node; runs into ``run_dir``."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(str(CONFIGS), version_base="1.3", job_name="test"):
        return hydra_compose(name, overrides=[*overrides, f"hydra.run.dir={run_dir}"],
                             return_hydra_config=True)


def own_values(group, opt):
    """The values an option file sets itself (unresolved; without its ``defaults`` list)."""
    from omegaconf import OmegaConf

    raw = OmegaConf.to_container(OmegaConf.load(CONFIGS / group / f"{opt}.yaml"), resolve=False)
    raw = raw or {}
    raw.pop("defaults", None)
    return raw


def assert_subset(expected, actual, where):
    """Every leaf of ``expected`` equals the same path in ``actual`` (plain containers)."""
    if isinstance(expected, dict):
        assert isinstance(actual, dict), (where, actual)
        for k, v in expected.items():
            assert k in actual, f"{where}.{k} missing"
            assert_subset(v, actual[k], f"{where}.{k}")
    else:
        assert actual == expected, (where, actual, expected)


@pytest.mark.parametrize("group", ["data", "model", "trainer", "logger", "experiment"])
def test_every_option_of_every_group_composes_for_train(group, tmp_path):
    """Selecting an option puts exactly that file's values into the composed config."""
    from omegaconf import OmegaConf

    opts = options(group)
    assert opts, f"no options in configs/{group}"
    for opt in opts:
        cfg = compose("train", [f"{group}={opt}"], tmp_path)
        full = OmegaConf.to_container(cfg, resolve=False)
        own = own_values(group, opt)
        if group == "experiment":           # "# @package _global_": values at the top level
            assert_subset(own, full, f"experiment={opt}")
        elif group == "logger" and not own:  # logger=none: no logger node content
            assert not full.get("logger"), full.get("logger")
        else:
            assert_subset(own, full[group], f"{group}={opt}")
        assert cfg.hydra.run.dir == str(tmp_path)
        assert cfg.model._target_ == "torchpromp.InteractionProMP"
    if group == "trainer":                  # ddp/gpu extend the default trainer
        ddp = compose("train", ["trainer=ddp"], tmp_path).trainer
        assert (ddp.devices, ddp.strategy, ddp.accelerator) == (2, "ddp_spawn", "cpu")


@pytest.mark.parametrize("exp", options("experiment"))
def test_every_experiment_composes_for_evaluate(exp, tmp_path):
    cfg = compose("evaluate", [f"experiment={exp}"], tmp_path)
    own = own_values("experiment", exp)
    assert cfg.task_name == own.get("task_name", "evaluate")
    if exp != "tiny":
        assert cfg.experiment_name == own["experiment_name"]
        assert cfg.task_name == (exp if exp != "all" else "paper")
    assert cfg.ckpt_path is None


def test_overrides_and_interpolation_in_process(tmp_path):
    """Command-line overrides land in the composed config; ``${seed}`` and the paths group
    interpolate from them."""
    cfg = compose("train", ["experiment=tiny", "model.n_components=5", "seed=7",
                            "trainer.devices=2", "val_fraction=0.3", "data=pole"], tmp_path)
    assert cfg.model.n_components == 5 and cfg.model.n_basis == 8      # override + tiny
    assert cfg.model.max_iter == 20 and cfg.trainer.progress is False  # from experiment=tiny
    assert cfg.trainer.devices == 2 and cfg.val_fraction == 0.3
    assert cfg.model.random_state == 7 and cfg.data.seed == 7          # ${seed}
    assert cfg.data._target_ == "torchpromp.sim.pole"
    assert cfg.task_name == "tiny"
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    HydraConfig.instance().set_config(cfg)      # what @hydra.main does: ${hydra:...} resolves
    paths = OmegaConf.to_container(cfg.paths, resolve=True)
    assert paths["root_dir"] == os.getcwd()                  # ${hydra:runtime.cwd}
    assert paths["data_dir"] == f"{os.getcwd()}/data"
    assert paths["reports_dir"] == f"{os.getcwd()}/reports"
    assert cfg.hydra.run.dir == str(tmp_path)
    logger = OmegaConf.to_container(cfg.logger, resolve=False)
    assert logger["root_dir"] == "${paths.output_dir}/tensorboard"  # output_dir: set at run
    # an unknown key is a composition error, in-process too
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException, match="no_such_key"):
        compose("train", ["model.no_such_key=1"], tmp_path)


def test_all_groups_exist():
    for g in GROUPS:
        assert (CONFIGS / g).is_dir() and options(g), g


def test_data_configs_instantiate_demonstrations(tmp_path):
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    import torchpromp as tp

    for opt in ["toolbox", "pole"]:
        cfg = compose("train", [f"data={opt}"], tmp_path)
        data = OmegaConf.to_container(cfg.data, resolve=False)
        if "path" in data:
            data["path"] = str(ROOT / "torchpromp" / "data" / "toolbox.npz")
        if "seed" in data:
            data["seed"] = int(cfg.seed)
        demos = instantiate(data)
        assert isinstance(demos, tp.Demonstrations) and len(demos) > 10
    # the realistic scenarios: their training split, seeded by the run's seed
    for opt in ["two_agent", "handover_realistic", "weak_coupling"]:
        cfg = compose("train", [f"data={opt}", "seed=3"], tmp_path)
        demos = instantiate(OmegaConf.to_container(cfg.data, resolve=True))
        ref = getattr(tp.sim, opt)(seed=3, split="train")
        assert demos.dof_names == ref.dof_names and demos.observed == ref.observed, opt
        assert len(demos) == len(ref) and all(
            torch.equal(torch.as_tensor(a), torch.as_tensor(b))
            for a, b in zip(demos.trajectories, ref.trajectories)), opt
        test = instantiate(OmegaConf.to_container(compose(
            "train", [f"data={opt}", "seed=3", "data.split=test"], tmp_path).data, resolve=True))
        ref_test = getattr(tp.sim, opt)(seed=3, split="test")
        assert torch.equal(torch.as_tensor(test.trajectories[0]),
                           torch.as_tensor(ref_test.trajectories[0])), opt
        assert not torch.equal(torch.as_tensor(test.trajectories[0]),
                               torch.as_tensor(demos.trajectories[0])), opt


def test_root_configs_is_the_packaged_folder():
    """One copy of each config: ``configs/`` at the repository root is the package's."""
    from torchpromp.pipeline.cli import CONFIG_DIR

    assert CONFIG_DIR == CONFIGS.resolve()
    assert (ROOT / "configs").resolve() == CONFIG_DIR
    assert (CONFIG_DIR / "train.yaml").is_file() and (CONFIG_DIR / "evaluate.yaml").is_file()


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """train.py experiment=tiny run from a directory outside the repository."""
    out = tmp_path_factory.mktemp("train")
    elsewhere = tmp_path_factory.mktemp("cwd")
    r = run("train.py", "experiment=tiny", f"hydra.run.dir={out}", cwd=elsewhere)
    assert r.returncode == 0, r.stderr[-3000:]
    return out, r


def test_train_checkpoint_equals_in_process_fit(trained, tmp_path):
    """train.py experiment=tiny saves the model that composing the same config and fitting
    the library directly gives (same data split, same seed), and logs to TensorBoard."""
    from hydra.utils import instantiate

    import torchpromp as tp
    from torchpromp.pipeline.training import split_demos

    out, r = trained
    m = tp.InteractionProMP.load(out / "model.pt")
    cfg = compose("train", ["experiment=tiny"], tmp_path)
    demos = instantiate(cfg.data)
    train, _ = split_demos(demos, float(cfg.val_fraction), int(cfg.seed))
    ref = instantiate(cfg.model).fit(train)
    assert (m.n_components, m.n_basis, m.max_iter) == (3, 8, 20)
    assert m.n_iter_ == ref.n_iter_
    assert m.lower_bound_ == pytest.approx(ref.lower_bound_, rel=1e-8, abs=1e-8)
    for name in ("weights_", "means_", "covariances_"):
        torch.testing.assert_close(getattr(m, name), getattr(ref, name), rtol=1e-8, atol=1e-10)
    assert f"checkpoint: {out / 'model.pt'}" in r.stdout
    assert f"after {ref.n_iter_} EM iterations" in r.stdout
    assert "validation RMS" in r.stdout
    log = (out / "train.log").read_text()          # the Hydra job log holds the summary
    assert f"checkpoint: {out / 'model.pt'}" in log and "validation RMS" in log
    events = list((out / "tensorboard").rglob("events.out.tfevents*"))
    assert len(events) == 1
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(events[0].parent)).Reload()
    lb = acc.Scalars("em/lower_bound")
    assert [e.step for e in lb] == list(range(1, m.n_iter_ + 1))     # one point per iteration
    assert lb[-1].value == pytest.approx(m.lower_bound_, rel=1e-6)
    assert all(e.value >= 0 and str(e.value) != "-0.0"
               for e in acc.Scalars("em/responsibility_entropy"))
    from tensorboard.plugins.hparams import plugin_data_pb2

    hp = acc.PluginTagToContent("hparams")                  # add_hparams, in the run's folder
    start = plugin_data_pb2.HParamsPluginData.FromString(hp["_hparams_/session_start_info"])
    assert start.session_start_info.hparams["model/n_components"].number_value == 3
    assert start.session_start_info.hparams["n_val"].number_value == 10
    rec = json.loads((out / "model.run.json").read_text())
    val_rms = float(r.stdout.split("validation RMS of the inferred DoFs: ")[1].split()[0])
    assert acc.Scalars("val/rms")[-1].value == pytest.approx(val_rms, rel=1e-5)
    assert rec["metrics"]["val_rms"] == pytest.approx(val_rms, rel=1e-5)


def test_few_validation_demos_are_said(tmp_path):
    """With fewer than 5 validation demos (weak_coupling: 8 demos, val_fraction 0.2) the
    ratios against the baselines come with a note that they are noisy; not with 10
    (the toolbox run of ``trained``)."""
    r = run("train.py", "data=weak_coupling", "model.n_components=1", "model.n_basis=8",
            "logger=none", "progress=false", f"hydra.run.dir={tmp_path}")
    assert r.returncode == 0, r.stderr[-3000:]
    rec = json.loads((tmp_path / "model.run.json").read_text())
    n_val = len(rec["split"]["val"])
    assert 0 < n_val < 5
    assert (f"from {n_val} held-out demo{'s' if n_val > 1 else ''} only, so these ratios "
            "are noisy") in r.stdout + r.stderr
    # the leave-one-out score of the training demos: select_n_components's, this K
    import torchpromp as tp
    from torchpromp.pipeline.model_selection import loocv_score

    train = tp.sim.weak_coupling(seed=0, split="train")[rec["split"]["train"]]
    model = tp.InteractionProMP.load(tmp_path / "model.pt")
    loo = loocv_score(model, train, fraction=1.0, progress=False)
    assert rec["metrics"]["loocv_rms"] == pytest.approx(loo["rms"], rel=1e-9)
    assert (f"leave-one-out RMS of the inferred DoFs over the {len(train)} training demos: "
            f"{loo['rms']:.6g}") in r.stdout + r.stderr
    # above loocv_max_demos the score is skipped, and the log says how to get it
    r = run("train.py", "data=weak_coupling", "model.n_components=1", "model.n_basis=8",
            "logger=none", "progress=false", "loocv_max_demos=3", f"hydra.run.dir={tmp_path}")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "training demos > loocv_max_demos=3" in r.stdout + r.stderr
    assert "loocv_rms" not in json.loads((tmp_path / "model.run.json").read_text())["metrics"]


def test_evaluate_round_trip(trained, tmp_path):
    """evaluate.py on the trained checkpoint scores the demos train.py held out, and reports
    what evaluate_model computes in-process on the same checkpoint and demos; the results
    name the checkpoint (path, SHA-256), the data, the split, the fractions and the noise."""
    import hashlib

    import torchpromp as tp
    from torchpromp.pipeline.evaluation import evaluate_model
    from torchpromp.pipeline.training import split_demos

    out, r_train = trained
    r = run("evaluate.py", f"ckpt_path={out / 'model.pt'}", f"hydra.run.dir={tmp_path}")
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((tmp_path / "results.json").read_text())
    model = tp.InteractionProMP.load(out / "model.pt")
    train, demos = split_demos(tp.Demonstrations.load("toolbox"), 0.2, 0)   # the held-out 10
    ref = evaluate_model(model, demos, evaluations=["reconstruction", "recognition"],
                         out_dir=tmp_path / "in_process", fractions=(1.0, 0.4),
                         train_demos=train)
    assert (res["n_demos"], res["n_components"], res["fractions"]) == (10, 3, [1.0, 0.4])
    assert res["split"]["name"] == "val" and res["split"]["n_demos"] == 10
    assert res["split"]["indices"] == json.loads(
        (out / "model.run.json").read_text())["split"]["val"]
    assert res["checkpoint"]["path"] == str((out / "model.pt").resolve())
    assert res["checkpoint"]["sha256"] == hashlib.sha256(
        (out / "model.pt").read_bytes()).hexdigest()
    assert res["data"]["config"] == {"_target_": "torchpromp.data.Demonstrations.load",
                                     "path": "toolbox"}
    assert res["data"]["n_demos"] == 48
    assert res["noise"]["obs_noise"] == pytest.approx(
        [float(model.obs_noise_[d]) for d in model.observed])
    # the validation RMS of train.py is the joint RMS of this evaluation at fraction 1
    val_rms = float(r_train.stdout.split("validation RMS of the inferred DoFs: ")[1].split()[0])
    assert res["rms"] == pytest.approx(val_rms, rel=1e-5)
    for key in ("reconstruction", "recognition"):
        expected = json.loads(json.dumps(ref[key]))
        assert expected.keys() == res[key].keys()
        for k, v in expected.items():
            if isinstance(v, dict):                  # one level more: rms_per_dof
                v = {n: x for n, x in v.items() if not isinstance(x, dict)}
                for n, x in expected[k].items():
                    if isinstance(x, dict):
                        assert res[key][k][n] == pytest.approx(x, rel=1e-9, abs=1e-12), (k, n)
            got = {n: x for n, x in res[key][k].items() if not isinstance(x, dict)} \
                if isinstance(v, dict) else res[key][k]
            assert got == (pytest.approx(v, rel=1e-9, abs=1e-12)
                           if isinstance(v, dict) else v), (key, k)
    assert res["rms"] == pytest.approx(ref["reconstruction"]["1.0"]["joint_rms"], rel=1e-9)
    assert res["recognition_accuracy"] == ref["recognition_accuracy"]
    # the baselines: the conditioned RMS of fitted_quality is the report's joint RMS, and
    # train.py's record holds the same ratios for its validation fraction (1.0)
    for f, e in res["reconstruction"].items():
        assert e["prior_rms"] * e["conditioned_vs_prior"] == pytest.approx(e["joint_rms"],
                                                                            rel=1e-9), f
        assert e["nn_rms"] * e["conditioned_vs_nn"] == pytest.approx(e["joint_rms"],
                                                                      rel=1e-9), f
        assert 0.0 <= e["coverage_50"] <= e["coverage_90"] <= e["coverage_95"] <= 1.0
    # the log says which fraction the headline scalars are for, and gives the others
    log = r.stdout
    assert ("observed fraction: 1 (eval.fractions[0]; the rms, coverage and recognition "
            "scalars below are for it)") in log
    e = res["reconstruction"]["0.4"]
    line = log.split("at observed fraction 0.4: ")[1].splitlines()[0]
    assert line.startswith(f"rms {e['joint_rms']:.4g}, {e['conditioned_vs_prior']:.3g} x prior")
    assert f"recognition {100 * res['recognition']['0.4']['accuracy']:.0f} %" in line
    metrics = json.loads((out / "model.run.json").read_text())["metrics"]
    assert metrics["val_vs_prior"] == pytest.approx(res["rms_vs_prior"], rel=1e-9)
    assert metrics["val_vs_nn"] == pytest.approx(res["rms_vs_nn"], rel=1e-9)
    assert metrics["val_coverage_95"] == pytest.approx(res["coverage_95"], rel=1e-9)
    assert f"{res['rms_vs_prior']:.3g} x the recognized task's prior mean" in r_train.stdout
    assert "held-out demos only" not in r_train.stdout          # 10 validation demos
    md = (tmp_path / "results.md").read_text()
    assert "## Against the baselines" in md and "nearest training demo" in md
    assert f"# Evaluation ({len(demos)} demos, 3 components)" in md
    assert "## What these numbers are" in md and "held out" in md and "never saw" in md
    assert res["checkpoint"]["sha256"][:16] in md
    assert f"| 1.0 | joint_rms | {res['reconstruction']['1.0']['joint_rms']:.4g} |" in md
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [
        "baselines.png", "posterior_example.png", "prior_component0.png",
        "prior_component1.png", "prior_component2.png"]


def test_sweep_folder_names_are_cut_to_a_length_file_systems_take(tmp_path):
    """A job whose overrides make a name over 255 bytes ran into "File name too long"
    (the README's own-data sweep with 12 observed columns): names over MAX_DIRNAME bytes
    are cut and end in a hash; data.observed is not part of the name at all."""
    from torchpromp.pipeline.config_schema import MAX_DIRNAME, short_dirname

    long_name = "m" * 200 + ".pt"
    r = run("train.py", "-m", "experiment=tiny", f"ckpt_name={long_name}", "logger=none",
            "loocv=false", f"hydra.sweep.dir={tmp_path}")
    assert r.returncode == 0, r.stderr[-3000:]
    (job,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert (job / long_name).is_file()
    import re

    assert re.fullmatch(r"0_ckpt_name=m+-[0-9a-f]{10}", job.name), job.name
    assert len(job.name.encode()) <= MAX_DIRNAME + 2
    from omegaconf import OmegaConf

    names = OmegaConf.load(CONFIGS / "hydra" / "default.yaml").job.config.override_dirname
    assert "data.observed" in names.exclude_keys             # lists of 12 column names
    assert short_dirname("model.n_components=2") == "model.n_components=2"
    a, b = short_dirname("x" * 300), short_dirname("x" * 299 + "y")
    assert a != b and len(a.encode()) == len(b.encode()) == MAX_DIRNAME


def test_a_failing_sweep_job_is_one_line_and_the_table_names_it(tmp_path):
    """One job that fails on its data (more components than demos) does not stop the
    sweep: its error is one line, the table of the others is written and names the failed
    job, and the sweep exits with code 1."""
    r = run("train.py", "-m", "experiment=tiny", "model.n_components=60,1", "logger=none",
            "loocv=false", f"hydra.sweep.dir={tmp_path}")
    assert r.returncode == 1, r.stderr[-3000:]
    assert "Traceback" not in r.stderr
    assert "error (sweep job 0): model.n_components=60: fewer training demos" in r.stderr
    table = (tmp_path / "sweep.md").read_text()
    assert table in r.stdout and "| 1 |" in table and "| 60 |" not in table
    assert "1 job(s) failed" in table and "0_experiment=tiny,logger=none" in table


def test_multirun_sweep_of_two_values(tmp_path):
    """A sweep: run folders named by the swept values, a summary table at the end."""
    r = run("train.py", "-m", "experiment=tiny", "model.n_components=1,2",
            f"hydra.sweep.dir={tmp_path}")
    assert r.returncode == 0, r.stderr[-3000:]
    ckpts = sorted(tmp_path.glob("*/model.pt"))
    assert [c.parent.name for c in ckpts] == ["0_experiment=tiny,model.n_components=1",
                                              "1_experiment=tiny,model.n_components=2"]
    import torchpromp as tp

    assert [tp.InteractionProMP.load(c).n_components for c in ckpts] == [1, 2]
    metrics = [json.loads(c.with_name("model.run.json").read_text())["metrics"]
               for c in ckpts]
    vals = [m["val_rms"] for m in metrics]
    table = r.stdout.split("sweep summary")[1]
    assert "| model.n_components | val RMS |" in table and "LOOCV RMS" in table
    from torchpromp.pipeline.model_selection import smallest_within_tolerance

    chosen = smallest_within_tolerance([1, 2], [m["loocv_rms"] for m in metrics])
    rows = [ln for ln in table.splitlines() if ln.startswith(("| 1 |", "| 2 |"))]
    assert len(rows) == 2 and [("<- chosen" in ln) for ln in rows] == [chosen == 1,
                                                                        chosen == 2]
    assert f"{vals[0]:.6g}" in rows[0] and f"{vals[1]:.6g}" in rows[1]
    assert f"{metrics[0]['loocv_rms']:.6g}" in rows[0]
    assert (tmp_path / "sweep.md").read_text() in r.stdout
    for c in ckpts:      # one TensorBoard run per job, in its named folder
        assert len(list((c.parent / "tensorboard").rglob("events.out.tfevents*"))) == 1


@pytest.mark.slow
def test_ddp_two_processes_equals_single_process(tmp_path):
    args = ["experiment=tiny", "logger=none", "model.n_init=2", "model.max_iter=30"]
    r1 = run("train.py", *args, f"hydra.run.dir={tmp_path / 'one'}")
    r2 = run("train.py", *args, "trainer=ddp", f"hydra.run.dir={tmp_path / 'two'}")
    assert r1.returncode == 0, r1.stderr[-3000:]
    assert r2.returncode == 0, r2.stderr[-3000:]
    import torchpromp as tp

    a = tp.InteractionProMP.load(tmp_path / "one" / "model.pt")
    b = tp.InteractionProMP.load(tmp_path / "two" / "model.pt")
    for name in ("weights_", "means_", "covariances_", "obs_noise_", "reg_"):
        x, y = getattr(a, name), getattr(b, name)
        assert torch.allclose(x, y, rtol=1e-10, atol=1e-10 * float(x.abs().max())), name
    assert a.n_iter_ == b.n_iter_
    assert abs(a.lower_bound_ - b.lower_bound_) < 1e-10 * abs(a.lower_bound_)
    # and the Fabric loop equals the plain library fit
    demos = tp.Demonstrations.load("toolbox")
    from torchpromp.pipeline.training import split_demos

    train, _ = split_demos(demos, 0.2, 0)
    c = tp.InteractionProMP(n_components=3, n_basis=8, n_init=2, max_iter=30).fit(train)
    assert torch.allclose(a.means_, c.means_, rtol=1e-10, atol=1e-12)


def test_unknown_key_gives_hydra_error_and_hint():
    r = run("train.py", "model.no_such_key=1")
    assert r.returncode == 2
    assert "no_such_key" in r.stderr and "hint:" in r.stderr


def test_unknown_group_value_lists_options():
    r = run("train.py", "model=no_such_model")
    assert r.returncode == 2
    assert "no_such_model" in r.stderr and "mixture" in r.stderr and "hint:" in r.stderr


def test_ckpt_path_missing(tmp_path):
    r = run("evaluate.py", f"ckpt_path={tmp_path / 'nope.pt'}", f"hydra.run.dir={tmp_path}")
    assert r.returncode == 2 and "does not exist" in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_ckpt_path_not_given_via_console_entry_point(tmp_path):
    """The installed ``torchpromp-evaluate`` is the same app as evaluate.py."""
    exe = Path(sys.executable).with_name("torchpromp-evaluate")
    assert exe.exists(), "pip install -e . installs the console scripts"
    r = subprocess.run([str(exe), f"hydra.run.dir={tmp_path}"], cwd=tmp_path, check=False,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip() == ("error: ckpt_path: not set; fix: evaluate.py "
                                "ckpt_path=PATH/model.pt (or experiment=all for the paper's "
                                "experiments)")


def test_truncated_checkpoint(trained, tmp_path):
    out, _ = trained
    data = (out / "model.pt").read_bytes()
    bad = tmp_path / "bad.pt"
    bad.write_bytes(data[: len(data) // 2])
    r = run("evaluate.py", f"ckpt_path={bad}", "data=toolbox", "eval.split=all",
            f"hydra.run.dir={tmp_path / 'o'}")
    assert r.returncode == 1 and "truncated or not a torchpromp model" in r.stderr
    # shown once on the console (the error line), kept in the run's log file
    assert (r.stdout + r.stderr).count("truncated or not a torchpromp model") == 1
    assert "truncated or not a torchpromp model" in (tmp_path / "o" / "evaluate.log").read_text()
    assert "Traceback" not in r.stderr


def test_data_dofs_must_match_checkpoint(trained, tmp_path):
    out, _ = trained
    r = run("evaluate.py", f"ckpt_path={out / 'model.pt'}", "data=letter_a", "eval.split=all",
            f"hydra.run.dir={tmp_path}")
    assert r.returncode != 0 and "has none of the checkpoint's inferred DoFs" in r.stderr


def test_too_many_devices(tmp_path):
    r = run("train.py", "experiment=tiny", "logger=none", "trainer.devices=4096",
            f"hydra.run.dir={tmp_path}")
    assert r.returncode == 2 and "trainer.devices=4096" in r.stderr and "fix:" in r.stderr
