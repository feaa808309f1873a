"""The README's "Use your own data", end to end: a folder of CSVs (written with the
library's CSV writer) -> ``train.py data=csv_dir`` (subprocess, from another directory) ->
a prediction for a new recording through the API -> ``evaluate.py`` on the held-out demos."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import torchpromp as tp
from torchpromp.data import save_csv_dir

ROOT = Path(__file__).resolve().parents[2]
HUMAN = ["human_x", "human_y", "human_z"]
TASKS = ["screw", "hold", "plate"]
MODEL = ["model.n_components=3", "model.n_basis=8", "model.n_init=1", "model.max_iter=20"]


def cli(script, *args, cwd):
    env = dict(os.environ, HYDRA_FULL_ERROR="0", PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, str(ROOT / script), *args], cwd=cwd, env=env,
                          check=False, capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_csv_folder_to_trained_model_to_prediction(tmp_path):
    demos = tp.Demonstrations.load("toolbox")
    recordings, new = tmp_path / "recordings", tmp_path / "new_recordings"
    save_csv_dir(demos[list(range(47))], recordings)        # 47 demos to learn from
    save_csv_dir(demos[[47]], new)                          # one the model never sees
    run_dir = tmp_path / "run"

    # the CLI refuses csv_dir without the observed columns, listing them
    r = cli("train.py", "data=csv_dir", f"data.path={recordings}", cwd=tmp_path)
    assert r.returncode == 2 and "the DoF columns of the CSVs are ['human_x'" in r.stderr

    # the tasks named, one name per file (sorted file order)
    tasks = [TASKS[k] for k in demos.labels[:47].tolist()]
    r = cli("train.py", "data=csv_dir", f"data.path={recordings}",
            f"data.observed=[{','.join(HUMAN)}]", f"data.labels=[{','.join(tasks)}]", *MODEL,
            "logger=none", "progress=false", f"hydra.run.dir={run_dir}", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    model = tp.InteractionProMP.load(run_dir / "model.pt")
    assert model.dof_names == list(demos.dof_names) and model.observed == [0, 1, 2]
    assert sorted(model.component_labels_) == sorted(TASKS)      # each component's task
    assert f"component -> task: {dict(enumerate(model.component_labels_))}" in r.stdout

    # the same model from Python: the same CSVs, the same seeded split, the same settings
    from torchpromp.pipeline.training import split_demos

    mine = tp.Demonstrations.from_csv_dir(recordings, observed=HUMAN)
    train, _ = split_demos(mine, 0.2, 0)
    ref = tp.InteractionProMP(n_components=3, n_basis=8, n_init=1, max_iter=20).fit(train)
    assert model.selected_values() == ref.selected_values()     # the same "auto" choice
    for name in ("means_", "covariances_", "obs_noise_"):
        torch.testing.assert_close(getattr(model, name), getattr(ref, name), rtol=1e-8,
                                   atol=1e-10)

    # predict the robot for the new recording from the first half of the human's motion
    rec = tp.Demonstrations.from_csv_dir(new, observed=HUMAN)
    z, y = rec.phases()[0], rec.trajectories[0]
    first = z <= 0.5
    robot = model.predict(z[first], y[first][:, rec.observed], z)          # (T, 7)
    assert robot.shape == (len(z), 7)
    post = model.condition(z[first], y[first][:, rec.observed])
    assert model.component_labels_[int(post.component)] == TASKS[int(demos.labels[47])]
    truth = y[:, model.inferred]
    err = (robot - truth).pow(2).mean().sqrt()
    # without the observations, the task is unknown: the prior mixture's mean is far off
    prior = (model.weights_[:, None, None] * model.trajectory(z).mean).sum(0)
    assert err < 0.25 * (prior[:, model.inferred] - truth).pow(2).mean().sqrt()
    assert err < 0.05                                          # rad

    # evaluate.py scores the held-out CSV demos, naming the data and the split
    out = tmp_path / "eval"
    r = cli("evaluate.py", f"ckpt_path={run_dir / 'model.pt'}", "eval.evaluations=[reconstruction]",
            f"hydra.run.dir={out}", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    assert res["data"]["config"]["path"] == str(recordings.resolve())
    assert res["data"]["config"]["observed"] == HUMAN
    assert res["split"]["name"] == "val" and res["n_demos"] == round(0.2 * 47)

    # evaluate.py on a new recording (other data): the nearest-neighbour baseline replays
    # the demos the model was fitted on, rebuilt from the training record
    from torchpromp.pipeline.quality import fitted_quality

    def evaluate_new(where):
        r = cli("evaluate.py", f"ckpt_path={run_dir / 'model.pt'}", "data=csv_dir",
                f"data.path={new}", f"data.observed=[{','.join(HUMAN)}]", "eval.split=all",
                "eval.evaluations=[reconstruction]", f"hydra.run.dir={tmp_path / where}",
                cwd=tmp_path)
        assert r.returncode == 0, r.stderr[-3000:]
        return json.loads((tmp_path / where / "results.json").read_text()), r

    res, _ = evaluate_new("eval_new")
    ref = fitted_quality(model, rec, train, 1.0)
    e = res["reconstruction"]["1.0"]
    assert e["nn_rms"] == pytest.approx(ref["rms_nn"], rel=1e-9)
    assert e["conditioned_vs_nn"] == pytest.approx(ref["ratio_nn"], rel=1e-9)
    assert res["rms_vs_nn"] == pytest.approx(ref["ratio_nn"], rel=1e-9)
    # training recordings changed since training: scored without the baseline, and said
    first_csv = min(recordings.glob("*.csv"))
    lines = first_csv.read_text().splitlines()
    cells = lines[1].split(",")
    cells[1] = repr(float(cells[1]) + 0.5)
    first_csv.write_text("\n".join([lines[0], ",".join(cells), *lines[2:]]) + "\n")
    res, r = evaluate_new("eval_changed")
    assert "nn_rms" not in res["reconstruction"]["1.0"] and "rms_vs_nn" not in res
    assert "prior_rms" in res["reconstruction"]["1.0"]
    assert "fingerprint differs" in r.stdout + r.stderr
    # training recordings gone: the same
    for f in recordings.glob("*.csv"):
        f.unlink()
    res, r = evaluate_new("eval_gone")
    assert "nn_rms" not in res["reconstruction"]["1.0"]
    assert "cannot be loaded" in r.stdout + r.stderr
