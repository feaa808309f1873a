"""Synthetic human–robot scenarios of Maeda et al. (2017), Sects. 4 and 5.

Every scenario is a function ``NAME(seed=0, **options) -> Demonstrations``. Randomness
comes from ``numpy.random.default_rng(seed)`` (``seed`` may also be a
``numpy.random.Generator``): the same seed gives identical data, another seed other data.

Frames and units (the KUKA LWR 4+ scenarios):

* the robot base frame: origin at the robot base, z up, x pointing across the table to
  the human, y to the robot's left; metres. The table top is at ``z = TABLE_Z`` (0.20 m),
  the human stands on the far side (x ~ 1.15 m) facing the robot and uses the right hand,
  which rests at about ``HUMAN_REST`` = (1.00, 0.25, 0.15) m;
* DoFs ``human_x, human_y, human_z`` (the wrist / wand marker, m, observed) followed by
  ``robot_q1 .. robot_q7`` (joint angles, rad, inferred): ``D = 10``;
* the robot starts at its home posture :data:`~torchpromp.sim.robot.HOME` (flange at
  about (0.39, 0.00, 0.59) m) unless said otherwise.

Human motions are minimum-jerk movements through via points with person-to-person
variability (via points +-1-3 cm, durations +-15 %, segment timing +-10 %), motion-capture
noise (``noise``, default sigma 2 mm) and optional marker dropouts (``dropout``: each sample
lost with that probability; lost samples are removed from the demo, so lengths become
ragged). Robot motions come from IK of a few flange way-points followed by minimum-jerk
interpolation in joint space (see :mod:`torchpromp.sim.robot`); human and robot share the
time vector of a demo, sampled at ``rate`` Hz (default 50).
"""
from __future__ import annotations

import numpy as np

from ..data.demonstrations import Demonstrations
from .assembly import (
    HUMAN_DOFS,
    HUMAN_REST,
    TABLE_Z,
    TOOLBOX_TASKS,
    assemble,
    human_motion,
    raised_point,
    robot_motions,
)
from .checks import check_count, check_counts, check_recording, check_rng_seed
from .human import as_generator, jitter_knots, perturb, sample_duration
from .obstacles import letter_a, letter_a_obstacle, pole, pole_geometry
from .robot import HOME, ROBOT_DOFS, solve_waypoints
from .timing import time_scale

__all__ = [
    "HUMAN_DOFS",
    "HUMAN_REST",
    "ROBOT_DOFS",
    "TABLE_Z",
    "TOOLBOX_TASKS",
    "handover",
    "letter_a",
    "letter_a_obstacle",
    "pole",
    "pole_geometry",
    "reaching",
    "reaching_targets",
    "time_scale",
    "toolbox",
]


# ============================================================================ reaching
#: Centre of the reaching area on the table [m] and its radius (diameter 30 cm).
REACH_CENTER = (0.55, 0.0, 0.25)
REACH_RADIUS = 0.15


def reaching_targets(split: str = "train") -> np.ndarray:
    """The reaching positions of Fig. 6 (Sect. 4.2), ``(n, 3)`` metres, base frame.

    ``"train"``: 9 positions sparsely covering a circle of 30 cm diameter centred at
    ``REACH_CENTER`` = (0.55, 0.00, 0.25) (the centre, 4 at radius 7.5 cm on the diagonals,
    4 at 15 cm on the axes); ``"test"``: 11 positions in between (5 at radius 5 cm, 6 at
    11 cm); ``"all"``: train then test (20). All at table height + 5 cm (z = 0.25 m).

    Args:
        split: ``"train"`` (default), ``"test"`` or ``"all"``.

    Returns:
        ``(n, 3)`` target positions [m]: n = 9, 11 or 20.
    """
    c = np.asarray(REACH_CENTER)

    def ring(r, n, offset_deg):
        a = np.deg2rad(offset_deg + 360.0 * np.arange(n) / n)
        return c + r * np.stack([np.cos(a), np.sin(a), np.zeros(n)], axis=1)

    train = np.concatenate([c[None], ring(0.075, 4, 45.0), ring(REACH_RADIUS, 4, 0.0)])
    test = np.concatenate([ring(0.05, 5, 18.0), ring(0.11, 6, 30.0)])
    if split == "train":
        return train
    if split == "test":
        return test
    if split == "all":
        return np.concatenate([train, test])
    raise ValueError(f"reaching_targets: split must be 'train', 'test' or 'all', got {split!r}")


