"""The robot's band in time with the timing marginalized, vs at the MAP timing (measured,
not adopted; ``docs/notes/phase_estimation.md``).

Live, the duration of the human's movement is unknown: :func:`torchpromp.condition_with_phase`
conditions at the MAP speed and start, and the robot's trajectory in time is read at the
output phases of that one timing, so the band leaves out the timing's uncertainty. This
script instead averages over the best candidates of the timing posterior given component C
(``estimate_phase(refine=False)``, the tempered likelihood and the speed prior), up to 99 %
of its mass or ``--cap`` candidates: one batched conditioning of all candidates, each read
at its own output phases, moment-matched. Every other test demo of each seed, the first
``--fraction`` of its samples (at most 15, evenly spaced) observed with their time stamps.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python scripts/timing_marginal_band.py --scenario
two_agent --seeds 101,102 --fraction 0.25 --cap 32`` (about 40 s per seed). Prints per seed
the robot RMS and the 95 % band's coverage of both.
"""

from __future__ import annotations

import argparse
import logging
import math
import warnings

import numpy as np
import torch

import torchpromp as tp


def bands(model, times, values, times_out, cap, mass=0.99):
    """``((mean, std) marginalized, (mean, std) at the MAP timing)``, each ``(T, Q)``."""
    est = tp.estimate_phase(model, times, values, refine=False)
    C, tau = est.component, est.temperature
    lp = (tau * torch.nan_to_num(est.component_log_likelihood[..., C], nan=-math.inf)
          + est.log_prior[:, None])
    p = torch.softmax(lp.reshape(-1), 0)
    order = p.argsort(descending=True)
    M = min(cap, int((p[order].cumsum(0) < mass).sum()) + 1)
    sel = order[:M]
    w = p[sel] / p[sel].sum()
    n_off = est.offsets.shape[0]
    a, o = est.speed_factors[sel // n_off], est.offsets[sel % n_off]
    z = ((times[None] - o[:, None]) / (a[:, None] * est.duration)).clamp(0, 1)
    post = model.condition(z, values.expand(M, *values.shape))
    post.component = torch.full((M,), C, dtype=torch.long)       # the task of the timing
    zo = ((times_out[None] - o[:, None]) / (a[:, None] * est.duration)).clamp(0, 1)
    tr = post.trajectory(zo, model.inferred)
    mean = (w[:, None, None] * tr.mean).sum(0)
    var = (w[:, None, None] * (tr.var + tr.mean ** 2)).sum(0) - mean ** 2
    at_map = tp.condition_with_phase(model, times, values)
    e = at_map.phase_estimate
    tm = at_map.trajectory(((times_out - e.t0) / (e.alpha * e.duration)).clamp(0, 1),
                           model.inferred)
    return (mean, var.clamp_min(0).sqrt()), (tm.mean, tm.std)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="two_agent")
    ap.add_argument("--seeds", default="101,102")
    ap.add_argument("--fraction", type=float, default=0.25)
    ap.add_argument("--cap", type=int, default=32)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    warnings.simplefilter("ignore")
    torch.set_num_threads(1)
    for seed in [int(s) for s in args.seeds.split(",")]:
        make = getattr(tp.sim, args.scenario)
        train, test = make(seed=seed), make(seed=seed, split="test")
        k = len(set(train.labels.tolist())) if train.labels is not None else 1
        model = tp.InteractionProMP(k, n_basis=20).fit(train)
        err = {"marginal": [], "map": []}
        cov = {"marginal": [], "map": []}
        for i in range(0, len(test), 2):
            t, y = test.times[i], test.trajectories[i]
            n = max(3, int(args.fraction * len(t)))
            idx = torch.linspace(0, n - 1, min(n, 15)).round().long()
            got = bands(model, t[idx], y[idx][:, test.observed], t, args.cap)
            truth = y[:, model.inferred]
            for key, (mu, sd) in zip(("marginal", "map"), got):
                err[key].append(float(((mu - truth) ** 2).mean()))
                cov[key].append(float(((mu - truth).abs() <= 1.96 * sd).double().mean()))
        print(f"{args.scenario} seed {seed}, first {args.fraction:g}: robot RMS MAP "
              f"{math.sqrt(np.mean(err['map'])):.4f} / marginal "
              f"{math.sqrt(np.mean(err['marginal'])):.4f}; 95 % coverage MAP "
              f"{np.mean(cov['map']):.3f} / marginal {np.mean(cov['marginal']):.3f}",
              flush=True)


if __name__ == "__main__":
    main()
