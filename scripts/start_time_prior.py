"""The start-time prior and the default offsets of phase estimation, against the grid before.

Run from the repository root (a few minutes per data set on one CPU thread)::

    OMP_NUM_THREADS=1 python scripts/start_time_prior.py --data lab --seeds 11,21,31
    OMP_NUM_THREADS=1 python scripts/start_time_prior.py --data two_agent --seeds 1,2
    OMP_NUM_THREADS=1 python scripts/start_time_prior.py --data two_agent --seeds 1 --idle 0.5

Every ``--step``-th test demo is observed on its first 50 % (15 evenly spaced samples,
time stamps only: speed and start estimated), conditioned at the estimated timing with
``tp.condition_with_phase`` and scored over the whole demo (robot RMS, 95 % band coverage,
recognition of the demo's task). ``now`` is the default; ``before`` is the default of
before 2026-12-24 (sixth session): offsets ``t_first + duration_ * linspace(-0.5, 0.1,
31)``, flat over them (the start-time prior replaced by a flat one for this run).

Data: ``two_agent`` / ``handover_realistic`` (``tp.sim``; ``--idle S`` prepends S seconds
at rest to every test demo: a stream that begins before the human moves), or ``lab``: an
independent generator (numpy only, written for a user probe): 4 tasks with 4 / 7 / 12 / 9
training and 5 test demos each, 100 or 240 Hz, durations +-30 %, human wrist and elbow in
millimetres, a 6-joint robot in degrees that depends nonlinearly on the human's target,
40 % of the recordings starting with 0.3-0.8 s at rest, 25 % cut before their end, NaN
gaps in the human channels, clock offsets of minutes. ``--seeds`` are its training seeds;
the test set has seed ``--test-seed``.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np
import torch

import torchpromp as tp
from torchpromp.core import phase as core_phase

N_OBSERVATIONS = 15
TASKS = [  # target centre (mm), spread, duration (s), arc (mm)
    ((450., 150., 350.), 60., 2.0, (0., -80., 60.)),
    ((500., -100., -150.), 70., 2.6, (0., 60., 0.)),
    ((300., 420., 0.), 50., 3.4, (120., 0., 80.)),
    ((380., -380., 150.), 60., 1.8, (-50., 0., -90.)),
]
REST = np.array([150., 50., -450.])
HOME = np.array([0., 60., 20., 0., -10., 0.])
SHAPE = np.array([[0., 15., -10., 20., 0., 0.], [10., -15., 0., 0., 25., 0.],
                  [-20., 0., 20., -15., 0., 30.], [0., 0., -25., 0., -20., -15.]])
DOF_NAMES = ["wrist_x", "wrist_y", "wrist_z", "elbow_x", "elbow_y", "elbow_z",
             *(f"robot_q{j}" for j in range(1, 7))]


def min_jerk(s):
    s = np.clip(s, 0, 1)
    return 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5


def elbow(w, upper=300., fore=280.):
    """The elbow of a 2-link arm (shoulder at the origin) reaching ``w``, swivelled down."""
    d = np.clip(np.linalg.norm(w, axis=-1, keepdims=True), 1e-6, upper + fore - 1e-3)
    a = (upper ** 2 - fore ** 2 + d ** 2) / (2 * d)
    h = np.sqrt(np.clip(upper ** 2 - a ** 2, 0, None))
    u = w / d
    perp = np.array([0., 0., -1.]) - (u @ np.array([0., 0., -1.]))[..., None] * u
    perp /= np.linalg.norm(perp, axis=-1, keepdims=True) + 1e-9
    return a * u + h * perp


def robot_goal(target, k):
    """Six joint angles [deg], a nonlinear function of the human's target point [mm]."""
    x, y, z = target
    rx, ry, rz = 900. - x, -y, z + 200.
    r = np.hypot(rx, ry)
    q1 = np.degrees(np.arctan2(ry, rx))
    reach = np.clip(np.hypot(r, rz) / 1100., 0, 0.99)
    q5 = np.degrees(np.arctan2(rz, r)) * 1.5
    return np.array([q1, np.degrees(np.arccos(reach)) - 20., 150. * reach ** 2 - 40.,
                     30. * np.sin(q1 / 30.) + [10., -20., 40., 0.][k], q5,
                     0.005 * q1 * q5 + [0., 45., -30., 90.][k]])