def reaching(seed=0, split: str = "train", repeats: int = 1, duration: float = 2.5,
             rate: float = 50.0, noise: float = 0.002, dropout: float = 0.0) -> Demonstrations:
    """Human and robot reach the same position on the table (Sect. 4.2, Fig. 6-7).

    The human's wrist moves from its rest position (on the far side of the table) over a
    raised via point to the target; the robot moves from its home posture over an approach
    point above and in front of the target to the target itself (its flange ends exactly on
    it). Human and robot start and end together.

    Args:
        seed: int or ``numpy.random.Generator``.
        split: ``"train"`` (9 targets), ``"test"`` (11) or ``"all"`` (20), see
            :func:`reaching_targets`.
        repeats: demos per target (each with its own human variability).
        duration: nominal duration [s] (each demo +-15 %).
        rate: sampling rate [Hz].
        noise: motion-capture noise std [m].
        dropout: per-sample marker dropout probability, in [0, 1).

    Returns:
        Demonstrations with ``M = n_targets * repeats`` demos of ``T ~ 107..145`` samples
        (at 50 Hz), ``D = 10`` DoFs ``human_x/y/z`` (m, observed) + ``robot_q1..7`` (rad);
        ``labels`` = target index into ``reaching_targets(split)``; an extra attribute
        ``targets`` ``(M, 3)`` (not kept by slicing or saving).
    """
    check_rng_seed("reaching", seed)
    repeats = check_count("reaching", "repeats", repeats)
    check_recording("reaching", duration, rate, noise, dropout)
    rng = as_generator(seed)
    tg_all = reaching_targets(split)
    labels = np.repeat(np.arange(len(tg_all)), repeats)
    targets = tg_all[labels]
    humans, times, knots_r, way = [], [], [], []
    for target in targets:
        T = sample_duration(rng, duration)
        rest = np.asarray(HUMAN_REST)
        pts = np.stack([rest, raised_point(rest, target, 0.10, 0.45), target])
        t, y, _ = human_motion(rng, pts, [0.0, 0.45, 1.0], T, rate, [0.02, 0.02, 0.0])
        humans.append(y)
        times.append(t)
        approach = perturb(rng, target + np.array([-0.03, 0.0, 0.08]), 0.01)
        way.append(np.stack([approach, target]))
        knots_r.append(jitter_knots(rng, [0.0, 0.6, 1.0], T))
    robots = robot_motions(np.stack(way), knots_r, times)
    return assemble(rng, humans, robots, times, labels, noise, dropout, targets=targets)


# ============================================================================ handover
#: Region of the bottle handover locations [m]: (low, high) per axis.
HANDOVER_REGION = ((0.60, 0.80), (-0.25, 0.25), (0.30, 0.50))
#: Where the robot holds the bottle at the start of a handover [m].
BOTTLE_PICK = (0.35, -0.45, 0.28)


