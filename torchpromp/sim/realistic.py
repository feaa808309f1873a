"""Realistic two-agent scenarios: what real recordings of an interaction look like.

The scenarios of :mod:`torchpromp.sim.scenarios` reproduce the paper's experiments, and
are generous to a model: many demos, little timing variation, the robot's motion a
deterministic function of the human's. Real recordings of two interacting agents (human
and human, or human and robot under kinesthetic teaching) are harder in five ways, and
the generators here have all five, so that the library's defaults can be judged on
held-out data (fit on ``split="train"``, evaluate on ``split="test"``):

* **few demos**: 5-10 demos per task (the count is drawn per task and per split);
* **timing variation**: each demo replays its task's motion through a smooth, monotone,
  non-uniform time warp ``w: [0, 1] -> [0, 1]`` (the identity plus a few random sigmoid
  steps, see :func:`time_warp`) *and* over a total duration uniform in
  ``duration * [1 - timing, 1 + timing]`` (``timing = 0.25``: +-25 %);
* **weak coupling**: the inferred agent is only partly determined by the observed one.
  Each demo draws a standard-normal latent ``u_a (K, 3)`` for the observed agent's via
  points; the inferred agent's latent is
  ``u_b = sqrt(coupling) * u_a @ R.T + sqrt(1 - coupling) * e`` with ``e`` an independent
  standard-normal draw and ``R`` a task-specific orthogonal matrix (identity where the
  agents meet at the same point). Both latents are scaled by the same per-via-point
  spreads, so ``coupling`` is the fraction of the variance of the inferred agent's
  via-point variation that the observed agent's explains (its R^2): 0 makes the agents
  independent, 1 makes the inferred agent a deterministic function of the observed one.
  The inferred agent's time warp follows the same rule, ``w_b = coupling * w_a +
  (1 - coupling) * w_own`` (a convex combination of monotone warps is a monotone warp);
* **sensor noise**: white Gaussian noise of std ``noise`` (data units, metres) on every
  DoF;
* **dropped samples**: a fraction ``drop`` of each demo's interior time samples is
  removed at random (the first and last are kept, so the demo's phase stays defined), so
  time stamps are irregular; times stay strictly increasing and no NaN is ever written.

Demos therefore have different durations and sample counts. Both agents share a demo's
time stamps (one recording). Task-level parameters (via points, shoulder positions, the
coupling map ``R``) depend only on ``seed``; per-demo randomness depends on ``seed`` and
``split``, so ``split="train"`` and ``split="test"`` are different demos of the same
tasks. ``labels`` are the task indices ``0 .. n_tasks - 1``; demos are grouped by task.

Scenarios: :func:`two_agent` (two humans, 4 markers x 3-D each), :func:`handover_realistic`
(human wrist and robot end-effector, Cartesian), :func:`weak_coupling` (one task, 2 + 2
DoFs, to check that conditioning on an unrelated agent returns the prior).
Units: metres and seconds.
"""

from __future__ import annotations

import numpy as np

from ..data.demonstrations import Demonstrations
from ..data.validation import check_integer
from .human import min_jerk
from .recording import (
    check_options,
    couple_latents,
    demo_clock,
    finish_recording,
    knots,
    n_demos,
    random_rotation,
    split_generators,
    time_warp,
)

__all__ = [
    "REALISTIC_SCENARIOS",
    "handover_realistic",
    "time_warp",
    "two_agent",
    "weak_coupling",
]

# ============================================================================ two_agent
#: Marker scales along the arm (1 = hand ... 0.25 = near the shoulder), cycled.
_MARKER_SCALE = (1.0, 0.75, 0.5, 0.25)


def _marker_offsets(rng, n_markers):
    return rng.uniform(-0.03, 0.03, size=(n_markers, 3))


def _markers(hand, shoulder, offsets, n_dofs):
    """``(T, n_dofs)``: marker m at ``shoulder + s_m (hand - shoulder) + offset_m``;
    DoF d is coordinate ``d % 3`` of marker ``d // 3``."""
    cols = []
    for d in range(n_dofs):
        m, j = divmod(d, 3)
        s = _MARKER_SCALE[m % len(_MARKER_SCALE)]
        cols.append(shoulder[j] + s * (hand[:, j] - shoulder[j]) + offsets[m, j])
    return np.stack(cols, axis=1)


