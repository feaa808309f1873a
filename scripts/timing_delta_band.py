"""The live band widened by the timing's spread to first order (measured, not adopted;
``docs/notes/phase_estimation.md``).

Output phase ``zo = (t - t0) / (alpha T)``; its variance from the timing posterior's
``alpha_std`` and ``t0_std`` (given component C) is propagated through the mean's phase
derivative: ``var += (d mu / dz)^2 var(zo)``. Every other test demo of each seed, the first
fraction of its samples (at most 15) observed with their time stamps.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python scripts/timing_delta_band.py two_agent 101,102 0.25``
(scenario, seeds, fraction; about 20 s per seed).
"""

from __future__ import annotations

import logging
import sys
import warnings

import numpy as np
import torch

import torchpromp as tp
from torchpromp.pipeline.prediction import observation_indices


def coverages(model, test, fraction):
    """Mean robot RMS and the 95 % coverage of the MAP band and of the widened one."""
    cov_map, cov_wide, err = [], [], []
    for i in range(0, len(test), 2):
        t, y = test.times[i], test.trajectories[i]
        idx = observation_indices(y.shape[0], fraction, None, 15)
        post = tp.condition_with_phase(model, t[idx], y[idx][:, test.observed])
        est = post.phase_estimate
        span = est.alpha * est.duration
        rel = (t - est.t0) / span
        zo = rel.clamp(0, 1)
        band = post.trajectory(zo, model.inferred)
        slope = post.trajectory(zo, model.inferred, derivative=True).mean * est.duration
        var_z = ((est.t0_std / span) ** 2 + (rel / est.alpha) ** 2 * est.alpha_std ** 2) \
            * ((rel > 0) & (rel < 1))
        wide = (band.var + slope ** 2 * var_z[:, None]).sqrt()
        truth = y[:, model.inferred]
        miss = (band.mean - truth).abs()
        cov_map.append(float((miss <= 1.96 * band.std).double().mean()))
        cov_wide.append(float((miss <= 1.96 * wide).double().mean()))
        err.append(float((band.mean - truth).pow(2).mean().sqrt()))
    return np.mean(err), np.mean(cov_map), np.mean(cov_wide)


def main() -> None:
    logging.basicConfig(level=logging.ERROR)
    warnings.simplefilter("ignore")
    torch.set_num_threads(1)
    scenario, seeds, fraction = sys.argv[1], sys.argv[2], float(sys.argv[3])
    for seed in [int(s) for s in seeds.split(",")]:
        make = getattr(tp.sim, scenario)
        train, test = make(seed=seed), make(seed=seed, split="test")
        k = len(set(train.labels.tolist())) if train.labels is not None else 1
        model = tp.InteractionProMP(k, n_basis=20).fit(train)
        rms, c_map, c_wide = coverages(model, test, fraction)
        print(f"{scenario} seed {seed} first {fraction:g}: RMS {rms:.4f}; 95 % coverage MAP "
              f"band {c_map:.3f}, widened by the timing {c_wide:.3f}", flush=True)


if __name__ == "__main__":
    main()
