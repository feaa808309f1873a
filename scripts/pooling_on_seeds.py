"""The table of the pooled prior's weight on scenario seeds (docs/notes/quality.md, "Defaults, and why").

For each weight (``POOLING_DEMOS``, pseudo-demos of the pooled within-component
covariance) and each seed of ``two_agent`` and ``handover_realistic``: fit with the
defaults on ``split="train"``, predict every ``split="test"`` demo from the first 50 % of
its observed DoFs (``evaluate_quality``), and print the mean cond./nearest neighbour, the
worst cond./prior and the recognition accuracy over the seeds.

    OMP_NUM_THREADS=1 .venv/bin/python scripts/pooling_on_seeds.py --weights 2,10,30 --seeds 26-37
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

import torchpromp as tp
import torchpromp.model.regularization_choice as choice
from torchpromp.pipeline.quality import evaluate_quality

SCENARIOS = {"two_agent": 4, "handover_realistic": 3}


def seeds_of(text: str) -> list[int]:
    """``"1-13"`` or ``"1,2,5"`` -> the seeds."""
    if "-" in text:
        lo, hi = (int(v) for v in text.split("-"))
        return list(range(lo, hi + 1))
    return [int(v) for v in text.split(",")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="2,10,30")
    ap.add_argument("--seeds", default="26-37")
    args = ap.parse_args(argv)
    logging.getLogger("torchpromp").setLevel(logging.WARNING)
    default = choice.POOLING_DEMOS
    print("| seeds | weight | scenario | mean cond./NN | worst cond./prior | recognition |")
    print("|---|---|---|---|---|---|")
    try:
        for w in (float(v) for v in args.weights.split(",")):
            choice.POOLING_DEMOS = w          # read by pooling_strength() at every fit
            for name, K in SCENARIOS.items():
                rows = []
                for seed in seeds_of(args.seeds):
                    r = evaluate_quality(getattr(tp.sim, name)(seed=seed, split="train"),
                                         getattr(tp.sim, name)(seed=seed, split="test"),
                                         lambda K=K: tp.InteractionProMP(n_components=K,
                                                                         n_basis=20))
                    rows.append((r["ratio_nn"], r["ratio_prior"], r["recognition_accuracy"]))
                a = np.array(rows)
                print(f"| {args.seeds} | {w:g} | {name} | {a[:, 0].mean():.3f} | "
                      f"{a[:, 1].max():.3f} | {100 * a[:, 2].mean():.1f} % |", flush=True)
    finally:
        choice.POOLING_DEMOS = default
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
