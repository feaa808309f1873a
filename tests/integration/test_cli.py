"""The command line before anything runs (in-process, no subprocess): typed-schema
validation with the field named and exit code 2, sweeps checked job by job, the machine
checks, data=csv_dir's observed columns; the training record and the split that evaluate.py
uses; the sweep table; the progress switch; where experiment=all writes."""

from __future__ import annotations

import json

import pytest

from torchpromp.pipeline.cli import CONFIG_DIR, check_overrides, sweep_jobs
from torchpromp.pipeline.config_schema import ConfigError, register_configs, validate_config


def compose(name, overrides):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        return hydra_compose(name, overrides=overrides)


def refused(capsys, name, argv):
    """check_overrides exits with code 2; returns its stderr."""
    with pytest.raises(SystemExit) as exc:
        check_overrides(CONFIG_DIR, name, argv=argv)
    assert exc.value.code == 2
    return capsys.readouterr().err.strip()


@pytest.fixture(scope="module")
def csv_dir(tmp_path_factory):
    import torchpromp as tp
    from torchpromp.data import save_csv_dir

    path = tmp_path_factory.mktemp("csv")
    save_csv_dir(tp.Demonstrations.load("toolbox")[[0, 1, 2]], path)
    return path


@pytest.mark.parametrize(("argv", "field", "words"), [
    (["model.n_components=abc"], "model.n_components", "could not be converted to Integer"),
    (["model.n_components=2.5"], "model.n_components", "could not be converted to Integer"),
    (["model.n_components=true"], "model.n_components", "could not be converted to Integer"),
    (["model.n_components=0"], "model.n_components", "must be >= 1, got 0"),
    (["model.max_iter=-1"], "model.max_iter", "must be >= 1, got -1"),
    (["model.reg_covar=foo"], "model.reg_covar",
     "'auto' or 'ledoit_wolf' or 'oas' or a number"),
    (["model.covariance_type=ppca", "model.n_factors=many"], "model.n_factors",
     "must be 'auto' or an integer >= 1"),
    (["model.n_factors=3"], "model.n_factors", "is for covariance_type 'ppca' or 'factor'"),
    (["model.covariance_type=ppca"], "model.n_factors", "needs n_factors"),
    (["model.n_basis=100000000000"], "model", "cannot be built"),
    (["seed=-5"], "seed", "expected an integer >= 0"),
    (["model.obs_noise=-1"], "model.obs_noise", "in [0, inf]"),
    (["+model.basis_width=0"], "model.basis_width", "must be > 0"),
    (["model.timing_temperature=0"], "model.timing_temperature", "a finite number > 0"),
    (["model.reg_covar=true"], "model.reg_covar", "of type 'bool' is incompatible"),
    (["val_fraction=abc"], "val_fraction", "could not be converted to Float"),
    (["val_fraction=-0.1"], "val_fraction", ">= 0 and < 1"),
    (["val_fraction=1"], "val_fraction", ">= 0 and < 1"),
    (["seed=abc"], "seed", "could not be converted to Integer"),
    (["trainer.log_every=0"], "trainer.log_every", "expected an integer >= 1"),
    (["trainer.num_nodes=0"], "trainer.num_nodes", "expected an integer >= 1"),
    (["trainer.num_nodes=abc"], "trainer.num_nodes", "could not be converted to Integer"),
    (["trainer.accelerator=tpu"], "trainer.accelerator", "'tpu'"),
    (["progress=maybe"], "progress", "not a valid bool"),
    (["data=file"], "data.path", "not set"),
    (["data=file", "data.path=/no/such/file.npz"], "data.path", "does not exist"),
    (["+nope=1"], "nope", "not a field of the 'train' config"),
    (["-m", "model.n_components=1,abc"], "model.n_components", "sweep job"),
])
def test_bad_train_values_are_one_line_naming_the_field(capsys, argv, field, words):
    err = refused(capsys, "train", argv)
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"error: {field}: ") and words in err and "; fix: " in err, err


