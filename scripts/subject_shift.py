"""Several people: trained on subjects A, B, C, used with their new demos and with a new
subject D. Does the unlabeled default fit group the demos by task or by person?

Run: ``OMP_NUM_THREADS=1 .venv/bin/python scripts/subject_shift.py [--seeds 0,1,2,3,4]
[--no-coupling] [--rest 0.5] [--taller]`` (~1 min per seed). Prints, per seed, for the
default fit and for ``fit(labels=True)``: recognition, cond./prior, cond./nearest
neighbour and 95 % coverage at 50 % observed (``fitted_quality``),
within-subject and for the new subject, and how far the fit's partition of the training
demos follows the tasks and the subjects (adjusted Rand index, scikit-learn).

The generator was written for a user probe (2026-12-25, docs/notes/quality.md, "Several
people"), independently of ``tp.sim``: two-person hand-overs at 4 locations, the human's
wrist, elbow and shoulder markers (9 DoFs, metres; the elbow from 2-link inverse kinematics,
the shoulder leaning with the reach), the partner's 7 joint angles (rad; damped
least-squares inverse kinematics of a KUKA-like chain to the human's hand plus 10 cm, the
human explaining 50-90 % of the target's variance, per task), 100 Hz, durations +-25 % with
smooth monotone time warps, 2 mm / 0.01 rad noise, 0.2-0.6 s of rest before half of the
recordings. Each subject has a body height (N(0, 5 cm): shoulder, arm length, hand-over
height), lateral and forward offsets, a speed (0.8-1.25x), a reach amplitude (0.85-1.15)
and an elbow swivel. ``--taller`` makes subject D 4 cm taller than the tallest training
subject.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
import torch

import torchpromp as tp
from torchpromp.pipeline.quality import fitted_quality

RATE = 100.0
REST_LOG = []   # rest (s) of each generated demo, in order (bookkeeping only)
TASKS = {   # nominal human wrist hand-over points (m), nominal duration (s)
    "low_front": (np.array([0.38, -0.08, 1.02]), 2.0),
    "mid_front": (np.array([0.42, -0.12, 1.22]), 1.6),
    "high_front": (np.array([0.36, -0.16, 1.48]), 2.6),
    "mid_left": (np.array([0.34, 0.16, 1.18]), 2.2),
}
TASK_NAMES = list(TASKS)
SHOULDER0 = np.array([0.0, -0.18, 1.42])
REST_OFF = np.array([0.06, 0.03, -0.52])      # wrist at rest relative to shoulder
L_UP, L_FORE = 0.30, 0.27
ROBOT_BASE = np.array([1.05, 0.0, 0.75])
HANDOVER_GAP = np.array([0.10, 0.0, 0.0])     # partner's hand relative to human wrist


def min_jerk(s):
    s = np.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def time_warp(rng, n, strength=0.35):
    """Smooth monotone warp [0,1]->[0,1] evaluated on n points: normalized integral of a
    positive smooth rate 1 + sum_k b_k cos(2 pi k x + phi_k)."""
    x = np.linspace(0, 1, n)
    g = np.ones(n)
    for k in (1, 2):
        b = rng.uniform(-strength, strength) / k
        g += b * np.cos(2 * np.pi * k * x + rng.uniform(0, 2 * np.pi))
    g = np.maximum(g, 0.2)
    w = np.concatenate([[0], np.cumsum((g[1:] + g[:-1]) / 2)])
    return w / w[-1]


# ------------------------------------------------------------------ robot kinematics
def _rot(axis, q):
    c, s = np.cos(q), np.sin(q)
    if axis == "z":
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])   # y


AXES = ("z", "y", "z", "y", "z", "y", "z")
LINKS = (0.0, 0.31, 0.0, 0.40, 0.0, 0.39, 0.0)   # offset along local z after joint i
EE = 0.10
BASE_R = _rot("z", np.pi)                         # facing -x


def fk(q):
    R = BASE_R.copy()
    p = ROBOT_BASE.copy()
    for i in range(7):
        R = R @ _rot(AXES[i], q[i])
        p = p + R @ np.array([0, 0, LINKS[i]])
    return p + R @ np.array([0, 0, EE])


def jac(q, eps=1e-6):
    p0 = fk(q)
    J = np.zeros((3, 7))
    for i in range(7):
        dq = q.copy()
        dq[i] += eps
        J[:, i] = (fk(dq) - p0) / eps
    return J


def ik(target, q0, q_nom, iters=80, lam=0.05, k_null=0.3):
    q = q0.copy()
    for _ in range(iters):
        e = target - fk(q)
        J = jac(q)
        JJt = J @ J.T + lam**2 * np.eye(3)
        Jp = J.T @ np.linalg.solve(JJt, np.eye(3))
        dq = Jp @ e + k_null * (np.eye(7) - Jp @ J) @ (q_nom - q)
        q = q + dq
        if np.linalg.norm(e) < 1e-5:
            break
    return q


Q_REST = np.array([0.0, 0.35, 0.0, -1.6, 0.0, 0.7, 0.0])
Q_NOM = np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.6, 0.0])


# ------------------------------------------------------------------ human kinematics
def elbow_pos(S, W, swivel, l1, l2):
    d = W - S
    r = np.linalg.norm(d)
    r = min(r, 0.985 * (l1 + l2))
    u = d / np.linalg.norm(d)
    a = (l1**2 - l2**2 + r**2) / (2 * r)
    h = np.sqrt(max(l1**2 - a**2, 1e-8))
    # reference "down" direction orthogonal to u, rotated by swivel about u
    down = np.array([0, 0, -1.0]) - u * (-u[2])
    down /= np.linalg.norm(down)
    side = np.cross(u, down)
    n = np.cos(swivel) * down + np.sin(swivel) * side
    return S + a * u + h * n


def draw_subject(rng):
    h = rng.normal(0, 0.05)                       # body height offset (m)
    return {
        "height": h,
        "lateral": rng.normal(0, 0.03),
        "forward": rng.normal(0, 0.025),
        "speed": rng.uniform(0.8, 1.25),
        "amp": rng.uniform(0.85, 1.15),
        "swivel": rng.normal(0.35, 0.15),
        "arm": 1.0 + h / 1.75,
    }


def make_world(seed, d_extreme=False):
    rng = np.random.default_rng([seed, 0])
    subjects = [draw_subject(rng) for _ in range(4)]   # A, B, C, D
    if d_extreme:   # stress test: D 4 cm taller than the tallest training subject
        h = max(s["height"] for s in subjects[:3]) + 0.04
        subjects[3].update(height=h, arm=1.0 + h / 1.75)
    coupling = {t: rng.uniform(0.5, 0.9) for t in TASK_NAMES}
    return {"subjects": subjects, "coupling": coupling}


ENDPOINT_SD = 0.025      # within-subject endpoint variation per axis (m)
SUBJECT_SD = 0.045       # approx. between-subject endpoint variation per axis (m)


def demo(rng, task, subj, coupling, coupled=True, rest_prob=0.5):
    target0, dur0 = TASKS[task]
    arm = subj["arm"]
    S0 = SHOULDER0 + np.array([subj["forward"] * 0.3, subj["lateral"], subj["height"]])
    rest = S0 + REST_OFF * arm
    # subject's hand-over point: taller people hand higher/further; amplitude scaling of reach
    tgt_subj = target0 + np.array([subj["forward"], subj["lateral"], 0.6 * subj["height"]])
    tgt_subj = rest + subj["amp"] * (tgt_subj - rest)
    endpoint = tgt_subj + rng.normal(0, ENDPOINT_SD, 3)
    via = rest + 0.5 * (endpoint - rest) + np.array([0.04, 0, 0.04]) + rng.normal(0, 0.015, 3)
    retract = rest + 0.35 * (endpoint - rest) + rng.normal(0, 0.02, 3)

    dur = dur0 / subj["speed"] * rng.uniform(0.75, 1.25)
    n = round(dur * RATE) + 1
    np.linspace(0, 1, n)
    wa = time_warp(rng, n)
    # human: reach rest->via->endpoint over [0, 0.5], hold to 0.62, retract to 1
    t_reach = 0.48 + rng.normal(0, 0.02)
    ss = wa
    W = np.empty((n, 3))
    for i, x in enumerate(ss):
        if x < t_reach:
            u = x / t_reach
            # two-segment path blended by a min-jerk progress
            p = min_jerk(u)
            W[i] = (1 - p) ** 2 * rest + 2 * p * (1 - p) * via + p**2 * endpoint
        elif x < t_reach + 0.12:
            W[i] = endpoint
        else:
            u = (x - t_reach - 0.12) / (1 - t_reach - 0.12)
            W[i] = endpoint + min_jerk(u) * (retract - endpoint)
    prog = np.clip(np.linalg.norm(W - rest, axis=1) / np.linalg.norm(endpoint - rest), 0, 1)
    lean = np.array([0.07, 0.0, -0.03]) * prog[:, None]
    S = S0 + lean
    E = np.stack([elbow_pos(S[i], W[i], subj["swivel"], L_UP * arm, L_FORE * arm)
                  for i in range(n)])

    # partner: hand target
    c = coupling
    tot_sd = np.sqrt(ENDPOINT_SD**2 + SUBJECT_SD**2)
    nominal_meet = target0 + HANDOVER_GAP
    if coupled:
        dev = endpoint - target0           # human endpoint deviation
        e_sd = tot_sd * np.sqrt((1 - c) / c)
        p_target = nominal_meet + dev + rng.normal(0, e_sd, 3)
    else:
        p_target = nominal_meet + rng.normal(0, tot_sd, 3)
    q_task = ik(nominal_meet, Q_NOM, Q_NOM)      # deterministic per task
    q_T = ik(p_target, q_task, q_task)
    q_R = Q_REST + rng.normal(0, 0.02, 7)
    # partner timing: reacts to the human (starts around 0.2, arrives around 0.55)
    if coupled:
        wb = c * wa + (1 - c) * time_warp(rng, n)
    else:
        wb = time_warp(rng, n)
    start, arrive = 0.18 + rng.normal(0, 0.02), 0.56 + rng.normal(0, 0.02)
    leave = 0.70 + rng.normal(0, 0.02)
    Q = np.empty((n, 7))
    q_back = q_R + 0.3 * (q_T - q_R)
    for i, x in enumerate(wb):
        if x < start:
            Q[i] = q_R
        elif x < arrive:
            Q[i] = q_R + min_jerk((x - start) / (arrive - start)) * (q_T - q_R)
        elif x < leave:
            Q[i] = q_T
        else:
            Q[i] = q_T + min_jerk((x - leave) / (1 - leave)) * (q_back - q_T)

    human = np.concatenate([W, E, S], axis=1)
    # rest at the start of some recordings
    REST_LOG.append(0.0)
    if rng.random() < rest_prob:
        nr = round(rng.uniform(0.2, 0.6) * RATE)
        REST_LOG[-1] = nr / RATE
        human = np.concatenate([np.repeat(human[:1], nr, 0), human])
        Q = np.concatenate([np.repeat(Q[:1], nr, 0), Q])
    human = human + rng.normal(0, 0.002, human.shape)
    Q = Q + rng.normal(0, 0.01, Q.shape)
    traj = np.concatenate([human, Q], axis=1)
    times = np.arange(traj.shape[0]) / RATE
    return traj, times


DOF_NAMES = ([f"{m}_{a}" for m in ("wrist", "elbow", "shoulder") for a in "xyz"]
             + [f"partner_q{j}" for j in range(1, 8)])
OBSERVED = list(range(9))


def generate(seed, coupled=True, train_per=(6, 8), test_within=2, test_new=5, rest_prob=0.5, d_extreme=False):
    """Return dict of numpy lists: train, within, new (each: trajs, times, labels, subjects)."""
    world = make_world(seed, d_extreme)
    rng = np.random.default_rng([seed, 1, int(coupled)])
    out = {k: {"trajs": [], "times": [], "labels": [], "subjects": []} for k in ("train", "within", "new")}

    def add(split, task, si):
        tr, tm = demo(rng, task, world["subjects"][si], world["coupling"][task], coupled, rest_prob)
        out[split]["trajs"].append(tr)
        out[split]["times"].append(tm)
        out[split]["labels"].append(task)
        out[split]["subjects"].append("ABCD"[si])
        out[split].setdefault("rest", []).append(REST_LOG[-1])

    for si in range(3):
        for task in TASK_NAMES:
            for _ in range(rng.integers(train_per[0], train_per[1] + 1)):
                add("train", task, si)
            for _ in range(test_within):
                add("within", task, si)
    for task in TASK_NAMES:
        for _ in range(test_new):
            add("new", task, 3)
    # mix the training order
    perm = rng.permutation(len(out["train"]["trajs"]))
    for k in out["train"]:
        out["train"][k] = [out["train"][k][i] for i in perm]
    out["world"] = world
    return out


def to_demos(split):
    """The split as :class:`torchpromp.Demonstrations` (task names as labels)."""
    return tp.Demonstrations(split["trajs"], times=split["times"], dof_names=DOF_NAMES,
                             observed=OBSERVED, labels=split["labels"], label_names=TASK_NAMES)


def partition_agreement(model, demos, split) -> tuple:
    """Adjusted Rand index of the fit's partition (each training demo's recognized
    component from its whole observed motion) with the tasks and with the subjects."""
    from sklearn.metrics import adjusted_rand_score
    comp = [int(model.condition(z, y[:, OBSERVED]).component)
            for z, y in zip(demos.phases(), demos.trajectories)]
    return (adjusted_rand_score(split["labels"], comp),
            adjusted_rand_score(split["subjects"], comp))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--no-coupling", action="store_true")
    ap.add_argument("--rest", type=float, default=0.5, help="share of recordings with rest")
    ap.add_argument("--taller", action="store_true", help="subject D beyond the training range")
    a = ap.parse_args()
    torch.set_num_threads(1)
    print("| seed | fit | ARI task / subject | test | recognition | cond./prior | cond./NN | "
          "95 % coverage |")
    print("|---|---|---|---|---|---|---|---|")
    for seed in (int(s) for s in a.seeds.split(",")):
        data = generate(seed, coupled=not a.no_coupling, rest_prob=a.rest, d_extreme=a.taller)
        train, within, new = (to_demos(data[k]) for k in ("train", "within", "new"))
        for name, params in (("default", None), ("labels=True", {"labels": True})):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                model = tp.InteractionProMP(n_components=len(TASK_NAMES), n_basis=20)
                model.fit(train, **(params or {}))
                res = {"within": fitted_quality(model, within, train),
                       "new subject": fitted_quality(model, new, train)}
            ari = partition_agreement(model, train, data["train"])
            for test, r in res.items():
                print(f"| {seed} | {name} | {ari[0]:.2f} / {ari[1]:.2f} | {test} | "
                      f"{r['recognition_accuracy']:.2f} | {r['ratio_prior']:.3f} | "
                      f"{r['ratio_nn']:.3f} | {r['coverage'][0.95]:.1%} |", flush=True)


if __name__ == "__main__":
    main()