def two_agent(seed=0, split: str = "train", n_tasks: int = 4, demos_per_task=(5, 10),
              n_dofs: int = 12, coupling: float = 0.5, noise: float = 0.005,
              drop: float = 0.05, duration: float = 3.0, rate: float = 50.0,
              timing: float = 0.25) -> Demonstrations:
    """Two humans interacting, recorded by motion capture (4 markers x 3-D per person).

    Agent a stands at ``x ~ 0`` facing +x, agent b at ``x ~ 1.2`` facing -x; each task
    moves both right hands from rest through 1 or 2 task-specific via points to a
    task-specific goal in the space between them (b's goal near a's), as multi-segment
    minimum-jerk reaches. Each agent's markers lie along the arm: marker m of an agent is
    ``shoulder + s_m * (hand - shoulder) + offset_m`` with ``s = 1, 0.75, 0.5, 0.25``
    (hand, forearm, elbow, upper arm), so the DoFs of one agent are strongly correlated,
    as in real marker data. Per demo, the via points (start, via, goal) of a's hand vary
    by about 1.5 / 3 / 3 cm, the shoulders sway by 1 cm, and b's via-point variation is
    ``sqrt(coupling)`` times a task-specific rotation of a's plus an independent part
    (see the module docstring), with the same spreads.

    Args:
        seed: int (or ``numpy.random.Generator``); the same seed gives identical data.
        split: ``"train"`` or ``"test"``: different demos of the same tasks.
        n_tasks: number of tasks (labels ``0 .. n_tasks - 1``).
        demos_per_task: ``(low, high)``; each task's demo count is uniform in it
            (inclusive), drawn separately for each split.
        n_dofs: DoFs per agent (coordinate ``d % 3`` of marker ``d // 3``).
        coupling: in [0, 1], the fraction of b's via-point variance explained by a's.
        noise: sensor noise std [m] on every DoF.
        drop: fraction of each demo's interior samples removed at random.
        duration: nominal demo duration [s]; each demo's is uniform in
            ``duration * [1 - timing, 1 + timing]``.
        rate: sampling rate before dropping [Hz].
        timing: duration spread and time-warp strength (0: no timing variation).

    Returns:
        Demonstrations with ``M = sum of the per-task counts`` demos, each ``(T_i, D)``
        with ``D = 2 * n_dofs`` DoFs ``a_0 .. a_{n_dofs-1}`` (observed, indices
        ``0 .. n_dofs - 1``) then ``b_0 .. b_{n_dofs-1}`` (inferred), ``times`` ``(T_i,)``
        from 0 s, ``labels`` ``(M,)`` task indices; values in metres, O(0.1-1).
    """
    lo, hi = check_options(demos_per_task, coupling, noise, drop, duration, rate, timing)
    n_tasks, n_dofs = check_integer("n_tasks", n_tasks, 1), check_integer("n_dofs", n_dofs, 1)
    trng, rng = split_generators(seed, split)
    n_markers = (n_dofs + 2) // 3
    # ---------------------------------------------------------------- task parameters
    rest_a, rest_b = np.array([0.15, -0.25, 1.0]), np.array([1.05, 0.25, 1.0])
    sh_a, sh_b = np.array([0.0, -0.20, 1.40]), np.array([1.20, 0.20, 1.40])
    tasks = []
    for k in range(n_tasks):
        n_via = int(trng.integers(1, 3))
        K = n_via + 2
        y_goal = -0.35 + 0.7 * (k + trng.uniform(0.2, 0.8)) / n_tasks
        goal_a = np.array([trng.uniform(0.45, 0.65), y_goal, trng.uniform(0.95, 1.35)])
        goal_b = goal_a + np.array([trng.uniform(0.06, 0.15), *trng.uniform(-0.05, 0.05, 2)])
        via_a = [rest_a + (goal_a - rest_a) * (j + 1) / K
                 + trng.uniform(-0.12, 0.12, 3) for j in range(n_via)]
        via_b = [rest_b + (goal_b - rest_b) * (j + 1) / K
                 + trng.uniform(-0.12, 0.12, 3) for j in range(n_via)]
        tasks.append({
            "K": K,
            "pa": np.stack([rest_a, *via_a, goal_a]),
            "pb": np.stack([rest_b, *via_b, goal_b]),
            "fa": knots(trng, K), "fb": knots(trng, K),
            "sigma": np.array([0.015] + [0.03] * n_via + [0.03])[:, None],
            "R": random_rotation(trng), "off_a": _marker_offsets(trng, n_markers),
            "off_b": _marker_offsets(trng, n_markers)})
    # ---------------------------------------------------------------- demos
    counts = n_demos(rng, n_tasks, lo, hi)
    trajs, times, labels = [], [], []
    for k, task in enumerate(tasks):
        for _ in range(counts[k]):
            t, phase = demo_clock(rng, duration, rate, timing)
            w_a = time_warp(rng, timing)(phase)
            w_b = coupling * w_a + (1.0 - coupling) * time_warp(rng, timing)(phase)
            u_a = rng.standard_normal((task["K"], 3))
            u_b = couple_latents(rng, u_a, coupling, task["R"])
            hand_a = min_jerk(task["pa"] + task["sigma"] * u_a, task["fa"], w_a)
            hand_b = min_jerk(task["pb"] + task["sigma"] * u_b, task["fb"], w_b)
            s_a = sh_a + 0.01 * rng.standard_normal(3)
            s_b = sh_b + 0.01 * rng.standard_normal(3)
            y = np.concatenate([_markers(hand_a, s_a, task["off_a"], n_dofs),
                                _markers(hand_b, s_b, task["off_b"], n_dofs)], axis=1)
            t, y = finish_recording(rng, t, y, noise, drop)
            trajs.append(y)
            times.append(t)
            labels.append(k)
    names = [f"a_{d}" for d in range(n_dofs)] + [f"b_{d}" for d in range(n_dofs)]
    return Demonstrations(trajs, times, dof_names=names, observed=list(range(n_dofs)),
                          labels=np.asarray(labels, dtype=np.int64))


