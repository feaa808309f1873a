"""A bigger lab (6 tasks x 15 recordings): the pooled prior chosen by the folds against
always pooled, and quaternion sign flips against continuous quaternions.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python scripts/big_lab.py`` (~2 min). Prints the
robot's joint RMS [deg] of 12 held-out recordings from the first 30 / 50 / 100 % of the
human's motion (at the recordings' own phases), the 95 % coverage of the joints and the
recognition, for: the defaults on continuous quaternions, the same with the pooled prior
forced (10 pseudo-demos, the default before 2026-12-25), and the defaults on the raw
export (docs/notes/quality.md, "the pooled prior kept or dropped by the held-out folds";
docs/notes/reliability.md, fifteenth audit).

The generator was written for a user probe (2026-12-25), independently of ``tp.sim``:
two hands (3-D positions, m) and a wrist quaternion exported with a non-negative scalar
part (a switch to ``-q`` where the wrist turns past pi) and a few random hemisphere
flips; a 7-joint robot in degrees whose posture follows the right hand's goal offset
through a gain matrix drawn per task (each task's coupling its own) and a 0/1 gripper;
100 Hz, 4.5-7.5 s per task +-10 %, 0.2-0.4 s of rest at both ends, 2 mm / 0.1 deg noise.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
import torch

import torchpromp as tp
from torchpromp.model import selection

RATE, TASKS = 100.0, 6
HUMAN = ["lh_x", "lh_y", "lh_z", "rh_x", "rh_y", "rh_z", "qw", "qx", "qy", "qz"]
ROBOT = [f"j{i}_deg" for i in range(1, 8)] + ["gripper"]
LH0, RH0 = np.array([0.2, 0.25, 0.8]), np.array([0.2, -0.25, 0.8])
Q0 = np.array([0.0, -30.0, 0.0, 60.0, 0.0, 45.0, 0.0])


def minjerk(s):
    s = np.clip(s, 0, 1)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def task_params(rng) -> list:
    out = []
    for k in range(TASKS):
        out.append({"dur": 4.5 + 3.0 * k / (TASKS - 1),
                    "lh_goal": np.array([0.3 + 0.08 * k, 0.2 - 0.05 * k, 0.9 + 0.04 * (k % 3)]),
                    "rh_goal": np.array([0.35 + 0.05 * (k % 2), -0.2 - 0.04 * k,
                                         1.0 - 0.05 * (k % 3)]),
                    "axis": rng.normal(size=3), "ang0": 0.3, "ang1": 2.0 + 0.5 * k,
                    "q_amp": rng.uniform(-40, 40, size=7),
                    "q_gain": rng.uniform(-150, 150, size=(7, 3)),
                    "grip_close": 0.45 + 0.05 * (k % 3), "grip_open": 0.85})
    return out


def make_demo(p, rng, flips: int = 0):
    """``(times (T,), values (T, 18))`` of one recording."""
    dur = p["dur"] * rng.uniform(0.9, 1.1)
    rest0, rest1 = rng.uniform(0.2, 0.4), rng.uniform(0.2, 0.4)
    t = np.arange(0, rest0 + dur + rest1, 1 / RATE)
    s = (t - rest0) / dur
    lh_goal = p["lh_goal"] + rng.normal(0, 0.03, 3)
    off = rng.normal(0, 0.04, 3)
    a = minjerk(s / 0.5) - minjerk((s - 0.5) / 0.5)
    lh = LH0 + a[:, None] * (lh_goal - LH0)
    rh = RH0 + a[:, None] * (p["rh_goal"] + off - RH0)
    ang = p["ang0"] + (p["ang1"] + rng.normal(0, 0.1) - p["ang0"]) * minjerk(s)
    axis = p["axis"] + rng.normal(0, 0.05, 3)
    axis = axis / np.linalg.norm(axis)
    q = np.concatenate([np.cos(ang / 2)[:, None], np.sin(ang / 2)[:, None] * axis], 1)
    q[q[:, 0] < 0] *= -1                               # the export's w >= 0
    for _ in range(flips):
        i = rng.integers(0, len(t) - 30)
        q[i:i + rng.integers(3, 30)] *= -1
    lh, rh = lh + rng.normal(0, 0.002, lh.shape), rh + rng.normal(0, 0.002, rh.shape)
    q = q + rng.normal(0, 0.002, q.shape)
    u = (s - 0.1) / 0.8
    ar = minjerk(u / 0.5) - minjerk((u - 0.5) / 0.5)
    qj = Q0 + ar[:, None] * (p["q_amp"] + p["q_gain"] @ off)[None, :]
    qj = qj + rng.normal(0, 0.1, qj.shape)
    gc = p["grip_close"] + rng.normal(0, 0.02)
    grip = ((s >= gc) & (s < p["grip_open"])).astype(float)
    return t, np.column_stack([lh, rh, q, qj, grip])


def data_sets():
    """``(train, test)``: 90 interleaved recordings and 12 held-out ones (2 per task)."""
    rng = np.random.default_rng(0)
    ps = task_params(rng)
    order = [k for _ in range(15) for k in range(TASKS)]
    train = [make_demo(ps[k], rng, flips=2 if i % 7 == 0 else 0) for i, k in enumerate(order)]
    test_k = [k for k in range(TASKS) for _ in range(2)]
    test = [make_demo(ps[k], rng, flips=j % 2) for k, j in zip(test_k, range(12))]

    def demos(items, labels):
        return tp.Demonstrations([v for _, v in items], [t for t, _ in items],
                                 dof_names=HUMAN + ROBOT, observed=list(range(10)),
                                 labels=[f"task{k}" for k in labels])
    return demos(train, order), demos(test, test_k)


def evaluate(model, test, fraction: float) -> tuple:
    """Joint RMS [deg], the joints' 95 % coverage and the recognition."""
    joints = [model.dof_names.index(n) for n in ROBOT[:7]]
    rms, inside, right = [], [], []
    for i, (z, y) in enumerate(zip(test.phases(), test.trajectories)):
        seen = z <= fraction
        post = model.condition(z[seen], y[seen][:, test.observed])
        dist = post.trajectory(z, dofs=joints)
        err = dist.mean - y[:, joints]
        rms.append(float(err.pow(2).mean().sqrt()))
        inside.append(float((err.abs() <= 1.96 * dist.std).double().mean()))
        name = model.component_labels_[int(post.component)]
        right.append(name == test.label_names[int(test.labels[i])])
    return float(np.mean(rms)), float(np.mean(inside)), float(np.mean(right))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    raw_train, raw_test = data_sets()
    train = tp.data.continuous_quaternions(raw_train)
    test = tp.data.continuous_quaternions(raw_test, reference=raw_train)
    real = selection.choose_pooling

    def always_pooled(*args):
        return float(args[6]), real(*args)[1]

    print("| fit | pooling_ | RMS 30 / 50 / 100 % [deg] | 95 % coverage | recognition |")
    print("|---|---|---|---|---|")
    for name, tr, te, chooser in (("defaults", train, test, real),
                                  ("pooled prior forced", train, test, always_pooled),
                                  ("defaults, raw quaternions", raw_train, raw_test, real)):
        selection.choose_pooling = chooser
        try:
            model = tp.InteractionProMP(n_components=TASKS, n_basis=20).fit(tr)
        finally:
            selection.choose_pooling = real
        res = [evaluate(model, te, f) for f in (0.3, 0.5, 1.0)]
        print(f"| {name} | {model.pooling_:g} | "
              f"{' / '.join(f'{r[0]:.2f}' for r in res)} | {100 * res[0][1]:.1f} % | "
              f"{res[0][2]:.2f} |", flush=True)


if __name__ == "__main__":
    main()
