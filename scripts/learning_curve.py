"""How many demonstrations per task does a user need? (README "How many demonstrations")

For each realistic scenario and seed: the same ``split="test"`` demos (the scenario's
default, 5-10 per task) are predicted from the first 50 % of their observed DoFs
(``evaluate_quality``, defaults with ``n_components`` = number of tasks and
``n_basis=20``) by models fitted on ``split="train"`` recordings of the same tasks with
``n`` demos per task. The nearest-neighbour replay is reported twice: from the same
``n``-per-task training set (its own learning curve) and from the scenario's default
training set (5-10 per task, the ``make bench`` reference of the 0.8 target).

    OMP_NUM_THREADS=1 .venv/bin/python scripts/learning_curve.py [--per-task 5,8,12,20,40]
        [--seeds 0,1,2] [--figure docs/learning_curve.png]
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

import torchpromp as tp
from torchpromp.pipeline.plotting import pyplot, save_figure
from torchpromp.pipeline.quality import evaluate_quality

SCENARIOS = {"two_agent": 4, "handover_realistic": 3}


def quality(name: str, K: int, seed: int, per_task: int | None) -> dict:
    """``evaluate_quality`` of the default model fitted on ``per_task`` demos per task
    (None: the scenario's default split) on the default test split."""
    gen = getattr(tp.sim, name)
    kw = {} if per_task is None else {"demos_per_task": (per_task, per_task)}
    train, test = gen(seed=seed, split="train", **kw), gen(seed=seed, split="test")
    return evaluate_quality(train, test,
                            lambda: tp.InteractionProMP(n_components=K, n_basis=20))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-task", default="5,8,12,20,40")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--figure", default=None, help="write the curves to this PNG")
    args = ap.parse_args(argv)
    logging.getLogger("torchpromp").setLevel(logging.ERROR)
    sizes = [int(v) for v in args.per_task.split(",")]
    seeds = [int(v) for v in args.seeds.split(",")]
    print("| scenario | demos per task | cond. RMS [mm] | prior RMS [mm] | NN RMS [mm] | "
          "cond./NN (same n) | cond./NN (default set) | recognition | 95 % coverage |")
    print("|---|---|---|---|---|---|---|---|---|")
    curves = {}
    for name, K in SCENARIOS.items():
        ref = [quality(name, K, s, None)["rms_nn"] for s in seeds]
        rows = []
        for n in sizes:
            r = [quality(name, K, s, n) for s in seeds]
            rc = np.mean([v["rms_conditioned"] for v in r])
            rp = np.mean([v["rms_prior"] for v in r])
            rn = np.mean([v["rms_nn"] for v in r])
            rows.append((n, rc, rp, rn, float(np.mean(ref))))
            acc = np.mean([v["recognition_accuracy"] for v in r])
            cov = np.mean([v["coverage"][0.95] for v in r])
            print(f"| `{name}` | {n} | {1e3 * rc:.1f} | {1e3 * rp:.1f} | {1e3 * rn:.1f} | "
                  f"{rc / rn:.3f} | {rc / np.mean(ref):.3f} | {100 * acc:.1f} % | "
                  f"{100 * cov:.1f} % |", flush=True)
        curves[name] = np.array(rows)
    if args.figure:
        plt = pyplot()
        fig, axes = plt.subplots(1, len(curves), figsize=(4.2 * len(curves), 3.4))
        for ax, (name, a) in zip(np.atleast_1d(axes), curves.items()):
            ax.plot(a[:, 0], 1e3 * a[:, 1], "o-", label="conditioned (default)")
            ax.plot(a[:, 0], 1e3 * a[:, 2], "s--", label="prior mean of C")
            ax.plot(a[:, 0], 1e3 * a[:, 3], "^-", label="nearest neighbour, same n")
            ax.axhline(0.8e3 * a[0, 4], color="grey", lw=0.8, ls=":",
                       label="0.8 x NN of the default set")
            ax.set_xscale("log")
            ax.set_xticks([], minor=True)
            ax.set_xticks(a[:, 0], [f"{int(v)}" for v in a[:, 0]])
            ax.set_xlabel("training demos per task")
            ax.set_ylabel("robot RMS error [mm]")
            ax.set_title(f"{name} (seeds {args.seeds})")
            ax.legend(fontsize=7)
        fig.tight_layout()
        save_figure(fig, Path(args.figure))
        print(f"figure: {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
