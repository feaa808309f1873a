"""Two recording streams of the same demos merged onto one time base.

A lab often records the human by motion capture (100-240 Hz) and the robot by its own
controller (250-1000 Hz), in separate files, at other rates, sometimes on other clocks.
An Interaction ProMP needs one sample of every DoF per time step. :func:`merge_streams`
interpolates (linearly, per DoF) each demo of the second stream at the time stamps of the
same demo of the first, over the time both streams cover; :func:`streams_from_csv_dir`
reads both from one folder by two file patterns and merges them (``data=csv_streams`` on
the command line).

The first stream sets the time stamps: give the one you observe (the human), so that a
live observation is read at the rate it arrives. Interpolating a faster stream at a slower
one's stamps keeps every signal slower than the slower rate's half, which smooth
movements are.
"""

from __future__ import annotations

import logging
import os
import warnings
from collections.abc import Mapping, Sequence

import numpy as np
import torch

from .csv import csv_files
from .demonstrations import Demonstrations, demonstrations_from_csv_dir, resolve_dofs
from .rest import trim_rest

__all__ = ["CLOCKS", "CUT_WARN", "MIN_OVERLAP", "merge_streams", "streams_from_csv_dir"]

logger = logging.getLogger(__name__)

#: how the two streams' clocks relate: one clock for both, or each starting at the same
#: moment (the second shifted so that its first sample is at the first stream's)
CLOCKS = ("shared", "start")
#: the least share of a demo of the first stream that the second must cover
MIN_OVERLAP = 0.5
#: a merge that leaves out more than this share of a demo of the first stream warns
CUT_WARN = 0.1


def _offsets(clock, M: int | None) -> np.ndarray | None:
    """``(M,)`` seconds added to the second stream's times, or None for ``"start"``
    (``M=None``: only checked)."""
    what = "one finite number or one per demo" if M is None else \
        f"one finite number or {M} (one per demo)"
    if isinstance(clock, str):
        if clock not in CLOCKS:
            raise ValueError(f"merge_streams: clock must be one of {list(CLOCKS)}, a number of "
                             f"seconds or one per demo, got {clock!r}")
        return None if clock == "start" or M is None else np.zeros(M)
    if isinstance(clock, (bool, np.bool_, Mapping)):
        raise TypeError(f"merge_streams: clock must be 'shared', 'start' or seconds, got {clock!r}")
    try:
        off = np.asarray(clock, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"merge_streams: clock must be 'shared', 'start' or seconds ({what}), "
                         f"got {clock!r}") from None
    if off.size == 1 and M is not None:
        off = np.full(M, float(off[0]))
    if (M is not None and off.size != M) or not np.isfinite(off).all() or off.size == 0:
        raise ValueError(f"merge_streams: clock offsets must be {what}, got {clock!r}")
    return off


def _gaps(t2: np.ndarray, t1: np.ndarray) -> tuple[float, float] | None:
    """The longest gap of the second stream's samples that the first stream's samples fall
    in, where it is over 5 of the second's median steps and 2 of the first's (a dropout
    that interpolation would bridge by a straight line): ``(start, length)`` or None."""
    step = np.diff(t2)
    if step.size == 0:
        return None
    wide = np.flatnonzero(step > max(5 * float(np.median(step)),
                                     2 * float(np.median(np.diff(t1)))))
    inside = [j for j in wide if ((t1 > t2[j]) & (t1 < t2[j + 1])).any()]
    if not inside:
        return None
    j = max(inside, key=lambda j: step[j])
    return float(t2[j]), float(step[j])


def _key(names: Sequence[str]) -> list[str]:
    """Each name without the prefix and suffix that all names share (``trial_03_mocap.csv``
    -> ``3``): what pairs two streams' files of one trial (two or more names)."""
    pre = os.path.commonprefix(list(names))
    suf = os.path.commonprefix([n[::-1] for n in names])[::-1]
    return [n[len(pre):len(n) - len(suf)] if len(pre) + len(suf) < len(n) else n
            for n in names]


