"""Phase estimation on dense recordings: every sample against the thinned default.

Run from the repository root (about 15 minutes on one CPU thread for the defaults)::

    OMP_NUM_THREADS=1 python scripts/dense_timing.py --scenario handover_realistic --seeds 304,305

For every seed of a realistic scenario (held-out data: no default was chosen on seeds above
300), the defaults (K = the number of tasks) are fitted on ``split="train"`` and every
``--step``-th demo of ``split="test"`` is observed on its first 50 %, at the scenario's own
recording rate (``native``, 40-80 samples) and linearly interpolated to 300 samples
(``dense300``). The timing is estimated by ``tp.estimate_phase`` reading every sample
(``timing_spacing=None``) or at most one per ``min(speed_factors) * duration_ / 28`` s (the
default, ``core/phase_thinning``), and the model is conditioned on *every* sample at the
estimated phases. Printed: the median ``|alpha * duration_ / T - 1|`` (T the demo's true
duration), the robot's mean RMS over the whole demo [m] and the recognition accuracy (each
component named by the majority label of the training demos it recognizes).
"""

from __future__ import annotations

import argparse
import logging
import warnings

import numpy as np
import torch

import torchpromp as tp


def interpolated(tq, t, y, dofs):
    """``(len(tq), len(dofs))`` the demo's DoFs linearly interpolated at the times ``tq``."""
    return torch.stack([torch.from_numpy(np.interp(tq.numpy(), t.numpy(), y[:, d].numpy()))
                        for d in dofs], -1)


def component_labels(model, train, obs) -> dict:
    """``{component: majority label}`` of the training demos it recognizes (15 samples)."""
    votes: dict = {}
    for j in range(len(train)):
        z, y = train.phases()[j], train.trajectories[j]
        idx = torch.linspace(0, len(z) - 1, 15).long()
        votes.setdefault(int(model.condition(z[idx], y[idx][:, obs]).component), []).append(
            int(train.labels[j]))
    return {c: max(set(v), key=v.count) for c, v in votes.items()}


def run(scenario: str, seeds, step: int, modes) -> dict:
    """``{(mode, spacing): {"ae": [...], "rms": [...], "ok": [...]}}`` over the seeds."""
    res: dict = {}
    for seed in seeds:
        sim = getattr(tp.sim, scenario)
        train, test = sim(seed=seed, split="train"), sim(seed=seed, split="test")
        model = tp.InteractionProMP(n_components=len(set(train.labels.tolist())),
                                    n_basis=20).fit(train)
        obs, inf, D = list(test.observed), list(model.inferred), float(model.duration_)
        names = component_labels(model, train, obs)
        for i in range(0, len(test), step):
            y, t = test.trajectories[i].double(), test.times[i].double()
            T = float(t[-1] - t[0])
            seen = torch.nonzero(t - t[0] <= 0.5 * T).squeeze(-1)
            for mode in modes:
                if mode == "native":
                    tq, v = t[seen], y[seen][:, obs]
                else:
                    tq = t[0] + torch.linspace(0, 0.5 * T, 300, dtype=torch.float64)
                    v = interpolated(tq, t, y, obs)
                for spacing in (None, "auto"):
                    est = tp.estimate_phase(model, tq, v, timing_spacing=spacing)
                    ph = ((t - est.t0) / (est.alpha * D)).clamp(0, 1)
                    phq = ((tq - est.t0) / (est.alpha * D)).clamp(0, 1)
                    mean = model.condition(phq, v).trajectory(ph, inf).mean
                    r = res.setdefault((mode, spacing), {"ae": [], "rms": [], "ok": []})
                    r["ae"].append(abs(est.alpha * D / T - 1))
                    r["rms"].append(float((mean - y[:, inf]).pow(2).mean().sqrt()))
                    r["ok"].append(names.get(est.component, -1) == int(test.labels[i]))
        print(f"seed {seed}: {len(seen)} samples in the first half at the recording rate",
              flush=True)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="handover_realistic",
                    choices=["two_agent", "handover_realistic", "weak_coupling"])
    ap.add_argument("--seeds", default="304,305")
    ap.add_argument("--step", type=int, default=2, help="every step-th test demo")
    ap.add_argument("--modes", default="native,dense300")
    a = ap.parse_args()
    logging.disable(logging.WARNING)
    warnings.simplefilter("ignore")
    torch.set_num_threads(1)
    modes = a.modes.split(",")
    res = run(a.scenario, [int(s) for s in a.seeds.split(",")], a.step, modes)
    print(f"\n{a.scenario}, seeds {a.seeds}, first 50 % observed\n\n| samples | timing reads | "
          "median alpha error | robot RMS [m] | recognition | demos |\n|---|---|---|---|---|---|")
    for mode in modes:
        for spacing in (None, "auto"):
            r = res[(mode, spacing)]
            print(f"| {mode} | {'every sample' if spacing is None else 'thinned (default)'} | "
                  f"{np.median(r['ae']):.3f} | {np.mean(r['rms']):.4f} | "
                  f"{np.mean(r['ok']):.3f} | {len(r['ok'])} |")


if __name__ == "__main__":
    main()
