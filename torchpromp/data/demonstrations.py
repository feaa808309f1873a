"""Demonstrations: a validated container of ragged multi-agent trajectories.

A demonstration ``i`` is a trajectory ``(T_i, D)`` of D degrees of freedom (DoFs) sampled
at times ``(T_i,)`` in seconds. The first agent's DoFs (the human's, ``observed``) are the
ones a model is conditioned on; the others (the robot's) are inferred. The phase of a
demo is ``z = (t - t0) / (t_end - t0)`` in [0, 1] (Sect. 3.1 of the paper).
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

_FORMAT = "torchpromp.Demonstrations"
_VERSION = 1


def _default_mode() -> int:
    """The permissions ``open()`` would give a new file (0666 minus the umask); mkstemp's
    temporary files are 0600."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _as_float_tensor(x, what: str) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        t = x.detach().to(dtype=torch.float64, device="cpu").clone()
    else:
        try:
            t = torch.tensor(np.asarray(x, dtype=np.float64))
        except (TypeError, ValueError) as err:
            raise TypeError(f"{what}: cannot convert to a float array ({err})") from None
    return t


def resolve_dofs(dofs, dof_names: Sequence[str], what: str = "dofs") -> list[int]:
    """Turn DoF names or indices into a list of indices.

    Args:
        dofs: an int, a str, or a sequence of ints / names.
        dof_names: the D names of the model's or data set's DoFs.

    Returns:
        list of indices in ``range(D)``; raises ``ValueError`` naming the unknown entry.
    """
    if isinstance(dofs, (int, str, np.integer)):
        dofs = [dofs]
    if isinstance(dofs, torch.Tensor):
        dofs = dofs.tolist()
    out = []
    D = len(dof_names)
    for d in dofs:
        if isinstance(d, str):
            if d not in dof_names:
                raise ValueError(f"{what}: unknown DoF name {d!r}; known DoFs: {list(dof_names)}")
            out.append(list(dof_names).index(d))
        else:
            i = int(d)
            if not -D <= i < D:
                raise ValueError(f"{what}: DoF index {i} out of range for {D} DoFs")
            out.append(i % D)
    if len(set(out)) != len(out):
        raise ValueError(f"{what}: repeated DoF in {list(dofs)}")
    return out