def merge_streams(first: Demonstrations, second: Demonstrations, clock="shared",
                  observed=None, check_names: bool = True) -> Demonstrations:
    """Each demo of ``second`` interpolated at the time stamps of the same demo of
    ``first``, its DoFs appended; the samples of ``first`` that ``second`` does not cover
    are left out.

    Args:
        first: M demonstrations ``(T_i, D1)`` (the observed stream: its time stamps, labels
            and observed DoFs are kept).
        second: M demonstrations ``(S_i, D2)`` of the same trials, in the same order (its
            labels and observed DoFs are not used).
        clock: ``"shared"`` (default: both streams' times are on one clock), ``"start"``
            (each demo's streams started together: the second's first sample is moved to
            the first's), or seconds added to the second stream's times (one number, or M:
            a known offset between the clocks).
        observed: the observed DoFs of the result (names or indices into its D1 + D2
            DoFs); default None: ``first``'s.
        check_names: with ``sources`` on both and two or more demos, check that the i-th
            files are one trial (their names without the parts all names of a stream
            share are equal: ``trial_03_mocap.csv`` and ``trial_03_robot.csv``); default
            True.

    Returns:
        :class:`Demonstrations` with M demos ``(T'_i, D1 + D2)`` at ``first``'s time stamps
        within the second stream's span, DoF names ``first``'s then ``second``'s, sources
        ``"a.csv + b.csv"``, ``filled`` the first stream's masks and the second's carried to
        those stamps (where either has them). One INFO log line gives the range of the
        samples left out; a ``UserWarning`` names a demo that loses more than
        :data:`CUT_WARN` of its duration, or whose second stream has a dropout (no sample
        for over 5 of its steps: bridged by a straight line).

    Raises:
        TypeError: an argument is not :class:`Demonstrations`.
        ValueError: other numbers of demos, a DoF name in both, a bad ``clock``, a pair of
            files that are not one trial, or a demo whose streams overlap on less than
            :data:`MIN_OVERLAP` of its first stream's duration (naming the demo and both
            time spans: the clocks likely differ).
    """
    if not isinstance(first, Demonstrations) or not isinstance(second, Demonstrations):
        raise TypeError(f"merge_streams: first and second must be torchpromp.Demonstrations, "
                        f"got {type(first).__name__} and {type(second).__name__}")
    M = len(first)
    if len(second) != M:
        raise ValueError(f"merge_streams: the first stream has {M} demos, the second "
                         f"{len(second)}: one of each per trial, in the same order")
    both = sorted(set(first.dof_names) & set(second.dof_names))
    if both:
        raise ValueError(f"merge_streams: DoF name(s) {both} in both streams; rename one "
                         "stream's (e.g. its CSV columns)")
    offsets = _offsets(clock, M)
    if check_names and first.sources and second.sources and M > 1:     # (one pair: no order)
        a, b = _key(first.sources), _key(second.sources)
        for i, (x, y) in enumerate(zip(a, b)):
            if x != y:
                raise ValueError(f"merge_streams: demo {i} pairs {first.sources[i]!r} with "
                                 f"{second.sources[i]!r}, which do not look like one trial "
                                 f"({x!r} vs {y!r}); give the streams in the same trial "
                                 "order, or check_names=False if their names differ anyway")
    names = [*first.dof_names, *second.dof_names]
    trajs, times, cut, filled = [], [], [], []
    for i in range(M):
        t1, y1 = first.times[i].numpy(), first.trajectories[i].numpy()
        t2, y2 = second.times[i].numpy(), second.trajectories[i].numpy()
        t2 = t2 + (t1[0] - t2[0] if offsets is None else offsets[i])
        keep = (t1 >= t2[0]) & (t1 <= t2[-1])
        span = max(float(t1[-1] - t1[0]), 1e-300)
        covered = float(t1[keep][-1] - t1[keep][0]) if keep.sum() >= 2 else 0.0
        if covered < MIN_OVERLAP * span:
            raise ValueError(f"merge_streams: {first.describe(i)} spans {t1[0]:.6g}..{t1[-1]:.6g}"
                             f" s and its second stream {t2[0]:.6g}..{t2[-1]:.6g} s: they "
                             f"overlap on {covered / span:.1%} of it (need "
                             f"{MIN_OVERLAP:.0%}); are they on one clock? clock='start' "
                             "moves the second's start to the first's, or give the offset "
                             "in seconds")
        t = t1[keep]
        gap = _gaps(t2, t)
        if gap is not None:
            warnings.warn(f"merge_streams: the second stream of {first.describe(i)} has no "
                          f"sample for {gap[1]:.3g} s from {gap[0]:.6g} s (its median step is "
                          f"{float(np.median(np.diff(t2))):.3g} s): the merged values there "
                          "are a straight line between the samples around the gap",
                          UserWarning, stacklevel=2)
        other = np.stack([np.interp(t, t2, y2[:, d]) for d in range(y2.shape[1])], 1)
        trajs.append(np.hstack([y1[keep], other]))
        times.append(t)
        cut.append((float(t[0] - t1[0]) / span, float(t1[-1] - t[-1]) / span))
        if first.filled is not None or second.filled is not None:      # the masks, if any
            f1 = np.zeros((len(t), y1.shape[1]), dtype=bool) if first.filled is None else \
                first.filled[i].numpy()[keep]
            f2 = np.zeros((len(t), y2.shape[1]), dtype=bool) if second.filled is None else \
                np.stack([np.interp(t, t2, second.filled[i].numpy()[:, d].astype(float)) > 0
                          for d in range(y2.shape[1])], 1)
            filled.append(torch.from_numpy(np.hstack([f1, f2])))
    obs = list(first.observed) if observed is None else resolve_dofs(observed, names,
                                                                       "observed")
    sources = None if first.sources is None else [
        f"{a} + {b}" for a, b in zip(first.sources, second.sources or ["?"] * M)]
    out = Demonstrations(trajs, times, dof_names=names, observed=obs, labels=first.labels,
                         sources=sources, label_names=first.label_names)
    if filled:
        out.filled = filled
    c = np.array(cut)
    worst = int(np.argmax(c.sum(1)))
    if c[worst].sum() > CUT_WARN:
        warnings.warn(f"merge_streams: the second stream covers only {1 - c[worst].sum():.0%} "
                      f"of {first.describe(worst)} (the rest is left out; its phases then "
                      "start and end elsewhere in the movement than other demos'): check "
                      "the clocks (clock=) or trim the first stream to the trial",
                      UserWarning, stacklevel=2)
    logger.info("merge_streams: %d demos, %d + %d DoFs; left out %.3g-%.3g %% of each demo "
                "before and %.3g-%.3g %% after the second stream's span", M, first.n_dofs,
                second.n_dofs, 100 * c[:, 0].min(), 100 * c[:, 0].max(), 100 * c[:, 1].min(),
                100 * c[:, 1].max())
    return out