def test_train_summary_warns_when_conditioning_is_worse_than_the_prior():
    import logging

    from torchpromp.pipeline.cli import summary_lines

    out = {"val_rms": 0.02, "n_val": 7, "n_train": 30, "loocv": {"rms": 0.03, "rms_std": 0.01},
           "val_baselines": {"vs_prior": 1.06, "vs_nn": 0.9, "coverage_95": 0.95}}
    lines = summary_lines(out)
    assert [lvl for lvl, _ in lines] == [logging.INFO, logging.WARNING, logging.INFO]
    assert "worse than the recognized task's mean (1.06 x)" in lines[1][1]
    assert "model.coupling_shrinkage=1.0" in lines[1][1] and "chance" not in lines[1][1]
    assert lines[2][1].startswith("leave-one-out RMS of the inferred DoFs over the 30 ")
    out["val_baselines"]["vs_prior"], out["n_val"] = 0.98, 3
    lines = summary_lines(out)
    assert [lvl for lvl, _ in lines] == [logging.INFO, logging.INFO]
    assert "from 3 held-out demos only" in lines[0][1]
    # worse than the nearest neighbour, a band that holds 82 %: a warning each
    out["val_baselines"].update(vs_nn=1.22, coverage_95=0.819)
    out["n_val"] = 7
    lines = summary_lines(out)
    assert [lvl for lvl, _ in lines] == [logging.INFO, logging.WARNING, logging.WARNING,
                                         logging.INFO]
    assert "nearest training demo predicts better" in lines[1][1]
    assert "95 % band is too narrow here (81.9 %)" in lines[2][1] and "**" not in lines[2][1]


def test_a_sweep_run_folder_as_ckpt_path_says_to_quote_it(capsys):
    """A sweep's run folder holds '=' and ',' (2_model.n_components=4/model.pt): Hydra's
    grammar error becomes one line with the quoted override."""
    path = "multirun/train/x/2_data=csv_dir,model.n_components=4/model.pt"
    err = refused(capsys, "evaluate", [f"ckpt_path={path}"])
    assert err == (f"error: the value of ckpt_path holds characters of Hydra's override "
                   f"grammar; fix: quote it, \"ckpt_path='{path}'\"")


def test_typo_gets_the_hint_in_multirun_too(capsys):
    single = refused(capsys, "train", ["model.no_such=1"])
    multi = refused(capsys, "train", ["-m", "model.no_such=1,2"])
    for err in (single, multi):
        assert "model.no_such" in err and "hint:" in err and "+model.my_key=1" in err
    assert "(sweep job model.no_such=1)" in multi


@pytest.mark.parametrize(("argv", "field", "words"), [
    ([], "ckpt_path", "not set"),
    (["ckpt_path=/no/such/model.pt"], "ckpt_path", "does not exist"),
    (["ckpt_path=FILE", "eval.split=test"], "eval.split", "one of val, train, all"),
    (["ckpt_path=FILE", "eval.fractions=[0.0]"], "eval.fractions", "> 0"),
    (["ckpt_path=FILE", "eval.evaluations=[speed]"], "eval.evaluations", "unknown"),
    (["experiment=all", "quick=true", "reports=true"], "reports", "never go into reports/"),
])
def test_bad_evaluate_values(capsys, tmp_path, argv, field, words):
    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"x")
    err = refused(capsys, "evaluate", [a.replace("FILE", str(ckpt)) for a in argv])
    assert len(err.splitlines()) == 1 and err.startswith(f"error: {field}: "), err
    assert words in err and "; fix: " in err, err


@pytest.mark.parametrize(("name", "argv"), [
    ("train", []), ("train", ["experiment=tiny"]), ("train", ["model=single", "data=pole"]),
    ("train", ["model.reg_covar=auto", "model.obs_noise=1e-3", "model.covariance_type=diag"]),
    ("train", ["model.reg_covar=0", "model.obs_noise=1", "model.coupling_shrinkage=0.5"]),
    ("train", ["model.obs_noise=0"]),                   # exact observations, as the model
    ("train", ["model.reg_covar=oas"]), ("train", ["model.reg_covar=ledoit_wolf"]),
    ("train", ["model.covariance_type=ppca", "model.n_factors=auto"]),
    ("train", ["-m", "model.n_components=1,2,3", "seed=range(0,2)"]),
    ("train", ["logger=none", "val_fraction=0"]), ("train", ["--cfg", "job"]),
    ("evaluate", ["experiment=e2_toolbox", "quick=true"]),
    ("evaluate", ["experiment=all", "reports=true"]),
])
def test_valid_command_lines_pass(name, argv):
    check_overrides(CONFIG_DIR, name, argv=argv)       # no SystemExit


