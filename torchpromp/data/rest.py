"""Rest before and after the movement of a recording: found and cut off.

A recording usually starts before the human moves and ends after everyone has stopped
(0.2-0.8 s of standing still at each end is common). The phase of a demo runs over the
whole recording (``z = (t - t0) / (t_end - t0)``, Sect. 3.1 of the paper), so rest of
different lengths puts the same movement at different phases in different demos: the
mixture then models a timing difference as spatial spread, and recognition and prediction
from the first part of a new movement suffer (a user probe, 3 tasks x 7-8 demos with
0.2-0.8 s of rest, timing estimated live from the first half of each test recording:
recognition 0.92 -> 1.00 and robot error 0.078 -> 0.060 rad after :func:`trim_rest` on
the training demos; from the whole recording 0.051 -> 0.063 rad, README "Use your own
data"). Live, the start-time prior of phase estimation
handles the rest of a new recording (:mod:`torchpromp.model.phase_estimation`).

:func:`trim_rest` finds the movement in units of each DoF's own sensor noise (so metres,
millimetres and radians need no scaling, and a marker that only jitters adds little): the
noise is estimated from the second differences of the samples (robust: the median absolute
deviation), and the movement is found where the distance from the rest posture (a
``window``-second moving average, RMS over the DoFs) exceeds ``threshold`` of its largest
value, then traced back to where noise alone explains the distance. The distance
integrates the movement, so it stands out of the noise long before a velocity does (with
1.5 mm marker noise and a 2 s reach, a velocity averaged over 0.1 s has a noise floor near
10 % of its peak). On the probe's recordings the cut fell 6-14 % of the movement after its
true start (median 8.5 %), the same for every demo up to its time warp.
"""

from __future__ import annotations

import logging

import numpy as np

from .demonstrations import Demonstrations
from .validation import check_number, resolve_dofs

__all__ = ["movement_start", "noise_levels", "trim_rest"]

logger = logging.getLogger(__name__)

#: a DoF's noise is floored at this fraction of its range (noise-free, simulated DoFs)
NOISE_FLOOR = 1e-3
#: the fewest samples a demo needs for its rest and movement to be told apart
MIN_SAMPLES = 8


def noise_levels(demos: Demonstrations) -> np.ndarray:
    """Each DoF's sensor noise, from the second differences of its samples.

    For white noise of std ``sigma`` on a smooth signal, ``y[i+1] - 2 y[i] + y[i-1]`` has
    std ``sqrt(6) sigma``; the median absolute deviation over all demos' samples (times
    1.4826) estimates it robustly. Floored at :data:`NOISE_FLOOR` of the DoF's range over
    all demos.

    Args:
        demos: M demonstrations ``(T_i, D)``.

    Returns:
        ``(D,)`` noise levels in the DoFs' units (0 for a DoF that never changes).
    """
    second = np.concatenate([np.diff(y.numpy(), 2, axis=0) for y in demos.trajectories
                             if y.shape[0] >= 3])
    sigma = 1.4826 * np.median(np.abs(second), axis=0) / np.sqrt(6.0)
    allv = np.concatenate([y.numpy() for y in demos.trajectories])
    span = allv.max(0) - allv.min(0)
    return np.maximum(sigma, NOISE_FLOOR * span)