def streams_from_csv_dir(path, pattern: str, second_pattern: str, time_column: str = "time",
                         second_time_column: str | None = None, observed=None,
                         clock="shared", labels=None, missing: str = "error",
                         rest: str = "keep", columns=None, second_columns=None,
                         check_names: bool = True) -> Demonstrations:
    """Two kinds of CSV files of one folder, one of each per trial (``*_mocap.csv`` and
    ``*_robot.csv``), read and merged: :func:`merge_streams` of two
    :func:`~torchpromp.data.demonstrations_from_csv_dir`.

    Args:
        path: the folder.
        pattern: the first (observed) stream's files, e.g. ``"*_mocap.csv"``.
        second_pattern: the second stream's files, e.g. ``"*_robot.csv"``.
        time_column: the first stream's time column.
        second_time_column: the second's; default None: ``time_column``.
        observed: the observed DoFs (the first stream's columns or indices); default None:
            every column of the first stream.
        clock: as :func:`merge_streams`.
        labels: M labels in sorted order of the first stream's files (integers or task
            names), or a mapping of its file names to labels.
        missing: as :func:`~torchpromp.data.demonstrations_from_csv_dir`, for both.
        rest: ``"keep"`` or ``"trim"`` (:func:`~torchpromp.data.trim_rest` after merging).
        columns: the first stream's DoF columns to read (others, e.g. a frame counter, are
            not); default None: all but the time column.
        second_columns: the same for the second stream.
        check_names: as :func:`merge_streams`.

    Returns:
        :class:`Demonstrations`, as :func:`merge_streams`.

    Raises:
        ValueError: as :func:`~torchpromp.data.demonstrations_from_csv_dir` (an error of
            the second stream's files names ``second_time_column`` / ``second_columns``)
            and :func:`merge_streams`; both patterns matching one file.
    """
    if rest not in ("keep", "trim"):
        raise ValueError(f"streams_from_csv_dir: rest must be 'keep' or 'trim', got {rest!r}")
    if not isinstance(clock, str) and np.ndim(clock) > 0 and not isinstance(clock, Mapping):
        clock = list(clock)                           # (a config's ListConfig too)
    _offsets(clock, None if not isinstance(clock, list) else len(clock))  # before any file
    a, b = csv_files(path, pattern), csv_files(path, second_pattern)
    both = sorted({f.name for f in a} & {f.name for f in b})
    if both:
        raise ValueError(f"streams_from_csv_dir: pattern {pattern!r} and second_pattern "
                         f"{second_pattern!r} both match {both[0]!r}: give each stream's "
                         "files a pattern of their own")
    first = demonstrations_from_csv_dir(path, time_column=time_column, observed=observed,
                                        pattern=pattern, missing=missing, columns=columns,
                                        labels=dict(labels) if isinstance(labels, Mapping)
                                        else labels)
    def second_options(text: str) -> str:              # the loader's hints name the first's
        return text.replace("data.time_column", "data.second_time_column").replace(
            "give time_column", "give second_time_column").replace(
            "data.columns", "data.second_columns").replace("columns=[", "second_columns=[")

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            second = demonstrations_from_csv_dir(path, time_column=second_time_column or
                                                 time_column, pattern=second_pattern,
                                                 missing=missing, columns=second_columns)
    except ValueError as err:
        raise ValueError(f"{second_options(str(err))} (the second stream, "
                         f"{second_pattern!r})") from None
    for w in caught:
        warnings.warn(second_options(str(w.message)), w.category, stacklevel=2)
    demos = merge_streams(first, second, clock=clock, check_names=check_names)
    return trim_rest(demos) if rest == "trim" else demos