def test_every_experiment_option_validates_for_evaluate():
    names = sorted(p.stem for p in (CONFIG_DIR / "experiment").glob("*.yaml"))
    assert len(names) >= 7
    for name in names:
        if name != "tiny":                      # tiny is a training experiment
            check_overrides(CONFIG_DIR, "evaluate", argv=[f"experiment={name}", "quick=true"])


def test_every_yaml_option_satisfies_its_schema():
    """The YAML values and the typed schema agree for every option of every group."""
    opts = {g: sorted(p.stem for p in (CONFIG_DIR / g).glob("*.yaml"))
            for g in ("data", "model", "trainer", "logger")}
    for group, names in opts.items():
        for opt in names:
            if (group, opt) in {("data", "file"), ("data", "csv_dir"), ("data", "csv_streams"),
                                ("trainer", "gpu")}:
                continue                              # need a path / a GPU: tested below
            validate_config(compose("train", [f"{group}={opt}"]), "train",
                            cuda_count=0, cpu_count=2)
    validate_config(compose("train", ["trainer=gpu"]), "train", cuda_count=1, cpu_count=2)
    register_configs()
    from hydra.core.config_store import ConfigStore

    node = ConfigStore.instance().load("schema/train.yaml").node
    assert node.model.n_components == 3 and node.trainer.log_every == 1


@pytest.mark.parametrize(("argv", "cuda", "cpus", "words"), [
    (["trainer=gpu"], 0, 2, "'cuda' needs a CUDA GPU and none is available"),
    (["trainer=gpu", "trainer.devices=2"], 1, 16, "only 1 CUDA device(s)"),
    (["trainer.devices=4"], 0, 2, "trainer.devices=4 processes but this machine has only 2"),
    (["trainer=ddp"], 0, 1, "trainer.devices=2 processes but this machine has only 1"),
])
def test_machine_checks(argv, cuda, cpus, words):
    cfg = compose("train", argv)
    with pytest.raises(ConfigError, match="fix: ") as exc:
        validate_config(cfg, "train", cuda_count=cuda, cpu_count=cpus)
    assert words in str(exc.value)
    validate_config(cfg, "train", cuda_count=4, cpu_count=64)          # enough: passes


def test_csv_dir_requires_observed_and_lists_the_columns(csv_dir):
    cfg = compose("train", ["data=csv_dir", f"data.path={csv_dir}"])
    with pytest.raises(ConfigError) as exc:
        validate_config(cfg, "train", cuda_count=0, cpu_count=2)
    msg = str(exc.value)
    assert msg.startswith("data.observed: data=csv_dir needs the observed (human) columns")
    assert "DoF columns of the CSVs are ['human_x', 'human_y', 'human_z', 'robot_q1'" in msg
    assert msg.endswith("fix: data.observed=[human_x,human_y,human_z] (the columns you will "
                        "observe at run time)")
    bad = compose("train", ["data=csv_dir", f"data.path={csv_dir}", "data.observed=[hand]"])
    with pytest.raises(ConfigError, match=r"\['hand'\] are not DoF columns"):
        validate_config(bad, "train", cuda_count=0, cpu_count=2)
    ok = compose("train", ["data=csv_dir", f"data.path={csv_dir}",
                           "data.observed=[human_x,human_y,human_z]"])
    validate_config(ok, "train", cuda_count=0, cpu_count=2)
    # data.columns: only those DoF columns are loaded; observed must be among them
    cols = ["data=csv_dir", f"data.path={csv_dir}", "data.observed=[human_x,human_y,human_z]"]
    bad = compose("train", [*cols, "data.columns=[human_x,robot_q9]"])
    with pytest.raises(ConfigError, match=r"data.columns: \['robot_q9'\] are not DoF columns"):
        validate_config(bad, "train", cuda_count=0, cpu_count=2)
    bad = compose("train", [*cols, "data.columns=[human_x,robot_q1]"])
    with pytest.raises(ConfigError, match=r"data.observed: \['human_y', 'human_z'\] are not"):
        validate_config(bad, "train", cuda_count=0, cpu_count=2)
    ok = compose("train", [*cols, "data.columns=[human_x,human_y,human_z,robot_q1]"])
    validate_config(ok, "train", cuda_count=0, cpu_count=2)
    from hydra.utils import instantiate

    assert instantiate(ok.data).dof_names == ["human_x", "human_y", "human_z", "robot_q1"]