def handover(seed=0, n_demos: int = 20, duration: float = 2.5, rate: float = 50.0,
             noise: float = 0.002, dropout: float = 0.0) -> Demonstrations:
    """The robot hands a bottle over to where the human's hand is (Sect. 4.2, Fig. 8).

    Handover locations are drawn uniformly in ``HANDOVER_REGION`` (x 0.60-0.80, y -0.25 to
    0.25, z 0.30-0.50 m). The human reaches out from rest (over a raised via point) to the
    location; the robot, which starts holding the bottle at ``BOTTLE_PICK`` (its side of the
    table; as in the paper, grasping is outside the primitive), lifts it and brings it to
    the same location, where its flange ends.

    Args:
        seed: int or ``numpy.random.Generator``.
        n_demos: number of handovers (>= 1).
        duration: nominal demo duration [s] (each demo +-15 %).
        rate: sampling rate [Hz].
        noise: motion-capture noise std [m].
        dropout: per-sample marker dropout probability, in [0, 1).

    Returns:
        Demonstrations, ``M = n_demos``, ``D = 10`` (``human_x/y/z`` observed,
        ``robot_q1..7``), all ``labels`` 0; ``targets`` ``(M, 3)`` = handover locations.
    """
    check_rng_seed("handover", seed)
    n_demos = check_count("handover", "n_demos", n_demos)
    check_recording("handover", duration, rate, noise, dropout)
    rng = as_generator(seed)
    lo, hi = np.asarray(HANDOVER_REGION).T
    targets = rng.uniform(lo, hi, size=(n_demos, 3))
    q_pick = solve_waypoints(np.asarray(BOTTLE_PICK)[None, None], HOME)[0, 0]
    humans, times, knots_r, way = [], [], [], []
    for target in targets:
        T = sample_duration(rng, duration)
        rest = np.asarray(HUMAN_REST)
        pts = np.stack([rest, raised_point(rest, target, 0.06, 0.5), target])
        t, y, _ = human_motion(rng, pts, [0.0, 0.5, 1.0], T, rate, [0.02, 0.015, 0.0])
        humans.append(y)
        times.append(t)
        lift = perturb(rng, np.array([0.42, -0.32, 0.45]), 0.01)
        pre = perturb(rng, target + np.array([-0.10, 0.0, 0.03]), 0.01)
        way.append(np.stack([lift, pre, target]))
        knots_r.append(jitter_knots(rng, [0.0, 0.35, 0.75, 1.0], T))
    robots = robot_motions(np.stack(way), knots_r, times, q_start=q_pick)
    return assemble(rng, humans, robots, times, np.zeros(n_demos, dtype=int), noise,
                     dropout, targets=targets)


# ============================================================================ toolbox
_TB_TOOLBOX = np.array([0.92, 0.02, 0.24])        # toolbox / screwdriver on the table
_TB_HANDOVER = {                                  # handover zone means, per task
    0: np.array([0.72, 0.06, 0.42]),              # plate
    1: np.array([0.74, 0.12, 0.36]),              # screw
    2: np.array([0.76, -0.02, 0.38]),             # screwdriver to the robot
}
_TB_SPREAD = np.array([0.06, 0.10, 0.05])         # +- half-widths of the handover zone
_TB_PLATE_STAND = np.array([0.20, 0.45, 0.40])
_TB_SCREW_TRAY = np.array([0.35, -0.42, 0.26])
_TB_HOLD_PLACE = np.array([0.50, -0.25, 0.50])


