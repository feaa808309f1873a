"""The defaults on scenario seeds nothing was chosen on: mean cond./prior (worst, seeds above
1.02), cond./nearest neighbour, 95 % coverage and recognition per data set.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python scripts/fresh_seeds.py [names]`` (names among
small, two_agent, handover, weak; default all). ``evaluate_quality`` with the defaults
(``n_components`` = the number of tasks, ``n_basis=20``), first 50 % observed; "small" is
``two_agent(demos_per_task=(3, 5), timing=0.5)``. Seeds 700-711 / 700-707 (2026-12-25,
docs/notes/quality.md, "the defaults on fresh seeds").
"""

from __future__ import annotations

import argparse
import functools
import time

import numpy as np
import torch

import torchpromp as tp
from torchpromp.pipeline.quality import evaluate_quality

SETS = {
    "small": (functools.partial(tp.sim.two_agent, demos_per_task=(3, 5), timing=0.5),
              range(700, 712)),
    "two_agent": (tp.sim.two_agent, range(700, 708)),
    "handover": (tp.sim.handover_realistic, range(700, 708)),
    "weak": (tp.sim.weak_coupling, range(700, 708)),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", default=list(SETS), choices=list(SETS))
    args = ap.parse_args()
    torch.set_num_threads(1)
    for name in args.names:
        gen, seeds = SETS[name]
        rows, t0 = [], time.time()
        for seed in seeds:
            train, test = gen(seed=seed, split="train"), gen(seed=seed, split="test")
            K = len({int(v) for v in train.labels})
            r = evaluate_quality(train, test,
                                 lambda K=K: tp.InteractionProMP(n_components=K, n_basis=20))
            rows.append((r["ratio_prior"], r["ratio_nn"], r["coverage"][0.95],
                         r.get("recognition_accuracy", float("nan"))))
        a = np.array(rows)
        print(f"{name}: cond/prior {a[:, 0].mean():.3f} (worst {a[:, 0].max():.3f}, above "
              f"1.02: {int((a[:, 0] > 1.02).sum())} of {len(a)}), cond/NN {a[:, 1].mean():.3f}, "
              f"95 % coverage {100 * a[:, 2].mean():.1f} %, recognition {a[:, 3].mean():.3f} "
              f"[{time.time() - t0:.0f} s]", flush=True)


if __name__ == "__main__":
    main()