def test_sweep_jobs_are_the_cartesian_product_or_each_value():
    jobs = sweep_jobs(["a=1,2", "b=x", "c=range(0,3)"])
    assert len(jobs) == 6 and ["a=1", "b=x", "c=0"] in jobs and ["a=2", "b=x", "c=2"] in jobs
    big = sweep_jobs(["a=range(0,10)", "b=range(0,10)"])           # 100 > 64 jobs
    assert len(big) == 19
    assert {j[0] for j in big} == {f"a={i}" for i in range(10)}
    assert {j[1] for j in big} == {f"b={i}" for i in range(10)}


def _sweep_records(tmp_path, jobs, fraction=None):
    for num, (k, metrics) in enumerate(jobs):
        d = tmp_path / f"{num}_model.n_components={k}"
        d.mkdir()
        (d / "model.run.json").write_text(json.dumps({
            "overrides": ["experiment=tiny", f"model.n_components={k}"], "metrics": metrics,
            **({} if fraction is None else {"val_observed_fraction": fraction})}))


def test_sweep_table_marks_the_best(tmp_path):
    from torchpromp.pipeline.sweep import collect_sweep, sweep_table

    _sweep_records(tmp_path, [
        (k, {"val_rms": rms, "lower_bound": -k, "n_iter": 5 + k,
             # the first job's record is of an older run: no baselines, no LOOCV score
             **({} if k == 1 else {"val_vs_prior": rms + 0.5, "val_vs_nn": rms + 0.25})})
        for k, rms in [(1, 0.3), (2, 0.1), (3, 0.2)]])
    rows = collect_sweep(tmp_path)
    assert [r["overrides"]["model.n_components"] for r in rows] == ["1", "2", "3"]
    lines = sweep_table(rows).splitlines()
    assert lines[0] == ("| model.n_components | val RMS | x prior | x NN | 95 % band | "
                        "LOOCV RMS | lower bound | EM iterations | choice |")
    assert lines[2:5] == ["| 1 | 0.3 | - | - | - | - | -1 | 6 |  |",
                          "| 2 | 0.1 | 0.6 | 0.35 | - | - | -2 | 7 | <- best |",
                          "| 3 | 0.2 | 0.7 | 0.45 | - | - | -3 | 8 |  |"]


def test_sweep_table_marks_the_k_that_select_n_components_chooses(tmp_path):
    """With every job's LOOCV score, the mark is the rule's K (smallest within 5 % of the
    best), not the lowest validation RMS; jobs listed out of K order change nothing."""
    from torchpromp.pipeline.model_selection import smallest_within_tolerance
    from torchpromp.pipeline.sweep import collect_sweep, sweep_table

    scores = {4: 0.100, 2: 0.130, 3: 0.103, 5: 0.099}
    _sweep_records(tmp_path, [(k, {"val_rms": 0.2 - 0.01 * k, "loocv_rms": v,
                                   "lower_bound": 0, "n_iter": 3})
                              for k, v in scores.items()])
    table = sweep_table(collect_sweep(tmp_path))
    marked = [ln for ln in table.splitlines() if "<- " in ln]
    chosen = smallest_within_tolerance(sorted(scores), [scores[k] for k in sorted(scores)])
    assert chosen == 3 and marked == ["| 3 | 0.17 | - | - | - | 0.103 | 0 | 3 | <- chosen |"]
    assert "within 5 % of the best LOOCV RMS" in table
    assert "predicted from their observed DoFs (lower" in table     # older records
    # another key swept too: the lowest LOOCV RMS is marked as the best
    (tmp_path / "0_model.n_components=4" / "model.run.json").write_text(json.dumps({
        "overrides": ["model.n_components=4", "model.n_basis=9"],
        "metrics": {"val_rms": 0.3, "loocv_rms": 0.100, "lower_bound": 0, "n_iter": 3}}))
    marked = [ln for ln in sweep_table(collect_sweep(tmp_path)).splitlines() if "<- " in ln]
    assert len(marked) == 1 and "| 5 | 0.15 | - | - | - | 0.099 |" in marked[0] \
        and "<- best" in marked[0]


