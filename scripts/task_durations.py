"""Each component's own speed prior against one shared prior, on tasks of different durations.

Run from the repository root (a few minutes per data set on one CPU thread)::

    OMP_NUM_THREADS=1 python scripts/task_durations.py --data lab --seeds 11,21,31
    OMP_NUM_THREADS=1 python scripts/task_durations.py --data two_agent --seeds 1,2,3
    OMP_NUM_THREADS=1 python scripts/task_durations.py --data two_agent --factors 1,1,1,1

Every test demo is observed on its first 50 % (15 evenly spaced samples, time stamps only:
speed and start estimated), conditioned at the estimated timing with
``tp.condition_with_phase`` and scored over the whole demo: robot RMS, 95 % band coverage,
recognition of the demo's task (accuracy, and the mean log loss of ``p(k | y*)``).
``shared`` is the speed prior of before 2026-12-24 (seventh session): one
``N(log alpha; 0, s^2)`` for every component, ``s`` the spread of all the training
durations; ``per task`` is the default: component k's prior centred on its own demos'
durations, with the spread pooled within the components.

Data (none of it chose anything): ``lab``, the independent generator of
``scripts/start_time_prior.py`` (its four tasks last 1.8 / 2.0 / 2.6 / 3.4 s), or a
``tp.sim`` scenario (``two_agent``, ``handover_realistic``) whose task ``k``'s demos are
played ``--factors[k]`` times as long (default 0.7 / 1.0 / 1.3 / 1.6 and 0.75 / 1.0 /
1.35; ``--factors 1,1,1,1``: the scenario as it is, tasks of equal durations).
"""

from __future__ import annotations

import argparse
import copy
import logging
import math

import numpy as np
import torch
from start_time_prior import components_of_labels, lab_demos

import torchpromp as tp
from torchpromp.core.phase import duration_log_std

N_OBSERVATIONS = 15
FACTORS = {"two_agent": "0.7,1.0,1.3,1.6", "handover_realistic": "0.75,1.0,1.35"}


def stretched(demos, factors):
    """``demos`` with task k's time stamps stretched ``factors[k]`` times about their start."""
    times = [t[0] + (t - t[0]) * factors[int(k)] for t, k in zip(demos.times, demos.labels)]
    return tp.Demonstrations(list(demos.trajectories), times=times, dof_names=demos.dof_names,
                             observed=list(demos.observed), labels=demos.labels.tolist())


def shared_prior(model, train):
    """A copy of ``model`` with the shared speed prior of before."""
    old = copy.deepcopy(model)
    old.speed_log_means_ = old.speed_log_stds_ = None
    old.duration_log_std_ = duration_log_std(train.durations)
    return old


def scores(model, train, test) -> tuple:
    """``(robot RMS, 95 % coverage, accuracy, log loss)`` over the test demos."""
    label_comp = components_of_labels(model, train)
    obs, inf = list(test.observed), list(model.inferred)
    D = float(model.duration_)
    se, cov, acc, loss = [], [], [], []
    for t, y, lab in zip(test.times, test.trajectories, test.labels.tolist()):
        seen = torch.nonzero(t - t[0] <= 0.5 * (t[-1] - t[0])).flatten()
        idx = seen[torch.linspace(0, len(seen) - 1, N_OBSERVATIONS).round().long()]
        post = tp.condition_with_phase(model, t[idx], y[idx][:, obs])
        est = post.phase_estimate
        band = post.trajectory(((t - est.t0) / (est.alpha * D)).clamp(0, 1), dofs=inf)
        ok = ~torch.isnan(y[:, inf])
        err = (band.mean - y[:, inf])[ok]
        se.append(float(err.pow(2).mean()))
        cov.append(float((err.abs() <= 1.96 * band.std[ok]).double().mean()))
        k = label_comp[int(lab)]
        acc.append(int(post.component) == k)
        loss.append(-math.log(max(float(est.component_probs[k]), 1e-300)))
    return float(np.sqrt(np.mean(se))), float(np.mean(cov)), float(np.mean(acc)), \
        float(np.mean(loss))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default="lab", choices=["lab", "two_agent", "handover_realistic"])
    ap.add_argument("--seeds", default=None, help="default 11,21,31 (lab) or 1,2,3")
    ap.add_argument("--factors", default=None, help="task duration factors (tp.sim data)")
    a = ap.parse_args()
    logging.disable(logging.WARNING)
    torch.set_num_threads(1)
    seeds = a.seeds or ("11,21,31" if a.data == "lab" else "1,2,3")
    print("| data | seed | robot RMS shared / per task | 95 % coverage | recognition | "
          "log loss of p(k) |")
    print("|---|---|---|---|---|---|")
    for seed in (int(s) for s in seeds.split(",")):
        if a.data == "lab":
            train, test = lab_demos((4, 7, 12, 9), seed), lab_demos((5, 5, 5, 5), 12345)
            name = "lab"
        else:
            f = [float(x) for x in (a.factors or FACTORS[a.data]).split(",")]
            sim = getattr(tp.sim, a.data)
            train = stretched(sim(seed=seed, split="train"), f)
            test = stretched(sim(seed=seed, split="test"), f)
            name = f"{a.data} x({a.factors or FACTORS[a.data]})"
        model = tp.InteractionProMP(n_components=len(set(train.labels.tolist()))).fit(train)
        old, new = scores(shared_prior(model, train), train, test), scores(model, train, test)
        print(f"| {name} | {seed} | {old[0]:.4g} / {new[0]:.4g} | {100 * old[1]:.1f} / "
              f"{100 * new[1]:.1f} % | {old[2]:.2f} / {new[2]:.2f} | {old[3]:.3f} / "
              f"{new[3]:.3f} |", flush=True)


if __name__ == "__main__":
    main()
