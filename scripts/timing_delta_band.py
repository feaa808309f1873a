"""The live band widened by the timing's spread to first order (measured, not adopted;
``docs/notes/phase_estimation.md``).

Output phase ``zo = (t - t0) / (alpha T)``; its variance from the timing posterior's
``alpha_std`` and ``t0_std`` (given component C) is propagated through the mean's phase
derivative: ``var += (d mu / dz)^2 var(zo)``. Every other test demo of each seed, the first
fraction of its samples (at most 15) observed with their time stamps.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python scripts/timing_delta_band.py two_agent 101,102 0.25``
(scenario, seeds, fraction; about 20 s per seed).
"""
import logging
import sys
import warnings

import numpy as np
import torch

import torchpromp as tp
from torchpromp.pipeline.prediction import observation_indices

logging.basicConfig(level=logging.ERROR); warnings.simplefilter("ignore"); torch.set_num_threads(1)
scen, seeds, frac = sys.argv[1], [int(s) for s in sys.argv[2].split(",")], float(sys.argv[3])
for seed in seeds:
    make = getattr(tp.sim, scen); tr, te = make(seed=seed), make(seed=seed, split="test")
    K = len(set(tr.labels.tolist())) if tr.labels is not None else 1
    m = tp.InteractionProMP(K, n_basis=20).fit(tr)
    cm, cd, e = [], [], []
    for i in range(0, len(te), 2):
        t, y = te.times[i], te.trajectories[i]
        idx = observation_indices(y.shape[0], frac, None, 15)
        post = tp.condition_with_phase(m, t[idx], y[idx][:, te.observed]); est = post.phase_estimate
        aT = est.alpha * est.duration
        zo = ((t - est.t0) / aT).clamp(0, 1)
        trj = post.trajectory(zo, m.inferred)
        d = post.trajectory(zo, m.inferred, derivative=True).mean * est.duration   # d mu / dz
        inside = ((t - est.t0) / aT > 0) & ((t - est.t0) / aT < 1)
        vz = (est.t0_std / aT) ** 2 + ((t - est.t0) / (est.alpha * aT)) ** 2 * est.alpha_std ** 2
        vz = vz * inside
        std2 = (trj.var + d ** 2 * vz[:, None]).sqrt()
        truth = y[:, m.inferred]
        cm.append(float(((trj.mean - truth).abs() <= 1.96 * trj.std).double().mean()))
        cd.append(float(((trj.mean - truth).abs() <= 1.96 * std2).double().mean()))
        e.append(float((trj.mean - truth).pow(2).mean().sqrt()))
    print(f"{scen} seed {seed} first {frac}: RMS {np.mean(e):.4f}; 95% coverage MAP band {np.mean(cm):.3f}, + timing (delta) {np.mean(cd):.3f}", flush=True)
