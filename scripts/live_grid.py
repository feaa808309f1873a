"""Live timing against the resolution of the candidate grid: how fine must it be?

Run from the repository root (a few minutes per seed on one CPU thread)::

    OMP_NUM_THREADS=1 python scripts/live_grid.py two_agent 801,802 0.4 2

For each seed of a scenario (``toolbox``: ``tp.sim.toolbox(seed)`` trained, ``seed +
1000`` tested; otherwise ``split="train"`` / ``split="test"``), the defaults (K = the
number of tasks, ``n_basis=20``) are fitted, and every ``step``-th test demo is observed on
its first ``fraction`` (15 evenly spaced samples, time stamps only) by
``tp.condition_with_phase`` with ``refine=False`` (what the online conditioner computes on
the same grid) on several grids; the robot is read at the demo's own time stamps through
the estimated speed and start. Printed per grid: the mean robot RMS, the 95 % band's
coverage and the compute time. Seeds 801-804 had not been used before 2026-12-25.
"""

from __future__ import annotations

import logging
import sys
import time
import warnings

import numpy as np
import torch

import torchpromp as tp
from torchpromp.core.phase import candidate_phases
from torchpromp.pipeline.prediction import observation_indices

GRIDS = {
    "full (29 x 51)": {},
    "full, refined": {"refine": True},
    "21 x 25": {"speed_factors": np.geomspace(0.5, 2, 21), "n_offsets": 25},
    "live (15 x 17)": {"speed_factors": np.geomspace(0.5, 2, 15), "n_offsets": 17},
    "coarse (9 x 9)": {"speed_factors": np.geomspace(0.5, 2, 9), "n_offsets": 9},
}


def run(scenario: str, seed: int, fraction: float, step: int) -> None:
    """Print one seed's rows."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if scenario == "toolbox":
            train, test = tp.sim.toolbox(seed), tp.sim.toolbox(seed + 1000)
        else:
            sim = getattr(tp.sim, scenario)
            train, test = sim(seed=seed, split="train"), sim(seed=seed, split="test")
        model = tp.InteractionProMP(n_components=len(set(train.labels.tolist())),
                                    n_basis=20).fit(train)
    inf, obs = model.inferred, model.observed
    res = {g: [] for g in GRIDS}
    spent = dict.fromkeys(GRIDS, 0.0)
    for i in range(0, len(test), step):
        t, y = test.times[i], test.trajectories[i]
        idx = observation_indices(y.shape[0], fraction, None, 15)
        truth = y[:, inf]
        for g, kw in GRIDS.items():
            kw = {"refine": False, **kw}
            t1 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                post = tp.condition_with_phase(model, t[idx], y[idx][:, obs], **kw)
            spent[g] += time.perf_counter() - t1
            est = post.phase_estimate
            zo = candidate_phases(t, t.new_tensor([est.alpha]), t.new_tensor([est.t0]),
                                  est.duration)[0, 0]
            tr = post.trajectory(zo, inf)
            err = tr.mean - truth
            res[g].append((float(err.pow(2).mean().sqrt()),
                           float((err.abs() <= 1.96 * tr.std).double().mean())))
    print(f"{scenario} seed {seed}, first {fraction:g}, timing temperature "
          f"{model.timing_temperature_:.3g}, {len(res[next(iter(GRIDS))])} test demos")
    for g in GRIDS:
        a = np.array(res[g])
        print(f"  {g:16s} RMS {a[:, 0].mean():.4f}  95 % band {a[:, 1].mean():.3f}  "
              f"compute {spent[g]:.1f} s")
    sys.stdout.flush()


if __name__ == "__main__":
    logging.disable(logging.WARNING)
    torch.set_num_threads(1)
    name, seeds, frac, every = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
    for s in seeds.split(","):
        run(name, int(s), frac, every)