def _excursion(y: np.ndarray, scale: np.ndarray, k: int, rest: np.ndarray):
    """The RMS over the DoFs of ``scale > 0`` of the distance of a ``k``-sample moving
    average from ``rest`` (the mean of the first ``k`` samples), in units of each DoF's
    noise, and the distance that rest reaches by noise alone (3 standard deviations).

    Near the ends the average has fewer samples (``n_i`` of them, no padding), so its
    noise floor is wider there: ``3 sqrt(1 / n_i + 1 / k)``, against ``3 sqrt(2 / k)``
    inside (a bound: the windows' overlap with the rest's only narrows it). Padding with
    the end sample instead would weigh that one noisy sample half, and rest would read as
    movement at the first sample of about 2 % of demos.

    Returns:
        ``((T,), (T,))``: the distance and its floor.
    """
    T = y.shape[0]
    lo = np.clip(np.arange(T) - k // 2, 0, T)
    hi = np.clip(np.arange(T) + k - k // 2, 0, T)
    n = hi - lo
    floor = 3.0 * np.sqrt(1.0 / n + 1.0 / k)
    use = scale > 0
    if not use.any():
        return np.zeros(T), floor
    z = (y[:, use] - rest[use]) / scale[use]
    csum = np.vstack([np.zeros((1, z.shape[1])), np.cumsum(z, 0)])
    smooth = (csum[hi] - csum[lo]) / n[:, None]
    return np.sqrt((smooth ** 2).mean(1)), floor


def movement_start(excursion: np.ndarray, threshold: float, floor) -> int:
    """The first sample of the movement: found where the excursion from the rest first
    exceeds ``threshold`` times its largest value (robust to noise), then traced back to
    the last sample within ``floor`` of the rest (the movement's own start).

    Args:
        excursion: ``(T,)`` the distance from the rest posture (:func:`trim_rest`).
        threshold: the fraction of the largest excursion that finds the movement.
        floor: the excursion that rest reaches by noise alone: a number, or ``(T,)`` one
            per sample (wider near the ends, where fewer samples are averaged).

    Returns:
        the index (0 when the recording is moving at its first samples, or never moves).
    """
    floor = np.broadcast_to(np.asarray(floor, dtype=float), excursion.shape)
    peak = float(excursion.max())
    if excursion[0] > floor[0] or not threshold * peak > float(floor.min()):
        return 0                             # moving from the first sample on, or never
    found = int(np.argmax(excursion > np.maximum(threshold * peak, floor)))
    still = np.flatnonzero(excursion[:found] <= floor[:found])
    return int(still[-1]) + 1 if len(still) else 0


def trim_rest(demos: Demonstrations, dofs=None, threshold: float = 0.05,
              window: float = 0.1, margin: float = 0.0) -> Demonstrations:
    """The demonstrations without the rest before and after their movement.

    The start is where the ``dofs`` (default: the observed DoFs, the human, whose start a
    live estimate looks for) leave their rest posture (the mean of the first ``window``
    seconds); the end is where every DoF (the robot may still move after the human stops)
    has reached its final posture (the mean of the last ``window`` seconds). Distances are
    in units of each DoF's noise (:func:`noise_levels`) and of a ``window``-second moving
    average: the movement is found where the distance exceeds ``threshold`` times its
    largest value, then traced back to the last sample that noise alone explains (3
    standard deviations of the averaged distance). Time stamps are kept (phases start at
    each demo's new first sample).

    Args:
        demos: M demonstrations ``(T_i, D)`` (NaN filled: ``missing="interpolate"``).
        dofs: the DoFs whose movement starts a demo (names or indices); default None: the
            observed ones.
        threshold: the fraction of a demo's largest distance from its rest that finds
            the movement (robust to noise; the cut is then traced back from there).
        window: seconds of the rest postures and of the moving average; at most a
            quarter of each demo's samples are averaged (a longer window would take part
            of the movement for rest).
        margin: seconds of rest kept before the start and after the end.

    Returns:
        :class:`Demonstrations` with M demos ``(T'_i, D)``, the same DoFs, labels, names
        and sources. One INFO log line gives the range of the rest cut off.

    Raises:
        TypeError: ``demos`` is not :class:`Demonstrations`.
        ValueError: ``threshold`` outside (0, 1), a non-positive ``window``, a negative
            ``margin`` or empty ``dofs``; a demo with fewer than :data:`MIN_SAMPLES`
            samples, or with fewer than 3 after the cut.
    """
    if not isinstance(demos, Demonstrations):
        raise TypeError(f"trim_rest: demos must be torchpromp.Demonstrations, got "
                        f"{type(demos).__name__}")
    threshold = check_number("threshold", threshold, 0.0, 1.0, lower_open=True,
                             upper_open=True)
    window = check_number("window", window, 0.0, lower_open=True)
    margin = check_number("margin", margin, 0.0)
    start_dofs = list(demos.observed) if dofs is None else resolve_dofs(dofs, demos.dof_names,
                                                                         "dofs")
    if not start_dofs:
        raise ValueError("trim_rest: dofs is empty: name the DoFs whose movement starts a "
                         "demo (default: the observed ones)")
    for i, t in enumerate(demos.times):
        if t.shape[0] < MIN_SAMPLES:
            raise ValueError(f"trim_rest: {demos.describe(i)} has {t.shape[0]} samples: too "
                             f"few to tell rest from movement (need {MIN_SAMPLES})")
    noise = noise_levels(demos)
    only = np.zeros_like(noise)
    only[start_dofs] = noise[start_dofs]
    if not only.any():
        logger.warning("trim_rest: the DoFs %s never change in any demo: the rest before "
                       "the movement is kept", [demos.dof_names[d] for d in start_dofs])
    keep, cut = [], []
    for i, (tt, yy) in enumerate(zip(demos.times, demos.trajectories)):
        t, y = tt.numpy(), yy.numpy()
        k = int(np.clip(round(window / float(np.median(np.diff(t)))), 1, len(t) // 4))
        dist, floor = _excursion(y, only, k, y[:k].mean(0))
        a = movement_start(dist, threshold, floor)
        back = y[::-1]
        dist, floor = _excursion(back, noise, k, back[:k].mean(0))
        b = len(t) - 1 - movement_start(dist, threshold, floor)
        lo = int(np.searchsorted(t, t[a] - margin, side="left"))
        hi = int(np.searchsorted(t, t[max(a, b)] + margin, side="right")) - 1
        if hi - lo + 1 < 3:
            raise ValueError(f"trim_rest: {demos.describe(i)} keeps {hi - lo + 1} samples "
                             f"after the cut (need 3): it barely moves")
        keep.append((lo, hi))
        cut.append((t[lo] - t[0], t[-1] - t[hi]))
    out = Demonstrations([y[lo:hi + 1] for y, (lo, hi) in zip(demos.trajectories, keep)],
                         [t[lo:hi + 1] for t, (lo, hi) in zip(demos.times, keep)],
                         dof_names=demos.dof_names, observed=demos.observed,
                         labels=demos.labels, sources=demos.sources,
                         label_names=demos.label_names)
    if demos.filled is not None:
        out.filled = [f[lo:hi + 1] for f, (lo, hi) in zip(demos.filled, keep)]
    c = np.array(cut)
    logger.info("trim_rest: cut %.3g-%.3g s before the movement (median %.3g) and %.3g-%.3g s "
                "after it (median %.3g) from %d demos", c[:, 0].min(), c[:, 0].max(),
                np.median(c[:, 0]), c[:, 1].min(), c[:, 1].max(), np.median(c[:, 1]), len(c))
    return out
