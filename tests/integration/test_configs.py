"""Hydra configs, train.py -> evaluate.py round trip, sweeps, DDP equality, bad input.

The scripts run in subprocesses, as a user runs them.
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
CONFIGS = ROOT / "configs"
GROUPS = ["data", "model", "trainer", "logger", "experiment", "eval", "paths", "hydra"]


def run(script, *args, cwd=ROOT, timeout=600):
    env = dict(os.environ, HYDRA_FULL_ERROR="0", PYTHONWARNINGS="ignore")
    return subprocess.run([sys.executable, str(ROOT / script), *args], cwd=cwd, env=env, check=False,
                          capture_output=True, text=True, timeout=timeout)


def options(group):
    return sorted(p.stem for p in (CONFIGS / group).glob("*.yaml"))


def compose(name, overrides):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(str(CONFIGS), version_base="1.3"):
        return hydra_compose(name, overrides=overrides, return_hydra_config=True)


@pytest.mark.parametrize("group", ["data", "model", "trainer", "logger", "experiment"])
def test_every_option_of_every_group_composes_for_train(group):
    opts = options(group)
    assert opts, f"no options in configs/{group}"
    for opt in opts:
        cfg = compose("train", [f"{group}={opt}"])
        assert "model" in cfg and "trainer" in cfg
        if group == "model":
            assert cfg.model._target_ == "torchpromp.InteractionProMP"


@pytest.mark.parametrize("exp", options("experiment"))
def test_every_experiment_composes_for_evaluate(exp):
    cfg = compose("evaluate", [f"experiment={exp}"])
    if exp != "tiny":
        assert cfg.experiment_name
        assert cfg.task_name == exp if exp != "all" else cfg.task_name == "paper"


def test_all_groups_exist():
    for g in GROUPS:
        assert (CONFIGS / g).is_dir() and options(g), g


def test_data_configs_instantiate_demonstrations():
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    import torchpromp as tp

    for opt in ["toolbox", "pole"]:
        cfg = compose("train", [f"data={opt}"])
        data = OmegaConf.to_container(cfg.data, resolve=False)
        if "path" in data:
            data["path"] = str(ROOT / "torchpromp" / "data" / "toolbox.npz")
        if "seed" in data:
            data["seed"] = int(cfg.seed)
        demos = instantiate(data)
        assert isinstance(demos, tp.Demonstrations) and len(demos) > 10


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("train")
    r = run("train.py", "experiment=tiny", f"hydra.run.dir={out}")
    assert r.returncode == 0, r.stderr[-3000:]
    return out, r


def test_train_writes_checkpoint_and_logs(trained):
    out, r = trained
    assert (out / "model.pt").stat().st_size > 1000
    assert "checkpoint:" in r.stdout and "validation RMS" in r.stdout
    events = list((out / "tensorboard").rglob("events.out.tfevents*"))
    assert events and events[0].stat().st_size > 0
    import torchpromp as tp

    m = tp.InteractionProMP.load(out / "model.pt")
    assert m.n_components == 3 and m.n_basis == 8


def test_evaluate_round_trip(trained, tmp_path):
    out, _ = trained
    r = run("evaluate.py", f"ckpt_path={out / 'model.pt'}", f"hydra.run.dir={tmp_path}")
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((tmp_path / "results.json").read_text())
    assert res
    assert (tmp_path / "results.md").read_text().strip()
    pngs = list(tmp_path.glob("*.png"))
    assert pngs and all(p.stat().st_size > 1000 for p in pngs)


def test_multirun_sweep_of_two_values(tmp_path):
    r = run("train.py", "-m", "experiment=tiny", "logger=none", "model.n_components=1,2",
            f"hydra.sweep.dir={tmp_path}")
    assert r.returncode == 0, r.stderr[-3000:]
    ckpts = sorted(tmp_path.glob("*/model.pt"))
    assert len(ckpts) == 2
    import torchpromp as tp

    assert sorted(tp.InteractionProMP.load(c).n_components for c in ckpts) == [1, 2]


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
    assert r.returncode != 0 and "does not exist" in r.stderr


def test_ckpt_path_not_given(tmp_path):
    r = run("evaluate.py", f"hydra.run.dir={tmp_path}")
    assert r.returncode != 0 and "ckpt_path is not set" in r.stderr


def test_truncated_checkpoint(trained, tmp_path):
    out, _ = trained
    data = (out / "model.pt").read_bytes()
    bad = tmp_path / "bad.pt"
    bad.write_bytes(data[: len(data) // 2])
    r = run("evaluate.py", f"ckpt_path={bad}", f"hydra.run.dir={tmp_path / 'o'}")
    assert r.returncode != 0 and "truncated or not a torchpromp model" in r.stderr


def test_data_dofs_must_match_checkpoint(trained, tmp_path):
    out, _ = trained
    r = run("evaluate.py", f"ckpt_path={out / 'model.pt'}", "data=letter_a",
            f"hydra.run.dir={tmp_path}")
    assert r.returncode != 0 and "do not match the checkpoint" in r.stderr


def test_too_many_devices(tmp_path):
    r = run("train.py", "experiment=tiny", "logger=none", "trainer.devices=4096",
            f"hydra.run.dir={tmp_path}")
    assert r.returncode != 0 and "trainer.devices=4096" in r.stderr