def lab_recording(k, rng):
    """One recording of task ``k``: ``(times (T,), values (T, 12), motion start [s])``."""
    centre, spread, duration, arc = TASKS[k]
    rate = rng.choice([100., 240.])
    dur = duration * rng.uniform(0.7, 1.3)
    idle = rng.uniform(0.3, 0.8) if rng.random() < 0.4 else 0.0
    n = round((idle + dur) * rate) + 1
    t = np.arange(n) / rate
    target = np.array(centre) + rng.normal(0, spread, 3)
    arc = np.array(arc) * rng.uniform(0.7, 1.3)
    m = min_jerk((t - idle) / dur)[:, None]
    wrist = REST + (target - REST) * m + arc * np.sin(np.pi * m)
    mr = min_jerk((np.clip((t - idle) / dur, 0, 1) - 0.15) / 0.85)[:, None]
    goal, shape = robot_goal(target, k), SHAPE[k] * rng.uniform(0.8, 1.2)
    robot = HOME + (goal - HOME) * mr + shape * np.sin(np.pi * mr) ** 2
    human = np.concatenate([wrist, elbow(wrist)], 1) + rng.normal(0, 2.0, (n, 6))
    robot = robot + rng.normal(0, 0.2, (n, 6))
    if rng.random() < 0.4:                                  # occluded markers
        for _ in range(rng.integers(1, 4)):
            g0, gl = rng.integers(int(0.1 * n), int(0.9 * n)), max(1, int(rng.uniform(
                0.02, 0.15) * rate))
            human[g0:g0 + gl, 0:3] = np.nan
            if rng.random() < 0.3:
                human[g0:g0 + gl, 3:6] = np.nan
    keep = int(0.9 * n) if rng.random() < 0.25 else n      # cut before the end
    offset = rng.uniform(5, 500)                            # the clock of the recording
    return t[:keep] + offset, np.concatenate([human, robot], 1)[:keep], offset + idle


def lab_demos(counts, seed):
    """Shuffled recordings of the lab generator as labelled ``Demonstrations``."""
    rng = np.random.default_rng(seed)
    recs = [(k, *lab_recording(k, rng)) for k, c in enumerate(counts) for _ in range(c)]
    recs = [recs[i] for i in rng.permutation(len(recs))]
    demos = tp.Demonstrations([torch.tensor(r[2]) for r in recs],
                              times=[torch.tensor(r[1]) for r in recs], dof_names=DOF_NAMES,
                              observed=DOF_NAMES[:6], labels=[r[0] for r in recs],
                              missing="interpolate")
    return demos


def components_of_labels(model, demos) -> dict:
    """``{label: component}``: the component each task's training demos are recognized as
    (from their whole observed trajectories), by majority."""
    phases = demos.phases()
    comp = [int(model.recognize(phases[i], demos.trajectories[i][:, list(demos.observed)])
                .argmax()) for i in range(len(demos))]
    out = {}
    for lab in sorted(set(demos.labels.tolist())):
        cs = [c for c, la in zip(comp, demos.labels.tolist()) if la == lab]
        out[lab] = max(set(cs), key=cs.count)
    return out


def with_idle(times, values, seconds, observed, rng):
    """``seconds`` at rest (the first sample, with 2 mm of noise on the observed DoFs)
    before the demo."""
    dt = float(times[1] - times[0])
    n = round(seconds / dt)
    pre = values[:1].repeat(n, 1)
    pre[:, observed] += 0.002 * torch.from_numpy(rng.normal(size=(n, len(observed))))
    before = times[0] - dt * torch.arange(n, 0, -1, dtype=times.dtype)
    return torch.cat([before, times]), torch.cat([pre, values]), n