def test_one_validation_demo_is_scored():
    """Six recordings and the default val_fraction=0.2 hold out one: its prediction once
    came back squeezed to ``(T, Q)`` and ``joint_rms`` read its 288 rows as 288 demos."""
    import torchpromp as tp
    from torchpromp.pipeline.metrics import joint_rms
    from torchpromp.pipeline.prediction import predict_inferred
    from torchpromp.pipeline.training import split_indices, validation_rms

    demos = tp.Demonstrations.load("toolbox")
    assert len(split_indices(6, 0.2, 0)[1]) == 1
    model = tp.InteractionProMP(n_components=2, n_basis=5, max_iter=3).fit(demos[:40])
    one = demos[[45]]
    pred = predict_inferred(model, one, squeeze=False).mean[0]
    want = float(joint_rms([pred], [one.trajectories[0][:, model.inferred]])[0])
    assert validation_rms(model, one) == want


def test_training_record_and_split(tmp_path):
    import torchpromp as tp
    from torchpromp.pipeline.evaluation_runner import select_split
    from torchpromp.pipeline.provenance import data_fingerprint, read_record, write_record
    from torchpromp.pipeline.training import split_demos, split_indices

    demos = tp.Demonstrations.load("toolbox")
    tr, va = split_indices(len(demos), 0.2, 0)
    assert sorted(tr + va) == list(range(48)) and len(va) == 10
    ref_train, ref_val = split_demos(demos, 0.2, 0)
    ckpt = tmp_path / "model.pt"
    tp.InteractionProMP(n_components=2, n_basis=5, max_iter=3).fit(ref_train).save(ckpt)
    rec = {"data": {"fingerprint": data_fingerprint(demos)},
           "split": {"seed": 0, "val_fraction": 0.2, "train": tr, "val": va}}
    write_record(ckpt, rec)
    got = read_record(ckpt)
    assert got["split"] == rec["split"]
    val, idx = select_split(demos, got, "val", ckpt)
    assert idx == va and data_fingerprint(val) == data_fingerprint(ref_val)
    train, idx = select_split(demos, got, "train", ckpt)
    assert idx == tr and data_fingerprint(train) == data_fingerprint(ref_train)
    assert select_split(demos, got, "all")[1] == list(range(48))
    with pytest.raises(ValueError, match="fingerprints differ"):
        select_split(tp.sim.pole(seed=0), got, "val", ckpt)
    with pytest.raises(ValueError, match="needs the training record"):
        select_split(demos, None, "val", ckpt)
    empty = {**got, "split": {**got["split"], "val": [], "val_fraction": 0.0}}
    with pytest.raises(ValueError, match="has no val demos"):
        select_split(demos, empty, "val", ckpt)
    # a different demo (one value changed) has a different fingerprint
    y = [t.clone() for t in demos.trajectories]
    y[5][3, 4] += 1e-9
    changed = tp.Demonstrations(y, demos.times, dof_names=demos.dof_names,
                                observed=demos.observed)
    assert data_fingerprint(changed) != data_fingerprint(demos)
    # a record does not follow a replaced checkpoint
    tp.InteractionProMP(n_components=1, n_basis=5, max_iter=3).fit(ref_train).save(ckpt)
    with pytest.raises(ValueError, match="belongs to another checkpoint"):
        read_record(ckpt)


def test_progress_switch():
    from torchpromp.pipeline.progress import (
        NullBar,
        progress_bar,
        progress_enabled,
        progress_switch,
        set_progress,
    )

    with progress_switch(False):
        assert not progress_enabled()
        assert isinstance(progress_bar(10, "x", enabled=True, rank=0, delay=0), NullBar)
    assert progress_enabled()                              # restored after the block
    try:
        set_progress(False)
        assert isinstance(progress_bar(10, "x", enabled=True, rank=0, delay=0), NullBar)
        set_progress(True)
        bar = progress_bar(10, "x", enabled=True, rank=0, delay=0)
        assert not isinstance(bar, NullBar)
        bar.close()
        with pytest.raises(TypeError, match="bool"):
            set_progress("no")
    finally:
        set_progress(True)