class Demonstrations:
    """Ragged demonstrations of a human–robot interaction.

    Args:
        trajectories: M arrays or tensors ``(T_i, D)``; copied to float64 CPU tensors (the
            caller's arrays are never modified).
        times: M arrays ``(T_i,)`` of strictly increasing times in seconds, or None for
            ``t = 0, 0.01, ..., (T_i - 1) * 0.01`` (100 Hz).
        dof_names: D names; default ``dof0 .. dof{D-1}``.
        observed: indices or names of the observed (human) DoFs; default: all DoFs.
        labels: ``(M,)`` integer ground-truth task labels, or None. Never used by ``fit``.
        sources: optional M strings naming where each demo came from (files), used in errors.

    Attributes:
        trajectories: list of M tensors ``(T_i, D)``, float64.
        times: list of M tensors ``(T_i,)``, float64 seconds.
        dof_names: list[str] of length D.
        observed: list[int], the observed DoF indices; ``inferred`` is the complement.
        labels: ``(M,)`` long tensor or None.
    """

    def __init__(self, trajectories, times=None, dof_names=None, observed=None, labels=None,
                 sources=None):
        if isinstance(trajectories, (np.ndarray, torch.Tensor)) and np.ndim(trajectories) == 3:
            trajectories = list(trajectories)
        if isinstance(trajectories, (np.ndarray, torch.Tensor)) and np.ndim(trajectories) == 2:
            trajectories = [trajectories]
        trajectories = list(trajectories)
        if len(trajectories) == 0:
            raise ValueError("Demonstrations: no demonstrations given")
        self.sources = list(sources) if sources is not None else None
        if self.sources is not None and len(self.sources) != len(trajectories):
            raise ValueError("Demonstrations: sources must have one entry per demo")
        trajs = []
        for i, y in enumerate(trajectories):
            t = _as_float_tensor(y, self._where(i))
            if t.ndim == 1:
                t = t[:, None]
            if t.ndim != 2:
                raise ValueError(f"{self._where(i)}: expected shape (T, D), got {tuple(t.shape)}")
            trajs.append(t)
        D = trajs[0].shape[1]
        for i, t in enumerate(trajs):
            if t.shape[1] != D:
                raise ValueError(
                    f"{self._where(i)} has {t.shape[1]} DoFs but demo 0 has {D}: "
                    "all demonstrations must have the same DoFs")
            if t.shape[0] < 2:
                raise ValueError(f"{self._where(i)} has {t.shape[0]} sample(s); at least 2 needed")
        self.dof_names = list(dof_names) if dof_names is not None else [f"dof{d}" for d in range(D)]
        if len(self.dof_names) != D:
            raise ValueError(f"Demonstrations: {len(self.dof_names)} dof_names for {D} DoFs")
        if len(set(self.dof_names)) != D:
            raise ValueError(f"Demonstrations: duplicated dof_names {self.dof_names}")
        for i, t in enumerate(trajs):
            bad = ~torch.isfinite(t)
            if bad.any():
                step, dof = (int(v) for v in bad.nonzero()[0])
                raise ValueError(
                    f"{self._where(i)}: non-finite value {t[step, dof].item()} at time step "
                    f"{step}, DoF {dof} ({self.dof_names[dof]!r}); "
                    f"{int(bad.sum())} non-finite entries in this demo")
        if times is None:
            tms = [torch.arange(t.shape[0], dtype=torch.float64) * 0.01 for t in trajs]
        else:
            times = list(times)
            if len(times) != len(trajs):
                raise ValueError(f"Demonstrations: {len(times)} time arrays for {len(trajs)} demos")
            tms = []
            for i, (tm, y) in enumerate(zip(times, trajs)):
                tm = _as_float_tensor(tm, self._where(i) + " times").reshape(-1)
                if tm.shape[0] != y.shape[0]:
                    raise ValueError(f"{self._where(i)}: {tm.shape[0]} times for {y.shape[0]} samples")
                if not torch.isfinite(tm).all():
                    step = int((~torch.isfinite(tm)).nonzero()[0])
                    raise ValueError(f"{self._where(i)}: non-finite time at step {step}")
                dt = tm[1:] - tm[:-1]
                if (dt <= 0).any():
                    step = int((dt <= 0).nonzero()[0]) + 1
                    raise ValueError(
                        f"{self._where(i)}: times must be strictly increasing; "
                        f"time step {step} ({tm[step].item()}) <= step {step - 1} "
                        f"({tm[step - 1].item()})")
                tms.append(tm)
        self.trajectories = trajs
        self.times = tms
        self.observed = (resolve_dofs(observed, self.dof_names, "observed")
                         if observed is not None else list(range(D)))
        if len(self.observed) == 0:
            raise ValueError("Demonstrations: observed must name at least one DoF")
        if labels is None:
            self.labels = None
        else:
            lab = torch.as_tensor(np.asarray(labels)).to(torch.long).reshape(-1)
            if lab.shape[0] != len(trajs):
                raise ValueError(f"Demonstrations: {lab.shape[0]} labels for {len(trajs)} demos")
            self.labels = lab

    # ------------------------------------------------------------------ helpers
    def _where(self, i: int) -> str:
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
        return Demonstrations(
            [self.trajectories[i] for i in idx], [self.times[i] for i in idx],
            dof_names=self.dof_names, observed=self.observed,
            labels=None if self.labels is None else self.labels[idx],
            sources=None if self.sources is None else [self.sources[i] for i in idx])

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
        """Write an ``.npz`` file (no pickle); written to a temporary file, then renamed."""
        path = Path(path)
        arrays = {}
        for i, (y, t) in enumerate(zip(self.trajectories, self.times)):
            arrays[f"traj_{i}"] = y.numpy()
            arrays[f"time_{i}"] = t.numpy()
        if self.labels is not None:
            arrays["labels"] = self.labels.numpy()
        meta = {"format": _FORMAT, "version": _VERSION, "n_demos": len(self),
                "dof_names": self.dof_names, "observed": self.observed,
                "sources": self.sources}
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
        try:
            os.chmod(tmp, _default_mode())
            with os.fdopen(fd, "wb") as f:
                np.savez_compressed(f, **arrays)
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    @classmethod
    def load(cls, path) -> Demonstrations:
        """Read a file written by :meth:`save` (``allow_pickle=False``)."""
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"Demonstrations.load: no such file {str(path)!r}")
        try:
            with np.load(path, allow_pickle=False) as z:
                if "meta" not in z.files:
                    raise ValueError("no 'meta' entry")
                meta = json.loads(bytes(z["meta"]).decode())
                if meta.get("format") != _FORMAT:
                    raise ValueError(f"format {meta.get('format')!r}")
                n = int(meta["n_demos"])
                trajs = [z[f"traj_{i}"] for i in range(n)]
                times = [z[f"time_{i}"] for i in range(n)]
                labels = z["labels"] if "labels" in z.files else None
        except (ValueError, OSError, KeyError, EOFError) as err:
            raise ValueError(
                f"Demonstrations.load: {str(path)!r} is not a torchpromp demonstrations file "
                f"or is damaged ({err})") from None
        return cls(trajs, times, dof_names=meta["dof_names"], observed=meta["observed"],
                   labels=labels, sources=meta.get("sources"))

    @classmethod
    def from_csv_dir(cls, path, time_column: str = "time", observed=None, pattern: str = "*.csv",
                     labels=None) -> Demonstrations:
        """One CSV file per demo (header row of column names); see :mod:`torchpromp.io`."""
        from .formats import demonstrations_from_csv_dir

        return demonstrations_from_csv_dir(path, time_column=time_column, observed=observed,
                                           pattern=pattern, labels=labels)