# ============================================================================ handover
#: Human wrist rest position and robot end-effector start position [m], robot base frame
#: (as in :mod:`torchpromp.sim.scenarios`).
_H_REST = np.array([1.00, 0.25, 0.15])
_R_START = np.array([0.39, 0.00, 0.59])


def handover_realistic(seed=0, split: str = "train", n_tasks: int = 3,
                       demos_per_task=(5, 10), coupling: float = 0.7, noise: float = 0.003,
                       drop: float = 0.05, duration: float = 2.5, rate: float = 50.0,
                       timing: float = 0.25) -> Demonstrations:
    """A human hands an object to a robot, in Cartesian space (no kinematics).

    Frame: the robot base frame of :mod:`torchpromp.sim.scenarios` (z up, x towards the
    human). Tasks differ in where the handover happens: task k's nominal handover point
    is spread across the table in y (left to right) at a task-specific x (0.60-0.80 m)
    and height (0.30-0.50 m). The human's wrist moves from rest over a raised via point
    to the handover point; the robot's end-effector moves from its start over an
    approach point to just in front of (-6 cm in x) the human's hand. Per demo, the
    human's handover point varies by about 4 cm per axis (its rest and via point by 1.5
    and 2 cm); the robot's variation is ``sqrt(coupling)`` times the human's (it goes to
    where the hand is) plus an independent part of the same size (it also has its own
    ideas), so ``coupling`` is the fraction of the robot's via-point variance explained
    by the human's.

    Args:
        seed: int (or ``numpy.random.Generator``); the same seed gives identical data.
        split: ``"train"`` or ``"test"``: different demos of the same tasks.
        n_tasks: number of handover locations (labels ``0 .. n_tasks - 1``).
        demos_per_task: ``(low, high)``; each task's demo count is uniform in it
            (inclusive), drawn separately for each split.
        coupling: in [0, 1], the fraction of the robot's variance explained by the human.
        noise: sensor noise std [m] on every DoF.
        drop: fraction of each demo's interior samples removed at random.
        duration: nominal demo duration [s]; each demo's is uniform in
            ``duration * [1 - timing, 1 + timing]``.
        rate: sampling rate before dropping [Hz].
        timing: duration spread and time-warp strength (0: no timing variation).

    Returns:
        Demonstrations with ``M`` demos, each ``(T_i, 6)``: ``human_x, human_y, human_z``
        (observed) and ``robot_x, robot_y, robot_z`` (inferred) [m]; ``times`` ``(T_i,)``
        from 0 s; ``labels`` ``(M,)`` task indices.
    """
    lo, hi = check_options(demos_per_task, coupling, noise, drop, duration, rate, timing)
    n_tasks = check_integer("n_tasks", n_tasks, 1)
    trng, rng = split_generators(seed, split)
    grasp = np.array([-0.06, 0.0, 0.0])
    tasks = []
    for k in range(n_tasks):
        y = -0.25 + 0.5 * (k + trng.uniform(0.3, 0.7)) / n_tasks
        target = np.array([trng.uniform(0.60, 0.80), y, trng.uniform(0.30, 0.50)])
        h_via = _H_REST + 0.5 * (target - _H_REST) + np.array([0.0, 0.0, 0.08])
        r_goal = target + grasp
        r_via = r_goal + np.array([-0.10, 0.0, 0.05]) + trng.uniform(-0.03, 0.03, 3)
        tasks.append({"ph": np.stack([_H_REST, h_via, target]),
                      "pr": np.stack([_R_START, r_via, r_goal]),
                      "fh": np.array([0.0, trng.uniform(0.4, 0.55), 1.0]),
                      "fr": np.array([0.0, trng.uniform(0.55, 0.75), 1.0])})
    sigma = np.array([0.015, 0.02, 0.04])[:, None]
    counts = n_demos(rng, n_tasks, lo, hi)
    trajs, times, labels = [], [], []
    for k, task in enumerate(tasks):
        for _ in range(counts[k]):
            t, phase = demo_clock(rng, duration, rate, timing)
            w_h = time_warp(rng, timing)(phase)
            w_r = coupling * w_h + (1.0 - coupling) * time_warp(rng, timing)(phase)
            u_h = rng.standard_normal((3, 3))
            u_r = couple_latents(rng, u_h, coupling)
            h = min_jerk(task["ph"] + sigma * u_h, task["fh"], w_h)
            r = min_jerk(task["pr"] + sigma * u_r, task["fr"], w_r)
            t, y = finish_recording(rng, t, np.concatenate([h, r], axis=1), noise, drop)
            trajs.append(y)
            times.append(t)
            labels.append(k)
    return Demonstrations(
        trajs, times,
        dof_names=["human_x", "human_y", "human_z", "robot_x", "robot_y", "robot_z"],
        observed=[0, 1, 2], labels=np.asarray(labels, dtype=np.int64))


