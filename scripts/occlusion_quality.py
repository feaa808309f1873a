"""Prediction quality when the training recordings have occlusion gaps (README "Missing samples").

Every marker of every training demo of a realistic scenario loses its three coordinates
together, in gaps of 0.1-0.5 s placed at random, until ``--fraction`` of its samples are
missing (NaN); the demos are loaded with ``missing="interpolate"``. The test demos are
complete. The quality (``evaluate_quality``, defaults, first 50 % observed) is compared
with the same fit on the complete recordings.

    OMP_NUM_THREADS=1 .venv/bin/python scripts/occlusion_quality.py [--seeds 1,2,3]
"""

from __future__ import annotations

import argparse
import logging

import numpy as np
import torch

import torchpromp as tp
from torchpromp.pipeline.quality import evaluate_quality

SCENARIOS = {"two_agent": 4, "handover_realistic": 3}


def occlude(demos: tp.Demonstrations, fraction: float, rng: np.random.Generator,
            gap=(0.1, 0.5)) -> tp.Demonstrations:
    """A copy of ``demos`` with gaps of NaN in each marker (3 consecutive DoFs)."""
    out = []
    for y, t in zip(demos.trajectories, demos.times):
        y = y.clone()
        T, D = y.shape
        for m in range(0, D, 3):
            lost = torch.zeros(T, dtype=torch.bool)
            while float(lost.float().mean()) < fraction:
                start = float(rng.uniform(float(t[0]), float(t[-1])))
                stop = start + float(rng.uniform(*gap))
                lost |= (t >= start) & (t <= stop)
            y[lost, m:m + 3] = float("nan")
        out.append(y)
    return tp.Demonstrations(out, demos.times, dof_names=demos.dof_names,
                             observed=demos.observed, labels=demos.labels, missing="interpolate")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--fractions", default="0.05,0.1,0.2")
    args = ap.parse_args(argv)
    logging.getLogger("torchpromp").setLevel(logging.WARNING)
    fractions = [float(f) for f in args.fractions.split(",")]
    print("| scenario | seed | missing in train | cond./prior | cond./NN | 95 % coverage | "
          "recognition |")
    print("|---|---|---|---|---|---|---|")
    for name, K in SCENARIOS.items():
        for seed in (int(s) for s in args.seeds.split(",")):
            train = getattr(tp.sim, name)(seed=seed, split="train")
            test = getattr(tp.sim, name)(seed=seed, split="test")
            rng = np.random.default_rng(seed)
            for frac in [0.0, *fractions]:
                tr = train if frac == 0 else occlude(train, frac, rng)
                got = sum(int(m.sum()) for m in tr.filled) / sum(y.numel() for y in
                                                                  tr.trajectories) \
                    if tr.filled is not None else 0.0
                r = evaluate_quality(tr, test, lambda K=K: tp.InteractionProMP(
                    n_components=K, n_basis=20))
                print(f"| {name} | {seed} | {100 * got:.1f} % | {r['ratio_prior']:.3f} | "
                      f"{r['ratio_nn']:.3f} | {100 * r['coverage'][0.95]:.1f} % | "
                      f"{r.get('recognition_accuracy', float('nan')):.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
