"""The ``.npz`` file format of :class:`~torchpromp.data.Demonstrations`, as plain arrays.

Entries: ``traj_i`` ``(T_i, D)`` and ``time_i`` ``(T_i,)`` for ``i < n_demos``, optional
``labels`` ``(M,)``, and ``meta``: UTF-8 JSON (as uint8 bytes) with ``format``,
``version``, ``n_demos``, ``dof_names``, ``observed``, ``sources`` and ``label_names``. No
pickle, neither written nor read. Every damage found on reading raises ``ValueError`` naming the file and,
where it applies, the entry or meta field.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from pathlib import Path

import numpy as np

from .atomic import atomic_write

__all__ = ["FORMAT", "VERSION", "read_npz", "write_npz"]

FORMAT = "torchpromp.Demonstrations"
VERSION = 1
_DAMAGE = (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)


def write_npz(path, times, trajectories, dof_names, observed, labels=None,
              sources=None, label_names=None) -> None:
    """Write demonstrations atomically (see :func:`~torchpromp.data.atomic.atomic_write`).

    Args:
        path: the destination file (conventionally ``*.npz``; no suffix is added).
        times: M arrays ``(T_i,)``.
        trajectories: M arrays ``(T_i, D)``.
        dof_names: D names.
        observed: the observed DoF indices.
        labels: ``(M,)`` integer labels, or None.
        sources: M strings, or None.
        label_names: the task names the labels index, or None.
    """
    trajectories, times = list(trajectories), list(times)
    if len(trajectories) != len(times):
        raise ValueError(f"write_npz: {len(times)} time arrays for {len(trajectories)} demos")
    arrays = {}
    for i, (y, t) in enumerate(zip(trajectories, times)):
        arrays[f"traj_{i}"] = np.asarray(y)
        arrays[f"time_{i}"] = np.asarray(t)
    if labels is not None:
        arrays["labels"] = np.asarray(labels)
    meta = {"format": FORMAT, "version": VERSION, "n_demos": len(trajectories),
            "dof_names": list(dof_names),
            "observed": [int(i) for i in observed],
            "sources": None if sources is None else list(sources),
            "label_names": None if label_names is None else list(label_names)}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:  # an open file: np.savez would append ".npz" to a name
            np.savez_compressed(f, **arrays)

    atomic_write(path, write)


def _damaged(path: Path, why: str) -> ValueError:
    return ValueError(f"Demonstrations.load: {str(path)!r} is not a torchpromp demonstrations "
                      f"file or is damaged ({why})")


def _check_meta(path: Path, meta) -> tuple[int, list[str], list, list | None, list | None]:
    if not isinstance(meta, dict):
        raise _damaged(path, f"meta is a JSON {type(meta).__name__}, not an object")
    if meta.get("format") != FORMAT:
        raise _damaged(path, f"meta field 'format' is {meta.get('format')!r}, expected {FORMAT!r}")
    version = meta.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise _damaged(path, f"meta field 'version' is {version!r}, expected a positive integer")
    if version > VERSION:
        raise _damaged(path, f"meta field 'version' is {version}: written by a newer torchpromp "
                             f"(this one reads version <= {VERSION})")
    for field in ("n_demos", "dof_names", "observed"):
        if field not in meta:
            raise _damaged(path, f"meta field {field!r} is missing")
    n = meta["n_demos"]
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise _damaged(path, f"meta field 'n_demos' is {n!r}, expected a positive integer")
    names = meta["dof_names"]
    if not isinstance(names, list) or not names or not all(isinstance(s, str) for s in names):
        raise _damaged(path, f"meta field 'dof_names' is {names!r}, expected a list of strings")
    observed = meta["observed"]
    if not isinstance(observed, list) or not all(
            isinstance(i, (int, str)) and not isinstance(i, bool) for i in observed):
        raise _damaged(path, f"meta field 'observed' is {observed!r}, expected a list of DoF "
                             "indices")
    sources = meta.get("sources")
    if sources is not None and (not isinstance(sources, list) or len(sources) != n
                                or not all(isinstance(s, str) for s in sources)):
        raise _damaged(path, f"meta field 'sources' must be null or {n} strings (one per demo)")
    tasks = meta.get("label_names")                     # absent in older files: none
    if tasks is not None and (not isinstance(tasks, list)
                              or not all(isinstance(s, str) for s in tasks)):
        raise _damaged(path, f"meta field 'label_names' must be null or a list of strings, "
                             f"got {tasks!r}")
    return n, names, observed, sources, tasks


def read_npz(path) -> dict:
    """Read and check a file written by :func:`write_npz` (``allow_pickle=False``).

    Args:
        path: the file.

    Returns:
        dict with ``times`` (M arrays ``(T_i,)``), ``trajectories`` (M arrays
        ``(T_i, D)``), ``labels`` (``(M,)`` array or None), ``dof_names``, ``observed``,
        ``sources`` and ``label_names`` (lists or None).

    Raises:
        ValueError: naming the file (and the entry or meta field) when the file is not a
            torchpromp demonstrations file, is truncated or corrupted, has an edited
            ``meta``, or its ``n_demos`` disagrees with the stored arrays.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            files = set(z.files)
            if "meta" not in files:
                raise _damaged(path, "no 'meta' entry")
            try:
                meta = json.loads(bytes(z["meta"]).decode("utf-8"))
            except ValueError as err:  # JSONDecodeError and UnicodeDecodeError
                raise _damaged(path, f"entry 'meta' is not UTF-8 JSON: {err}") from None
            n, names, observed, sources, tasks = _check_meta(path, meta)
            k = sum(1 for f in files if f.startswith("traj_"))
            kt = sum(1 for f in files if f.startswith("time_"))
            expected = {f"traj_{i}" for i in range(n)} | {f"time_{i}" for i in range(n)}
            if k != n or kt != n or not expected <= files:
                raise _damaged(path, f"meta field 'n_demos' is {n} but the file holds {k} "
                                     f"trajectories and {kt} time arrays; refusing to drop or "
                                     "invent demos")
            trajs = [z[f"traj_{i}"] for i in range(n)]
            times = [z[f"time_{i}"] for i in range(n)]
            labels = z["labels"] if "labels" in files else None
    except _DAMAGE as err:
        if isinstance(err, ValueError) and str(err).startswith("Demonstrations.load:"):
            raise
        raise _damaged(path, f"{type(err).__name__}: {err}") from None
    for what, arrs in (("traj", trajs), ("time", times)):
        for i, a in enumerate(arrs):
            if a.dtype.kind not in "fiu":
                raise _damaged(path, f"entry '{what}_{i}' has dtype {a.dtype}, expected float")
    if labels is not None and labels.reshape(-1).shape[0] != n:
        raise _damaged(path, f"entry 'labels' has {labels.size} values for n_demos = {n}")
    if labels is None and tasks is not None:
        raise _damaged(path, f"meta field 'label_names' is {tasks!r} but the file holds no "
                             "'labels' entry")
    return {"times": times, "trajectories": trajs, "labels": labels, "dof_names": names,
            "observed": observed, "sources": sources, "label_names": tasks}