# ============================================================================ weak coupling
def weak_coupling(seed=0, split: str = "train", demos_per_task=(5, 10),
                  coupling: float = 0.0, noise: float = 0.005, drop: float = 0.05,
                  duration: float = 2.0, rate: float = 50.0,
                  timing: float = 0.25) -> Demonstrations:
    """One task, two 2-D agents whose coupling is set exactly by ``coupling``.

    Agent a (``a_0, a_1``, observed) and agent b (``b_0, b_1``, inferred) each make a
    minimum-jerk reach through one via point; per demo, a's start / via / goal vary by
    1 / 3 / 4 cm and b's variation is ``sqrt(coupling) * (a's) + sqrt(1 - coupling) *
    (independent)``, DoF by DoF (the map ``R`` is the identity), so the correlation of
    ``a_j`` and ``b_j`` at the goal is about ``sqrt(coupling)``; b's time warp is
    ``coupling * w_a + (1 - coupling) * w_own``. With ``coupling=0.0`` b's via points,
    time warp and noise are drawn independently of a's: the inferred DoFs are
    statistically independent of the observed ones (they share only the demo's duration
    and time stamps, which do not change the phase-normalized motion), so conditioning
    on a should return the prior over b.

    Args:
        seed: int (or ``numpy.random.Generator``); the same seed gives identical data.
        split: ``"train"`` or ``"test"``: different demos of the same task.
        demos_per_task: ``(low, high)``; the demo count is uniform in it (inclusive).
        coupling: in [0, 1], the fraction of b's variance explained by a's.
        noise: sensor noise std [m] on every DoF.
        drop: fraction of each demo's interior samples removed at random.
        duration: nominal demo duration [s]; each demo's is uniform in
            ``duration * [1 - timing, 1 + timing]``.
        rate: sampling rate before dropping [Hz].
        timing: duration spread and time-warp strength (0: no timing variation).

    Returns:
        Demonstrations with ``M`` demos, each ``(T_i, 4)``: ``a_0, a_1`` (observed) and
        ``b_0, b_1`` (inferred) [m]; ``times`` ``(T_i,)`` from 0 s; ``labels`` ``(M,)``
        all 0.
    """
    lo, hi = check_options(demos_per_task, coupling, noise, drop, duration, rate, timing)
    trng, rng = split_generators(seed, split)
    pa = np.array([[0.0, 0.0], [0.2 + trng.uniform(-0.05, 0.05), 0.3], [0.5, 0.2]])
    pb = np.array([[0.6, 0.5], [0.4, 0.2 + trng.uniform(-0.05, 0.05)], [0.1, 0.4]])
    fa = np.array([0.0, trng.uniform(0.4, 0.6), 1.0])
    fb = np.array([0.0, trng.uniform(0.4, 0.6), 1.0])
    sigma = np.array([0.01, 0.03, 0.04])[:, None]
    n = int(n_demos(rng, 1, lo, hi)[0])
    trajs, times = [], []
    for _ in range(n):
        t, phase = demo_clock(rng, duration, rate, timing)
        w_a = time_warp(rng, timing)(phase)
        w_b = coupling * w_a + (1.0 - coupling) * time_warp(rng, timing)(phase)
        u_a = rng.standard_normal((3, 2))
        u_b = couple_latents(rng, u_a, coupling)
        a = min_jerk(pa + sigma * u_a, fa, w_a)
        b = min_jerk(pb + sigma * u_b, fb, w_b)
        t, y = finish_recording(rng, t, np.concatenate([a, b], axis=1), noise, drop)
        trajs.append(y)
        times.append(t)
    return Demonstrations(trajs, times, dof_names=["a_0", "a_1", "b_0", "b_1"],
                          observed=[0, 1], labels=np.zeros(n, dtype=np.int64))


#: The realistic scenarios by name.
REALISTIC_SCENARIOS = {
    "two_agent": two_agent,
    "handover_realistic": handover_realistic,
    "weak_coupling": weak_coupling,
}