def evaluate(model, train, test, step, idle, seed) -> dict:
    """``{"before" | "now": (robot RMS, 95 % coverage, recognition)}`` over the test demos
    (a test demo is recognized right when its component is the one its task's training
    demos are recognized as)."""
    label_comp = components_of_labels(model, train)
    obs, inf = list(test.observed), list(model.inferred)
    D = float(model.duration_)
    phases = test.phases()
    rng = np.random.default_rng(seed)
    items = []
    for i in range(0, len(test), step):
        t, y, z = test.times[i], test.trajectories[i], phases[i]
        if idle > 0:
            t, y, n = with_idle(t, y, idle, obs, rng)
            z = torch.cat([torch.zeros(n, dtype=z.dtype), z])
        items.append((t, y, z, label_comp[int(test.labels[i])]))
    out = {}
    flat = core_phase.offset_log_prior
    for name in ("before", "now"):
        if name == "before":   # the grid of before, flat over the offsets
            core_phase.offset_log_prior = lambda o, *a, **k: torch.zeros_like(o)
        se, cov, acc = [], [], []
        try:
            for t, y, z, comp in items:
                seen = torch.nonzero(z <= 0.5).flatten()
                idx = seen[torch.linspace(0, len(seen) - 1, N_OBSERVATIONS).round().long()]
                kw = {"offsets": float(t[idx].min()) + D * np.linspace(-0.5, 0.1, 31)} \
                    if name == "before" else {}
                post = tp.condition_with_phase(model, t[idx], y[idx][:, obs], **kw)
                est = post.phase_estimate
                zt = ((t - est.t0) / (est.alpha * D)).clamp(0, 1)
                band = post.trajectory(zt, dofs=inf)
                ok = ~torch.isnan(y[:, inf])
                err = (band.mean - y[:, inf])[ok]
                se.append(float(err.pow(2).mean()))
                cov.append(float((err.abs() <= 1.96 * band.std[ok]).double().mean()))
                acc.append(int(post.component) == comp)
        finally:
            core_phase.offset_log_prior = flat
        out[name] = (float(np.sqrt(np.mean(se))), float(np.mean(cov)), float(np.mean(acc)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default="lab", choices=["lab", "two_agent", "handover_realistic"])
    ap.add_argument("--seeds", default="11,21,31")
    ap.add_argument("--test-seed", type=int, default=12345)
    ap.add_argument("--step", type=int, default=None,
                    help="every step-th test demo (default: 3 for two_agent, else 1)")
    ap.add_argument("--idle", type=float, default=0.0,
                    help="seconds at rest before every test demo (tp.sim data)")
    a = ap.parse_args()
    logging.disable(logging.WARNING)
    torch.set_num_threads(1)
    step = a.step or (3 if a.data == "two_agent" else 1)
    print("| data | seed | robot RMS before / now | 95 % coverage before / now | "
          "recognition before / now |")
    print("|---|---|---|---|---|")
    for seed in (int(s) for s in a.seeds.split(",")):
        if a.data == "lab":
            train, test = lab_demos((4, 7, 12, 9), seed), lab_demos((5, 5, 5, 5), a.test_seed)
        else:
            sim = getattr(tp.sim, a.data)
            train, test = sim(seed=seed, split="train"), sim(seed=seed, split="test")
        model = tp.InteractionProMP(n_components=len(set(train.labels.tolist()))).fit(train)
        r = evaluate(model, train, test, step, a.idle, seed)
        name = a.data + (f" (+{a.idle:g} s at rest)" if a.idle else "")
        print(f"| {name} | {seed} | {r['before'][0]:.4g} / {r['now'][0]:.4g} | "
              f"{100 * r['before'][1]:.1f} / {100 * r['now'][1]:.1f} % | "
              f"{r['before'][2]:.2f} / {r['now'][2]:.2f} |", flush=True)


if __name__ == "__main__":
    main()
