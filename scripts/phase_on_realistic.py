"""Timing estimation on time-warped recordings: is an estimated phase better than none?

Run from the repository root (about 20 minutes on one CPU thread for the defaults)::

    OMP_NUM_THREADS=1 python scripts/phase_on_realistic.py --seeds 1,2,3,4,5

For every seed of a realistic scenario (``--scenario``, default ``two_agent``; held-out
data: no default was chosen on seeds 1-5), the defaults (K = the number of tasks) are
fitted on ``split="train"`` and every ``--step``-th demo of ``split="test"``
is observed on its first ``--fraction`` (15 samples of the 12 observed DoFs, time stamps
from its start). The robot's RMS over the whole demo is printed for the model conditioned

* ``oracle``: at the demo's own phases ``t / T`` (its total duration ``T`` known, as in
  ``bench/bench_quality.py``);
* ``nominal``: at ``(t - t_first) / model.duration_`` (no estimation: the mean speed);
* ``estimated``: at the phases of ``tp.estimate_phase(model, times, values)`` (the
  default: eq. 18 over speed and start under the timing model the fit chose,
  ``timing_parameters``, with the likelihood temperature it chose,
  ``timing_temperature_``);
* ``temperature 1``: the same without the temperature (the default of 2026-12-23);
* ``own likelihood``: the estimator under the model's own covariances and noise
  (``timing_reg_scale_ = timing_noise_scale_ = 1``, temperature 1: the default before
  2026-12-23).

The alpha error is the median of ``|alpha * duration_ / T - 1|`` over the test demos; the
last column is the timing model's ``reg`` and noise multiple next to the model's, and the
chosen temperature.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np
import torch

import torchpromp as tp

N_OBSERVATIONS = 15


def robot_rms(model, phases, idx, values, truth) -> float:
    """RMS of the robot mean at ``phases`` after conditioning on ``values`` at ``phases[idx]``."""
    inf = list(model.inferred)
    mean = model.condition(phases[idx], values).trajectory(phases, inf).mean
    return float((mean - truth).pow(2).mean().sqrt())


def rows(scenario: str, seed: int, fraction: float, step: int) -> dict:
    """Per-demo RMS and alpha errors of one seed: ``{name: [values]}``."""
    sim = getattr(tp.sim, scenario)
    train, test = (sim(seed=seed, split=s) for s in ("train", "test"))
    n_tasks = len(set(train.labels.tolist()))
    model = tp.InteractionProMP(n_components=n_tasks, n_basis=20).fit(train)
    chosen = model.timing_scales()[:2]
    obs, inf = list(test.observed), list(model.inferred)
    duration = float(model.duration_)
    out: dict = {}
    for i in range(0, len(test), step):
        y, t, z = test.trajectories[i], test.times[i], test.phases()[i]
        T = float(t[-1] - t[0])
        seen = torch.nonzero(t - t[0] <= fraction * T).squeeze(-1)
        idx = seen[torch.linspace(0, len(seen) - 1, min(N_OBSERVATIONS, len(seen))).long()]
        values, truth = y[idx][:, obs], y[:, inf]
        nominal = ((t - t[idx[0]]) / duration).clamp(0, 1)
        out.setdefault("oracle", []).append(robot_rms(model, z, idx, values, truth))
        out.setdefault("nominal", []).append(robot_rms(model, nominal, idx, values, truth))
        for name, scales, tau in (("estimated", chosen, "auto"), ("temperature 1", chosen, 1.0),
                                  ("own likelihood", (1.0, 1.0), 1.0)):
            model.timing_reg_scale_, model.timing_noise_scale_ = scales
            est = tp.estimate_phase(model, t[idx], values, temperature=tau)
            phases = ((t - est.t0) / (est.alpha * duration)).clamp(0, 1)
            out.setdefault(name, []).append(robot_rms(model, phases, idx, values, truth))
            out.setdefault(f"|alpha err| {name}", []).append(abs(est.alpha * duration / T - 1))
        model.timing_reg_scale_, model.timing_noise_scale_ = chosen
    sel = model.selection_
    out["choice"] = (f"{sel.timing_reg:g} / {sel.timing_noise:g} ({sel.reg:g} / "
                     f"{sel.noise:g}), {model.timing_temperature_:g}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="two_agent",
                    choices=["two_agent", "handover_realistic", "weak_coupling"])
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--fraction", type=float, default=0.5)
    ap.add_argument("--step", type=int, default=3, help="every step-th test demo")
    a = ap.parse_args()
    logging.disable(logging.WARNING)        # the estimator's grid-edge warnings
    torch.set_num_threads(1)
    names = ["oracle", "nominal", "estimated", "temperature 1", "own likelihood"]
    print(f"{a.scenario}, first {a.fraction:.0%} observed ({N_OBSERVATIONS} samples), robot RMS [m]"
          "\n\n| seed | " + " | ".join(names) + " | alpha error, estimated | alpha error, "
          "temperature 1 | alpha error, own likelihood | timing reg / noise (model's), "
          "temperature |\n|---|---|---|---|---|---|---|---|---|---|")
    means = {}
    for seed in (int(s) for s in a.seeds.split(",")):
        r = rows(a.scenario, seed, a.fraction, a.step)
        vals = [np.mean(r[n]) for n in names] + [np.median(r[f"|alpha err| {n}"])
                                                 for n in names[2:]]
        for n, v in zip(names + ["ae", "a1", "at"], vals):
            means.setdefault(n, []).append(v)
        print(f"| {seed} | " + " | ".join(f"{v:.4f}" for v in vals[:5]) + " | "
              + " | ".join(f"{v:.2f}" for v in vals[5:]) + f" | {r['choice']} |", flush=True)
    print("| mean | " + " | ".join(f"{np.mean(means[n]):.4f}" for n in names) + " | "
          + " | ".join(f"{np.mean(means[n]):.2f}" for n in ("ae", "a1", "at")) + " | |")


if __name__ == "__main__":
    main()
