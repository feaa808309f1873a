"""Recognition marginalized over the timing vs at the demo's own phases (issue 8).

The quality benchmark (``bench/bench_quality.py``) recognizes the task of a test demo from
the first 50 % of the human's motion at the demo's *own* phases (eq. 16-18). Under timing
variation inside a task that likelihood treats a lagging demo as spatially far away. This
script compares, on the same fitted model and test demos, recognition by
:func:`torchpromp.estimate_phase`'s ``component_probs``, which marginalize over a grid of
speed factors and start times (``--mode free``: the defaults, start unknown; ``start``:
the start time known; ``local``: a local grid around the demo's true duration, speeds
x0.8-1.25 and offsets +-10 % of the mean duration). Either way the robot is then predicted
by conditioning at the demo's own phases, with the recognized component imposed.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python scripts/recognition_timing.py --seeds 0,1,2``
(about 15 s per seed on ``handover_realistic``). Prints, per seed, the recognition
accuracy and the mean robot RMS / nearest-neighbour RMS of both ways, and of the true
component imposed (the ceiling of better recognition).
"""

from __future__ import annotations

import argparse
import logging
import warnings

import numpy as np
import torch

import torchpromp as tp
from torchpromp.baselines.nearest_neighbor import NearestNeighbor


def component_labels(model, train) -> np.ndarray:
    """``(K,)`` the majority train label of the demos each component recognizes (-1: none)."""
    obs = list(train.observed)
    best = np.array([int(model.condition(z, y[:, obs]).component)
                     for z, y in zip(train.phases(), train.trajectories)])
    labels = train.labels.numpy()
    return np.array([np.bincount(labels[best == k]).argmax() if (best == k).any() else -1
                     for k in range(model.n_components)])


def timing_kwargs(mode: str, times: torch.Tensor, model) -> dict:
    """The candidate grid of ``estimate_phase`` for a mode (see the module docstring)."""
    if mode == "start":
        return {"offsets": times[:1]}
    if mode == "local":
        a0 = float(times[-1] - times[0]) / float(model.duration_)
        return {"speed_factors": a0 * np.geomspace(0.8, 1.25, 11),
                "offsets": float(times[0]) + float(model.duration_) * np.linspace(-0.1, 0.1, 11)}
    return {}


def robot_rms(model, z, y, n, obs, inf, component=None) -> float:
    """RMS of the robot prediction conditioned on the first n samples (component imposed)."""
    post = model.condition(z[:n], y[:n, obs])
    if component is not None:
        post.component = torch.tensor(component)
    return float(((post.trajectory(z, dofs=inf).mean - y[:, inf]) ** 2).mean().sqrt())


def run_seed(scenario: str, seed: int, mode: str, fraction: float) -> dict:
    gen = getattr(tp.sim, scenario)
    train, test = gen(seed=seed, split="train"), gen(seed=seed, split="test")
    model = tp.InteractionProMP(n_components=len(set(train.labels.tolist())),
                                n_basis=20).fit(train)
    lab = component_labels(model, train)
    nn = NearestNeighbor().fit(train)
    obs, inf = list(test.observed), list(model.inferred)
    out = {k: [] for k in ("acc_own", "acc_timing", "own", "timing", "true", "nn")}
    for i, (z, y, t) in enumerate(zip(test.phases(), test.trajectories, test.times)):
        n = max(1, round(fraction * y.shape[0]))
        truth, label = y[:, inf], int(test.labels[i])

        def rms(component=None, z=z, y=y, n=n):
            return robot_rms(model, z, y, n, obs, inf, component)

        own = int(model.condition(z[:n], y[:n, obs]).component)
        est = tp.estimate_phase(model, t[:n], y[:n, obs], **timing_kwargs(mode, t, model))
        timed = int(torch.argmax(est.component_probs))
        true = int(np.flatnonzero(lab == label)[0]) if (lab == label).any() else own
        out["acc_own"].append(lab[own] == label)
        out["acc_timing"].append(lab[timed] == label)
        out["own"].append(rms())
        out["timing"].append(rms(timed))
        out["true"].append(rms(true))
        out["nn"].append(float(((nn.predict(z[:n], y[:n, obs], z) - truth) ** 2).mean().sqrt()))
    nn_mean = np.mean(out["nn"])
    return {"acc_own": np.mean(out["acc_own"]), "acc_timing": np.mean(out["acc_timing"]),
            **{k: np.mean(out[k]) / nn_mean for k in ("own", "timing", "true")}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="handover_realistic")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--mode", default="free", choices=("free", "start", "local"))
    ap.add_argument("--fraction", type=float, default=0.5)
    args = ap.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    logging.disable(logging.WARNING)
    print("| seed | accuracy own / timing | cond./NN own / timing / true component |")
    print("|---|---|---|")
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        r = run_seed(args.scenario, seed, args.mode, args.fraction)
        rows.append(r)
        print(f"| {seed} | {r['acc_own']:.2f} / {r['acc_timing']:.2f} | {r['own']:.3f} / "
              f"{r['timing']:.3f} / {r['true']:.3f} |", flush=True)
    mean = {k: np.mean([r[k] for r in rows]) for k in rows[0]}
    print(f"| mean | {mean['acc_own']:.3f} / {mean['acc_timing']:.3f} | {mean['own']:.3f} / "
          f"{mean['timing']:.3f} / {mean['true']:.3f} |")


if __name__ == "__main__":
    main()