def test_experiment_all_writes_reports_only_when_asked(tmp_path, monkeypatch):
    from omegaconf import OmegaConf

    from torchpromp.pipeline.evaluation_runner import run_evaluation
    from torchpromp.pipeline.experiments import runner

    calls = []
    monkeypatch.setattr(runner, "run_all",
                        lambda out, quick=False, progress=True: calls.append((out, quick)))

    def cfg(**kw):
        return OmegaConf.create({"experiment_name": "all", "progress": False,
                                 "paths": {"output_dir": str(tmp_path / "out"),
                                           "reports_dir": str(tmp_path / "reports")}, **kw})

    assert run_evaluation(cfg(quick=True))["out_dir"] == str(tmp_path / "out")
    assert run_evaluation(cfg(quick=False))["out_dir"] == str(tmp_path / "out")
    assert run_evaluation(cfg(reports=True))["out_dir"] == str(tmp_path / "reports")
    assert [(str(o), q) for o, q in calls] == [(str(tmp_path / "out"), True),
                                              (str(tmp_path / "out"), False),
                                              (str(tmp_path / "reports"), False)]
    with pytest.raises(ValueError, match="never go into reports/"):
        run_evaluation(cfg(quick=True, reports=True))
    from torchpromp.pipeline.progress import progress_enabled

    assert progress_enabled()            # run_evaluation's progress=false did not leak


@pytest.mark.parametrize("override", [
    "n_components=1", "n_components=0", "obs_noise=0", "obs_noise=-0.5", "obs_noise=1e-4",
    "reg_covar=0", "reg_covar=oas", "reg_covar=-1", "coupling_shrinkage=1",
    "coupling_shrinkage=1.5", "timing_temperature=0.5", "timing_temperature=0", "tol=0",
    "tol=-1e-9", "n_init=0", "random_state=null", "random_state=-3", "scaling=none",
    "scaling=raw", "covariance_type=diag", "covariance_type=ppca", "n_factors=2",
])
def test_config_accepts_what_the_model_accepts(override):
    """The config's model fields are checked by the model's own constructor: a value passes
    the config exactly when ``InteractionProMP`` accepts it (before, the config kept its own
    ranges, and refused the exact observations ``obs_noise=0`` that the model takes)."""
    import torchpromp as tp

    key, raw = override.split("=")
    value = {"null": None}.get(raw, raw)
    for cast in (int, float):
        try:
            value = cast(raw)
            break
        except ValueError:
            continue
    try:
        tp.InteractionProMP(**{key: value})
        accepted = True
    except (TypeError, ValueError):
        accepted = False
    cfg = compose("train", [f"model.{override}"])
    if accepted:
        validate_config(cfg, "train", cuda_count=0, cpu_count=2)
    else:
        field = "n_factors" if raw in ("ppca", "factor") else key   # what ppca lacks
        with pytest.raises(ConfigError, match=rf"^model\.{field}: .*; fix: "):
            validate_config(cfg, "train", cuda_count=0, cpu_count=2)


def test_csv_dir_hints_correct_typos_and_guess_the_human(tmp_path):
    """A new user's probe: without data.observed the hint named one column; a typo in one
    name got a hint that dropped the correct ones; a wrong number of labels failed only
    after the run started (exit 1)."""
    import numpy as np

    import torchpromp as tp
    from torchpromp.data import save_csv_dir

    rng = np.random.default_rng(0)
    names = ["wrist_x", "wrist_y", "wrist_z", "elbow_x", "robot_q1", "robot_q2"]
    demos = tp.Demonstrations([rng.normal(size=(30, 6)) for _ in range(4)], dof_names=names)
    save_csv_dir(demos, tmp_path)
    base = ["data=csv_dir", f"data.path={tmp_path}"]
    with pytest.raises(ConfigError) as exc:
        validate_config(compose("train", base), "train", cuda_count=0, cpu_count=2)
    assert "fix: data.observed=[wrist_x,wrist_y,wrist_z] " in str(exc.value)
    typo = compose("train", [*base, "data.observed=[wrist_x,wrist_y,wrist_zz,elbow_x]"])
    with pytest.raises(ConfigError) as exc:
        validate_config(typo, "train", cuda_count=0, cpu_count=2)
    assert str(exc.value).startswith("data.observed: ['wrist_zz'] are not DoF columns")
    assert str(exc.value).endswith("fix: data.observed=[wrist_x,wrist_y,wrist_z,elbow_x]")
    obs = "data.observed=[wrist_x,wrist_y,wrist_z]"
    with pytest.raises(ConfigError, match=r"^data.labels: 3 labels for 4 CSV files; fix: one "):
        validate_config(compose("train", [*base, obs, "data.labels=[0,1,2]"]), "train",
                        cuda_count=0, cpu_count=2)
    validate_config(compose("train", [*base, obs, "data.labels=[0,1,2,0]"]), "train",
                    cuda_count=0, cpu_count=2)


