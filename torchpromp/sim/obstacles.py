"""Obstacle scenarios of Maeda et al. (2017): reaching around a pole (Sect. 4.5, Fig. 14)
and drawing a letter "a" past an obstacle (Sect. 5.2, Fig. 18). Frames and units: see
:mod:`.scenarios`.
"""

from __future__ import annotations

import numpy as np

from ..data.demonstrations import Demonstrations
from .assembly import HUMAN_REST, TABLE_Z, assemble, human_motion, raised_point, robot_motions
from .checks import check_count, check_nonnegative, check_recording, check_rng_seed
from .human import as_generator, jitter_knots, perturb, sample_duration

__all__ = ["letter_a", "letter_a_obstacle", "pole", "pole_geometry"]


# ============================================================================ pole
_POLE = {"center": (0.55, 0.0), "radius": 0.03, "height": (TABLE_Z, 0.90)}


def pole_geometry() -> dict:
    """The pole of Sect. 4.5 (Fig. 14): a vertical cylinder between robot and human.

    Returns:
        ``dict(center=(x, y), radius=r, height=(z_low, z_high))`` in metres, base frame:
        centre (0.55, 0.00), radius 3 cm, from the table top (0.20) to 0.90 m.
    """
    return {k: tuple(v) if isinstance(v, tuple) else v for k, v in _POLE.items()}


def pole(seed=0, n_side_only: int = 11, n_both: int = 3, duration: float = 2.5,
         rate: float = 50.0, noise: float = 0.002, dropout: float = 0.0,
         shuffle: bool = True) -> Demonstrations:
    """Reaching around a pole: a multi-modal human–robot correlation (Sect. 4.5, Fig. 14-15).

    The human points with a wand (DoFs = wand tip) at a position behind the pole (seen from
    the robot: x 0.70-0.80, z 0.28-0.40 m); the robot reaches the same position with its
    flange by moving either to its left (+y, label 0) or to its right (-y, label 1) of the
    pole (:func:`pole_geometry`), through two way-points wide of the pole (|y| >= 20 cm).
    Positions far to one side (|y| 9-18 cm) are demonstrated only on that side
    (``n_side_only`` each); central positions (|y| < 5 cm) are demonstrated both ways
    (``n_both`` positions x 2, each with its own human motion): there the same human motion
    maps to two very different robot motions, and across the pole the human-robot relation
    switches, a correlation no single Gaussian captures. Default 11 + 11 + 2 x 3 = 28 demos,
    14 per label.

    Args:
        seed: int or ``numpy.random.Generator``; also shuffles the demo order.
        n_side_only: target positions demonstrated on one side only, per side (>= 0).
        n_both: central target positions demonstrated both ways (>= 0; two demos each).
        duration: nominal demo duration [s] (each demo +-15 %).
        rate: sampling rate [Hz].
        noise: motion-capture noise std [m].
        dropout: per-sample marker dropout probability, in [0, 1).
        shuffle: shuffle the demos (labels follow).

    Returns:
        Demonstrations, ``M = 28``, ``D = 10`` (``human_x/y/z`` observed, ``robot_q1..7``),
        ``labels`` 0 = left, 1 = right; ``targets`` ``(M, 3)``.
    """
    check_rng_seed("pole", seed)
    n_side_only = check_count("pole", "n_side_only", n_side_only, 0)
    n_both = check_count("pole", "n_both", n_both, 0)
    if n_side_only + n_both == 0:
        raise ValueError("pole: n_side_only and n_both are both 0: no demos to generate")
    check_recording("pole", duration, rate, noise, dropout)
    rng = as_generator(seed)

    def draw(n, ylo, yhi):
        return np.stack([rng.uniform(0.70, 0.80, n), rng.uniform(ylo, yhi, n),
                         rng.uniform(0.28, 0.40, n)], axis=1)

    left = draw(n_side_only, 0.09, 0.18)
    right = draw(n_side_only, -0.18, -0.09)
    both = draw(n_both, -0.05, 0.05)
    targets = np.concatenate([left, both, right, both])
    labels = np.concatenate([np.zeros(n_side_only + n_both, int),
                             np.ones(n_side_only + n_both, int)])
    humans, times, knots_r, way = [], [], [], []
    for target, lab in zip(targets, labels):
        T = sample_duration(rng, duration)
        rest = np.asarray(HUMAN_REST)
        pts = np.stack([rest, raised_point(rest, target, 0.08, 0.5), target])
        t, y, _ = human_motion(rng, pts, [0.0, 0.5, 1.0], T, rate, [0.02, 0.02, 0.0])
        humans.append(y)
        times.append(t)
        s = 1.0 if lab == 0 else -1.0
        front = perturb(rng, np.array([0.42, 0.26 * s, 0.42]), 0.01)
        side = perturb(rng, np.array([0.60, 0.20 * s, 0.37]), 0.01)
        side[1] = s * max(abs(side[1]), abs(target[1]) + 0.04)
        way.append(np.stack([front, side, target]))
        knots_r.append(jitter_knots(rng, [0.0, 0.35, 0.7, 1.0], T))
    robots = robot_motions(np.stack(way), knots_r, times)
    order = rng.permutation(len(labels)) if shuffle else None
    return assemble(rng, humans, robots, times, labels, noise, dropout, order=order,
                     targets=targets)


