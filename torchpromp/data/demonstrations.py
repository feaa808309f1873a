"""Demonstrations: a validated container of ragged multi-agent trajectories.

A demonstration ``i`` is a trajectory ``(T_i, D)`` of D degrees of freedom (DoFs) sampled
at times ``(T_i,)`` in seconds. The first agent's DoFs (the human's, ``observed``) are the
ones a model is conditioned on; the others (the robot's) are inferred. The phase of a
demo is ``z = (t - t0) / (t_end - t0)`` in [0, 1] (Sect. 3.1 of the paper).

File formats read/write plain arrays (:mod:`.npz`, :mod:`.csv`, :mod:`.lasa`); this module
turns them into :class:`Demonstrations` (:func:`demonstrations_from_csv_dir`; the writers and
the LASA loader are in :mod:`.loaders`).
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Mapping

import numpy as np
import torch

from ..core.exceptions import user_stacklevel
from .csv import number_order, read_csv_dir
from .gaps import MISSING_MODES, fill_gaps, long_gap_message, longest_gap
from .npz import read_npz, write_npz
from .outliers import clock_columns
from .registry import resolve_data_file
from .validation import as_float_tensor as _as_float_tensor
from .validation import resolve_dofs, task_labels

__all__ = ["Demonstrations", "demonstrations_from_csv_dir", "resolve_dofs"]

logger = logging.getLogger(__name__)


def _as_demo_list(trajectories) -> list:
    """A list of per-demo arrays from a ``(M, T, D)`` / ``(T, D)`` array or a sequence."""
    if isinstance(trajectories, (np.ndarray, torch.Tensor)) and np.ndim(trajectories) == 3:
        trajectories = list(trajectories)
    if isinstance(trajectories, (np.ndarray, torch.Tensor)) and np.ndim(trajectories) == 2:
        trajectories = [trajectories]
    trajectories = list(trajectories)
    if trajectories and all(isinstance(y, (list, tuple)) and y and all(
            isinstance(v, (int, float, np.number)) for v in y) for y in trajectories):
        raise ValueError(
            "Demonstrations: trajectories is a list of lists of numbers, which is "
            "ambiguous: np.asarray(trajectories) (T, D) for one demo of D DoFs, or "
            "[np.asarray(y) for y in trajectories] for several one-DoF demos")
    if len(trajectories) == 0:
        raise ValueError("Demonstrations: no demonstrations given")
    return trajectories


class Demonstrations:
    """Ragged demonstrations of a human–robot interaction.

    Args:
        trajectories: M arrays or tensors ``(T_i, D)``; copied to float64 CPU tensors (the
            caller's arrays are never modified).
        times: M arrays ``(T_i,)`` of strictly increasing times in seconds, or None for
            ``t = 0, 0.01, ..., (T_i - 1) * 0.01`` (100 Hz).
        dof_names: D names; default ``dof0 .. dof{D-1}``.
        observed: indices or names of the observed (human) DoFs; default: all DoFs.
        labels: ``(M,)`` ground-truth task labels, integers or task names (strings), or
            None. ``fit`` starts EM from them only with ``fit(demos, labels=True)``;
            otherwise it compares its partition with them (a warning below an adjusted Rand
            index of 0.8) and records each component's label (``component_labels_``).
        label_names: the task names that integer labels index (or that string labels are
            among); default None: the sorted distinct names of string labels.
        sources: optional M strings naming where each demo came from (files), used in errors.
        missing: what to do with NaN samples (an occluded marker): ``"error"`` (the
            default: a ValueError naming the demo, time step and DoF) or
            ``"interpolate"`` (each gap of a DoF filled linearly in time,
            :func:`torchpromp.data.gaps.fill_gaps`; the filled entries are in ``filled``).
            Infinite values are always an error.

    Attributes:
        trajectories: list of M tensors ``(T_i, D)``, float64.
        times: list of M tensors ``(T_i,)``, float64 seconds.
        dof_names: list[str] of length D.
        observed: list[int], the observed DoF indices; ``inferred`` is the complement.
        labels: ``(M,)`` long tensor or None (string labels: indices into ``label_names``).
        label_names: list of the task names, or None (integer labels without names).
        filled: None when no sample was missing, else M boolean tensors ``(T_i, D)``, the
            entries ``missing="interpolate"`` filled.
    """

    def __init__(self, trajectories, times=None, dof_names=None, observed=None, labels=None,
                 sources=None, missing: str = "error", label_names=None):
        if missing not in MISSING_MODES:
            raise ValueError(f"Demonstrations: missing must be one of {list(MISSING_MODES)}, "
                             f"got {missing!r}")
        trajectories = _as_demo_list(trajectories)
        self.sources = list(sources) if sources is not None else None
        if self.sources is not None and len(self.sources) != len(trajectories):
            raise ValueError("Demonstrations: sources must have one entry per demo")
        trajs = self._checked_trajectories(trajectories)
        D = trajs[0].shape[1]
        if isinstance(dof_names, str):
            raise TypeError(f"Demonstrations: dof_names must be a list of D names, got the "
                            f"string {dof_names!r}")
        # names as strings (a header-less pandas frame gives integers): saved files need them
        self.dof_names = ([str(n) for n in dof_names] if dof_names is not None
                          else [f"dof{d}" for d in range(D)])
        if len(self.dof_names) != D:
            raise ValueError(f"Demonstrations: {len(self.dof_names)} dof_names for {D} DoFs")
        if len(set(self.dof_names)) != D:
            raise ValueError(f"Demonstrations: duplicated dof_names {self.dof_names}")
        self._check_finite(trajs, missing)
        tms = self._checked_times(times, trajs)
        self.filled = None
        if missing == "interpolate":
            trajs = self._fill_missing(trajs, tms)
        self.trajectories = trajs
        self.times = tms
        self.observed = (resolve_dofs(observed, self.dof_names, "observed")
                         if observed is not None else list(range(D)))
        if len(self.observed) == 0:
            raise ValueError("Demonstrations: observed must name at least one DoF")
        if labels is None and label_names is not None:
            raise ValueError(f"Demonstrations: label_names {label_names!r} given without "
                             "labels (one per demo, names or indices into label_names)")
        self.labels, self.label_names = (None, None) if labels is None else \
            task_labels(labels, len(trajs), label_names)

    def _checked_trajectories(self, trajectories):
        """The demos as ``(T_i, D)`` float tensors, or a clear error naming the demo."""
        trajs = []
        for i, y in enumerate(trajectories):
            t = _as_float_tensor(y, self.describe(i))
            if t.ndim == 1:
                t = t[:, None]
            if t.ndim != 2:
                raise ValueError(f"{self.describe(i)}: expected shape (T, D), got {tuple(t.shape)}")
            trajs.append(t)
        D = trajs[0].shape[1]
        for i, t in enumerate(trajs):
            if t.shape[1] != D:
                raise ValueError(
                    f"{self.describe(i)} has {t.shape[1]} DoFs but demo 0 has {D}: "
                    "all demonstrations must have the same DoFs")
            if t.shape[0] < 2:
                raise ValueError(f"{self.describe(i)} has {t.shape[0]} sample(s); at least 2 needed")
        return trajs

    def _check_finite(self, trajs, missing):
        """A clear error naming the demo, time step and DoF of a non-finite value (NaN
        is a missing sample with ``missing="interpolate"``)."""
        for i, t in enumerate(trajs):
            bad = ~torch.isfinite(t) if missing == "error" else torch.isinf(t)
            if bad.any():
                step, dof = (int(v) for v in bad.nonzero()[0])
                hint = ("; NaN = a missing sample: Demonstrations(..., missing='interpolate') "
                        "(train.py data=csv_dir: data.missing=interpolate) fills gaps linearly "
                        "in time"
                        if torch.isnan(t[step, dof]) else "")
                raise ValueError(
                    f"{self.describe(i)}: non-finite value {t[step, dof].item()} at time step "
                    f"{step}, DoF {dof} ({self.dof_names[dof]!r}); "
                    f"{int(bad.sum())} non-finite entries in this demo{hint}")

    def _checked_times(self, times, trajs):
        """The demos' ``(T_i,)`` time tensors (100 Hz without ``times``), or a clear error."""
        if times is None:
            tms = [torch.arange(t.shape[0], dtype=torch.float64) * 0.01 for t in trajs]
        else:
            times = list(times)
            if len(times) != len(trajs):
                raise ValueError(f"Demonstrations: {len(times)} time arrays for {len(trajs)} demos")
            tms = []
            for i, (tm, y) in enumerate(zip(times, trajs)):
                tm = _as_float_tensor(tm, self.describe(i) + " times").reshape(-1)
                if tm.shape[0] != y.shape[0]:
                    raise ValueError(f"{self.describe(i)}: {tm.shape[0]} times for {y.shape[0]} samples")
                if not torch.isfinite(tm).all():
                    step = int((~torch.isfinite(tm)).nonzero()[0])
                    raise ValueError(f"{self.describe(i)}: non-finite time at step {step}")
                dt = tm[1:] - tm[:-1]
                if (dt <= 0).any():
                    step = int((dt <= 0).nonzero()[0]) + 1
                    raise ValueError(
                        f"{self.describe(i)}: times must be strictly increasing; "
                        f"time step {step} ({tm[step].item()}) <= step {step - 1} "
                        f"({tm[step - 1].item()})")
                tms.append(tm)
        return tms

    # ------------------------------------------------------------------ helpers
    def _fill_missing(self, trajs: list, tms: list) -> list:
        """``missing="interpolate"``: the trajectories with their NaN filled (sets
        ``filled``; logs how many entries and the longest gap)."""
        out, masks = [], []
        for i, (y, tm) in enumerate(zip(trajs, tms)):
            y, mask = fill_gaps(tm, y, self.describe(i), self.dof_names)
            out.append(y)
            masks.append(mask)
        n_filled = sum(int(m.sum()) for m in masks)
        if n_filled:
            self.filled = masks
            gaps = [(longest_gap(tm, m), i) for i, (tm, m) in enumerate(zip(tms, masks))]
            (span, dof, step), i = max(gaps, key=lambda g: g[0][0])
            total = sum(m.numel() for m in masks)
            logger.info("Demonstrations: filled %d missing entries (values of one DoF at "
                        "one time step; %.2f %% of the entries) in %d of %d demos by linear "
                        "interpolation; longest gap %.3f s (%s, DoF %r, from time step %d)",
                        n_filled, 100.0 * n_filled / total,
                        sum(bool(m.any()) for m in masks), len(masks), span, self.describe(i),
                        self.dof_names[dof], step)
            message = long_gap_message([g for g, _ in gaps],
                                       [float(tm[-1] - tm[0]) for tm in tms], self.describe,
                                       self.dof_names)
            if message:
                warnings.warn(message, UserWarning, stacklevel=user_stacklevel())
        return out

    def describe(self, i: int) -> str:
        """How messages name demo ``i``: ``"demo 3"``, or ``"demo 3 (rec_003.csv)"`` with
        ``sources``.

        Args:
            i: the demo's index.

        Returns:
            str.
        """
        if getattr(self, "sources", None):
            return f"demo {i} ({self.sources[i]})"
        return f"demo {i}"

    def __len__(self) -> int:
        return len(self.trajectories)

    def __repr__(self) -> str:
        lens = [t.shape[0] for t in self.trajectories]
        return (f"Demonstrations(M={len(self)}, D={self.n_dofs}, T={min(lens)}..{max(lens)}, "
                f"observed={[self.dof_names[i] for i in self.observed]})")

    def __getitem__(self, idx) -> Demonstrations:
        """A subset of demos (int, slice, index list or boolean mask) as Demonstrations."""
        idx = np.arange(len(self))[idx]
        idx = np.atleast_1d(idx).tolist()
        sub = Demonstrations(
            [self.trajectories[i] for i in idx], [self.times[i] for i in idx],
            dof_names=self.dof_names, observed=self.observed,
            labels=None if self.labels is None else self.labels[idx],
            sources=None if self.sources is None else [self.sources[i] for i in idx],
            label_names=self.label_names)
        if self.filled is not None and any(bool(self.filled[i].any()) for i in idx):
            sub.filled = [self.filled[i] for i in idx]
        return sub

    @property
    def n_dofs(self) -> int:
        """D, the number of DoFs."""
        return self.trajectories[0].shape[1]

    @property
    def inferred(self) -> list[int]:
        """Indices of the DoFs that are not observed (the robot's)."""
        return [d for d in range(self.n_dofs) if d not in self.observed]

    @property
    def lengths(self) -> list[int]:
        """The M lengths T_i."""
        return [t.shape[0] for t in self.trajectories]

    @property
    def durations(self) -> torch.Tensor:
        """``(M,)`` durations ``t_end - t0`` in seconds."""
        return torch.stack([t[-1] - t[0] for t in self.times])

    def phases(self) -> list[torch.Tensor]:
        """The M phase arrays ``(T_i,)``, ``z = (t - t0) / (t_end - t0)`` in [0, 1]."""
        return [(t - t[0]) / (t[-1] - t[0]) for t in self.times]

    # ------------------------------------------------------------------ files
    def save(self, path) -> None:
        """Write an ``.npz`` file (no pickle), atomically and umask-safe.

        Written by :func:`torchpromp.data.atomic.atomic_write`: a reader sees the old file
        or the complete new one; the file gets the permissions ``open()`` would give it
        (``0o666`` minus the umask); a failed save leaves the old file and no temporary file.

        Args:
            path: the destination (conventionally ``*.npz``; no suffix is added).

        Raises:
            OSError: the file could not be written (``"disk full"`` on ENOSPC).
        """
        write_npz(path, [t.numpy() for t in self.times], [y.numpy() for y in self.trajectories],
                  self.dof_names, self.observed,
                  labels=None if self.labels is None else self.labels.numpy(),
                  sources=self.sources, label_names=self.label_names)

    @classmethod
    def load(cls, path) -> Demonstrations:
        """Read a file written by :meth:`save`, or a bundled data set by name.

        Args:
            path: a file path; or a bundled data set's name (``"toolbox"``, see
                :func:`torchpromp.data.available_datasets`). A path that does not exist but
                whose file name is a bundled file's (``"data/toolbox.npz"``) loads the
                packaged copy, from any working directory.

        Returns:
            :class:`Demonstrations` with M demos ``(T_i, D)``.

        Raises:
            FileNotFoundError: neither a file nor a bundled name (the message lists them).
            ValueError: the file is truncated, corrupted, not a demonstrations file, has an
                edited ``meta`` or inconsistent entries (the message names the file and
                the field).
        """
        file = resolve_data_file(path)
        d = read_npz(file)
        try:
            return cls(d["trajectories"], d["times"], dof_names=d["dof_names"],
                       observed=d["observed"], labels=d["labels"], sources=d["sources"],
                       label_names=d["label_names"])
        except (ValueError, TypeError) as err:
            raise ValueError(f"Demonstrations.load: {str(file)!r} holds invalid "
                             f"demonstrations: {err}") from None

    @classmethod
    def from_csv_dir(cls, path, time_column: str = "time", observed=None, pattern: str = "*.csv",
                     labels=None, missing: str = "error", columns=None,
                     rest: str = "keep") -> Demonstrations:
        """One CSV file per demo; same as :func:`demonstrations_from_csv_dir`.

        Args:
            path: directory.
            time_column: name of the time column.
            observed: observed (human) DoFs, names or indices.
            pattern: glob pattern of the files (see :func:`~torchpromp.data.csv.read_csv_dir`).
            labels: M labels (integers or task names), or a mapping file name -> label.
            missing: ``"error"`` or ``"interpolate"`` (empty / NaN cells filled).
            columns: the DoF columns to load, in this order (default: every non-time
                column); other columns are not read.
            rest: ``"keep"`` or ``"trim"`` (the rest before and after each movement cut off,
                :func:`torchpromp.data.trim_rest`).

        Returns:
            :class:`Demonstrations` with M demos ``(T_i, D)``.
        """
        return demonstrations_from_csv_dir(path, time_column=time_column, observed=observed,
                                           pattern=pattern, labels=labels, missing=missing,
                                           columns=columns, rest=rest)


def demonstrations_from_csv_dir(path, time_column: str = "time", observed=None,
                                pattern: str = "*.csv", labels=None,
                                missing: str = "error", columns=None,
                                rest: str = "keep") -> Demonstrations:
    """Load one demo per CSV file of a directory (files in sorted name order).

    Args:
        path: directory.
        time_column: name of the time column (seconds, strictly increasing).
        observed: observed (human) DoFs: column names, or indices into the DoF columns (the
            non-time columns, in the first file's order). Default: all DoFs.
        pattern: glob pattern of the files.
        labels: M labels in sorted file order (integers or task names), or a mapping file
            name -> label.
        missing: ``"error"`` (an empty or NaN cell is an error naming file, line and
            column) or ``"interpolate"``: such cells of the DoF columns are missing
            samples, filled linearly in time (see :class:`Demonstrations`).
        columns: the DoF columns to load, in this order; other columns (a frame counter,
            a second clock, comments) are not read. Default: every non-time column, and
            then every file must have the same columns (any order).
        rest: ``"keep"`` (default) or ``"trim"``: each demo cut to its movement by
            :func:`torchpromp.data.trim_rest` (its defaults; ``data.rest=trim`` on the
            command line, for the training and the evaluated recordings alike).

    Returns:
        :class:`Demonstrations` with M demos ``(T_i, D)``, ``dof_names`` = the DoF columns,
        ``sources`` = the file names.

    Raises:
        FileNotFoundError: no such directory, or no file matches ``pattern``.
        ValueError: naming the file, line and column of a bad cell (empty, NaN, non-numeric),
            a missing/unexpected column, a non-increasing time, or a non-UTF-8 file.
    """
    if missing not in MISSING_MODES:
        raise ValueError(f"demonstrations_from_csv_dir: missing must be one of "
                         f"{list(MISSING_MODES)}, got {missing!r}")
    if rest not in ("keep", "trim"):
        raise ValueError(f"demonstrations_from_csv_dir: rest must be 'keep' or 'trim', got "
                         f"{rest!r}")
    times, trajs, cols, names = read_csv_dir(path, time_column=time_column, pattern=pattern,
                                             missing=missing, columns=columns)
    swapped = number_order(names) if labels is not None else None
    if swapped and not isinstance(labels, Mapping):
        warnings.warn(f"the files are read in text order ({swapped[0]!r} before "
                      f"{swapped[1]!r}), and labels=[...] follow it: give the numbers "
                      "leading zeros, or the labels as a mapping file name -> label",
                      UserWarning, stacklevel=user_stacklevel())
    if isinstance(labels, Mapping):
        unlabeled = [n for n in names if n not in labels]
        if unlabeled:
            raise ValueError(f"demonstrations_from_csv_dir: no label for file {unlabeled[0]!r}")
        labels = [labels[n] for n in names]
    demos = Demonstrations(trajs, times, dof_names=cols, observed=observed, labels=labels,
                           sources=names, missing=missing)
    clocks = clock_columns(demos) if columns is None else []
    if clocks:
        warnings.warn(f"column(s) {clocks} rise in integer steps (or exactly with the time) "
                      "in every file: a frame counter or a second clock, which the model "
                      "would learn as a DoF. Name the DoF columns with columns=[...] "
                      "(data.columns=[...] on the command line); a DoF that moves at exactly "
                      "constant speed is named too, then ignore this", UserWarning,
                      stacklevel=user_stacklevel())
    if rest == "trim":
        from .rest import trim_rest  # (rest.py builds on this module)
        demos = trim_rest(demos)
    return demos