def toolbox(seed=0, n_demos=(15, 20, 13), duration: float = 3.0, rate: float = 50.0,
            noise: float = 0.002, dropout: float = 0.0, shuffle: bool = True) -> Demonstrations:
    """The multi-task robot coworker of Sect. 4.3 (Figs. 9-10): three interactions.

    All human motions start at rest and use the same places: the toolbox on the table in
    front of the human (B, ~(0.92, 0.02, 0.24) m) and the handover zone over the table
    (C, ~(0.74, 0.05, 0.39) m, each demo's location drawn in +-(6, 10, 5) cm around a
    task-specific mean, so the zones of the tasks overlap). The tasks differ in the shape
    and the *order* of the motion:

    * label 0, plate handover (15 demos): the human extends the hand rest -> C (one smooth
      reach) to receive a plate; the robot fetches the plate from its stand (at its left,
      stops to grasp) and brings it to the human's hand (its flange ends at C).
    * label 1, screw handover (20): the human fetches the screwdriver, rest -> B (stops,
      grasps), then reaches B -> C to receive a screw; the robot takes a screw from its
      tray (at its right) and brings it to C.
    * label 2, holding the screwdriver (13): the human hands the screwdriver over,
      rest -> C (stops at about 45 % of the demo, handing over), then returns C -> B to the
      toolbox with free hands; the robot meets the hand at C at the same moment, waits,
      and takes the tool to a holding place.

    Args:
        seed: int or ``numpy.random.Generator``; also shuffles the demo order.
        n_demos: demos per task ``(plate, screw, hold)``; 48 in all by default.
        duration: nominal demo duration [s] (+-15 % per demo).
        rate: sampling rate [Hz].
        noise: motion-capture noise std [m].
        dropout: per-sample marker dropout probability, in [0, 1).
        shuffle: shuffle the demos (labels follow).

    Returns:
        Demonstrations, ``M = 48``, ``T ~ 128..174`` (50 Hz), ``D = 10``:
        ``human_x/y/z`` (m, observed), ``robot_q1..7`` (rad); ``labels`` in {0, 1, 2}
        (names in ``TOOLBOX_TASKS``); ``targets`` ``(M, 3)``: each demo's handover point C.
    """
    check_rng_seed("toolbox", seed)
    n_demos = check_counts("toolbox", "n_demos", n_demos, len(TOOLBOX_TASKS))
    check_recording("toolbox", duration, rate, noise, dropout)
    rng = as_generator(seed)
    labels = np.concatenate([np.full(n, k) for k, n in enumerate(n_demos)])
    M = len(labels)
    humans, times, knots_r, targets = [], [], [], []
    way = {0: [], 1: [], 2: []}
    idx = {0: [], 1: [], 2: []}
    rest0 = np.asarray(HUMAN_REST)
    for i, k in enumerate(labels):
        T = sample_duration(rng, duration)
        C = _TB_HANDOVER[k] + rng.uniform(-1.0, 1.0, 3) * _TB_SPREAD
        B = _TB_TOOLBOX + rng.uniform(-0.02, 0.02, 3)
        rest = rest0 + rng.uniform(-0.02, 0.02, 3)
        if k == 0:    # rest -> C
            pts = np.stack([rest, raised_point(rest, C, 0.08, 0.5), C])
            fr, stops, sig = [0.0, 0.5, 1.0], None, [0.0, 0.02, 0.0]
        elif k == 1:  # rest -> B (grasp) -> C
            pts = np.stack([rest, B, B, raised_point(B, C, 0.06, 0.5), C])
            fr, stops, sig = [0.0, 0.38, 0.48, 0.74, 1.0], [1, 2], [0.0, 0.0, 0.0, 0.02, 0.0]
        else:         # rest -> C (hand over) -> B
            pts = np.stack([rest, raised_point(rest, C, 0.05, 0.5), C, C,
                            raised_point(C, B, 0.04, 0.5), B])
            fr, stops = [0.0, 0.25, 0.45, 0.58, 0.78, 1.0], [2, 3]
            sig = [0.0, 0.015, 0.0, 0.0, 0.015, 0.0]
        t, y, kn = human_motion(rng, pts, fr, T, rate, sig, stops=stops)
        humans.append(y)
        times.append(t)
        targets.append(C)
        if k == 0:    # home -> plate stand (grasp) -> C
            stand = _TB_PLATE_STAND + rng.uniform(-0.01, 0.01, 3)
            wp = [stand, stand, C]
            kr = jitter_knots(rng, [0.0, 0.40, 0.50, 1.0], T)
        elif k == 1:  # home -> screw tray (grasp) -> C
            tray = _TB_SCREW_TRAY + rng.uniform(-0.01, 0.01, 3)
            wp = [tray, tray, C]
            kr = jitter_knots(rng, [0.0, 0.42, 0.52, 1.0], T)
        else:         # home -> C (receive the tool, with the human) -> holding place
            place = perturb(rng, _TB_HOLD_PLACE, 0.01)
            wp = [C, C, place]
            kr = np.array([0.0, kn[2], kn[3], T])
        way[k].append(np.stack(wp))
        idx[k].append(i)
        knots_r.append(kr)
    robots = [None] * M
    for k, wps in way.items():
        if not wps:
            continue
        ii = idx[k]
        qs = robot_motions(np.stack(wps), [knots_r[i] for i in ii], [times[i] for i in ii],
                            stops=[1, 2])
        for i, q in zip(ii, qs):
            robots[i] = q
    order = rng.permutation(M) if shuffle else None
    return assemble(rng, humans, robots, times, labels, noise, dropout, order=order,
                     targets=np.stack(targets))