def test_evaluate_of_a_split_the_run_did_not_keep_fails_before_running(tmp_path):
    """eval.split=val (the default) of a run trained with val_fraction=0 is exit 2 with the
    fix, before Hydra makes an output folder; with demos in the split it passes."""
    import json

    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"not read by the check")
    record = tmp_path / "model.run.json"
    record.write_text(json.dumps({"split": {"val": [], "train": [0, 1], "val_fraction": 0.0}}))
    cfg = compose("evaluate", [f"ckpt_path={ckpt}"])
    with pytest.raises(ConfigError, match=r"^eval.split: eval.split=val but the training run "
                                          r"kept no val demos \(val_fraction=0.0\); fix: "):
        validate_config(cfg, "evaluate")
    validate_config(compose("evaluate", [f"ckpt_path={ckpt}", "eval.split=train"]), "evaluate")
    record.write_text(json.dumps({"split": {"val": [2], "train": [0, 1], "val_fraction": 0.3}}))
    validate_config(cfg, "evaluate")


def test_sweep_table_says_how_much_of_the_motion_was_observed(tmp_path):
    """A probe's sweep chose K=4 from the whole motion where select_n_components(...,
    fraction=0.5) chose 3: the table names the fraction its scores observed."""
    from torchpromp.pipeline.sweep import collect_sweep, sweep_table

    _sweep_records(tmp_path, [(k, {"val_rms": 0.1, "loocv_rms": 0.1 / k, "lower_bound": 0,
                                   "n_iter": 3}) for k in (1, 2)], fraction=0.5)
    table = sweep_table(collect_sweep(tmp_path))
    assert ("predicted from the first 50 % of their observed DoFs' samples "
            "(val_observed_fraction; tp.select_n_components's fraction)") in table


def test_csv_dir_checks_read_headers_as_the_loader_does(tmp_path):
    """An audit: R-style quoted headers and a UTF-8 byte-order mark were refused (the
    loader reads them); a bare column name or index for data.observed was split into
    characters; hints suggested a random column, a name twice, or a typo for
    data.columns; an empty first file was 'no *.csv file'."""
    from hydra.utils import instantiate

    body = "".join(f"{0.1 * i},{i},{2 * i},{3 * i}\n" for i in range(5))
    for name in ("a.csv", "b.csv"):
        (tmp_path / name).write_bytes(
            b"\xef\xbb\xbf" + ('"time","human_x","human_y","robot_q1"\n' + body).encode())
    base = ["data=csv_dir", f"data.path={tmp_path}"]

    def check(*extra):
        validate_config(compose("train", [*base, *extra]), "train", cuda_count=0, cpu_count=2)

    def fails(words, *extra):
        with pytest.raises(ConfigError) as exc:
            check(*extra)
        assert words in str(exc.value), str(exc.value)
        return str(exc.value)

    check("data.observed=[human_x,human_y]")
    check("data.observed=human_x")                       # one name, as the loader takes it
    check("data.observed=0")
    cfg = compose("train", [*base, "data.observed=human_x"])
    assert instantiate(cfg.data).observed == [0]
    assert fails("'time' is the time column", "data.observed=[time,human_x]").endswith(
        "fix: data.observed=[human_x]")
    assert fails("are not DoF columns", "data.observed=[zzz]").endswith(
        "fix: data.observed=[<the DoF columns you will observe at run time>]")
    assert fails("are not DoF columns", "data.observed=[humn_x,human_x]").endswith(
        "fix: data.observed=[human_x]")
    assert fails("DoF indices 0..2", "data.observed=[7]")
    # data.columns set: a typo is corrected in data.observed; a real column is added
    cols = "data.columns=[human_x,robot_q1]"
    assert fails("are not DoF columns", cols, "data.observed=[humna_x]").endswith(
        "fix: data.observed=[human_x]")
    assert fails("are not among data.columns", cols, "data.observed=[human_y]").endswith(
        "fix: data.columns=[human_x,robot_q1,human_y]")
    # an empty first file, a pattern that matches nothing
    (tmp_path / "0.csv").write_text("")
    fails("the first file, '0.csv', has no header row", "data.observed=[human_x]")
    fails("holds no file matching 'run_*.csv'", "data.observed=[human_x]",
          "data.pattern=run_*.csv")