# ============================================================================ letter a
# Via points of a single-stroke handwritten "a" [cm]: counter-clockwise around the bowl
# from its top right, back up to the top of the stem (a cusp: the hand stops), down the
# stem and out in a small hook.
_LETTER_A = np.array([
    [1.80, 1.70], [1.00, 2.00], [0.25, 1.35], [0.30, 0.35], [1.00, 0.00],
    [1.70, 0.50], [1.95, 1.95], [1.95, 0.35], [2.35, 0.00]])
_LETTER_A_STOP = 6
_LETTER_A_OBSTACLE_POINT = 3


def _letter_a_fractions(points) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()


def letter_a_obstacle() -> dict:
    """An obstacle for Sect. 5.2 (Fig. 18b-e): a disc on the lower left of the letter's bowl.

    Returns:
        ``dict(center=(x, y), radius=r)`` in the letter's units (cm); the centre lies on the
        nominal (mean) letter, so the obstacle intersects the mean trajectory.
    """
    c = _LETTER_A[_LETTER_A_OBSTACLE_POINT]
    return {"center": (float(c[0]), float(c[1])), "radius": 0.25}


def letter_a(seed=0, n_demos: int = 12, duration: float = 2.0, rate: float = 50.0,
             noise: float = 0.005, variability: float = 0.08,
             dropout: float = 0.0) -> Demonstrations:
    """Drawings of the letter "a" with a mouse (Sect. 5.2, Fig. 18a).

    One stroke, ~2.4 cm wide and 2 cm high, drawn as a minimum-jerk movement through the
    letter's via points (perturbed by ``variability`` cm each, timing +-10 %, duration
    +-15 %), plus pointer noise ``noise`` [cm]. As in the paper the horizontal coordinate
    ``x`` plays the observed agent and the vertical ``y`` the inferred robot.

    Args:
        seed: int or ``numpy.random.Generator``.
        n_demos: number of drawings (>= 1).
        duration: nominal drawing duration [s] (each demo +-15 %).
        rate: sampling rate [Hz].
        noise: pointer noise std [cm].
        variability: std [cm] of the perturbation of each via point (>= 0).
        dropout: per-sample dropout probability, in [0, 1).

    Returns:
        Demonstrations, ``M = n_demos``, ``T ~ 86..116`` (50 Hz), ``D = 2``: ``x``
        (observed), ``y``; all ``labels`` 0. See :func:`letter_a_obstacle`.
    """
    check_rng_seed("letter_a", seed)
    n_demos = check_count("letter_a", "n_demos", n_demos)
    check_nonnegative("letter_a", "variability", variability)
    check_recording("letter_a", duration, rate, noise, dropout)
    rng = as_generator(seed)
    fr = _letter_a_fractions(_LETTER_A)
    sig = np.full(len(_LETTER_A), variability)
    humans, times = [], []
    for _ in range(n_demos):
        T = sample_duration(rng, duration)
        t, y, _ = human_motion(rng, _LETTER_A, fr, T, rate, sig, stops=[_LETTER_A_STOP])
        humans.append(y)
        times.append(t)
    return assemble(rng, humans, None, times, np.zeros(n_demos, int), noise, dropout,
                     dof_names=["x", "y"], observed=["x"])


# ============================================================================ time scale
