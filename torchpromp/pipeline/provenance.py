"""Where a checkpoint came from: the training record written next to it by ``train.py``.

``train.py`` saves ``model.pt`` and, beside it, ``model.run.json`` (:func:`record_path`):
the SHA-256 of the checkpoint file, the data config that produced the demos (paths made
absolute), a fingerprint of the demos, the seeded split (train and validation demo indices),
the hyper-parameters and the final metrics. ``evaluate.py ckpt_path=...`` reads it to
evaluate on the held-out demos by default and to refuse a record that belongs to another
checkpoint or other data. Sweeps (``-m``) read every job's record for their summary table.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from torchpromp.data.atomic import atomic_write_text

__all__ = ["RECORD_SUFFIX", "data_fingerprint", "file_sha256", "read_record", "record_path",
           "write_record"]

#: The record of ``model.pt`` is ``model.run.json``.
RECORD_SUFFIX = ".run.json"


def record_path(ckpt_path) -> Path:
    """The training record of a checkpoint: ``dir/model.pt`` -> ``dir/model.run.json``.

    Args:
        ckpt_path: the checkpoint file.

    Returns:
        the record's path.
    """
    p = Path(ckpt_path)
    return p.with_name(p.stem + RECORD_SUFFIX)


def file_sha256(path) -> str:
    """SHA-256 hex digest of a file's bytes.

    Args:
        path: the file.

    Returns:
        64 hex characters.
    """
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def data_fingerprint(demos) -> str:
    """SHA-256 over the DoF names, the observed DoFs and every demo's times and values
    (float64 bytes), in demo order: equal fingerprints mean the same demos.

    Args:
        demos: :class:`~torchpromp.Demonstrations` with M demos ``(T_i, D)``.

    Returns:
        64 hex characters.
    """
    import torch

    h = hashlib.sha256(json.dumps([list(demos.dof_names), list(demos.observed)]).encode())
    for t, y in zip(demos.times, demos.trajectories):
        for a in (t, y):
            a = a.detach().to("cpu", torch.float64).contiguous()
            h.update(f"{tuple(a.shape)}".encode())
            h.update(a.numpy().tobytes())
    return h.hexdigest()


def write_record(ckpt_path, record: dict) -> Path:
    """Write the training record of ``ckpt_path`` (atomically), adding the checkpoint's
    ``ckpt_sha256``.

    Args:
        ckpt_path: the saved checkpoint.
        record: JSON-serializable fields (``data``, ``split``, ``params``, ``metrics``, ...).

    Returns:
        the record's path.
    """
    out = record_path(ckpt_path)
    payload = {"ckpt_sha256": file_sha256(ckpt_path), **record}
    text = json.dumps(payload, indent=2, default=float)
    atomic_write_text(out, text)
    return out


def read_record(ckpt_path) -> dict | None:
    """The training record of ``ckpt_path``, verified against the checkpoint's hash.

    Args:
        ckpt_path: the checkpoint file.

    Returns:
        the record, or None when there is none (a model saved from Python).

    Raises:
        ValueError: the record is not valid JSON, or was written for another checkpoint
            file (its ``ckpt_sha256`` differs).
    """
    p = record_path(ckpt_path)
    if not p.exists():
        return None
    try:
        rec = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"training record {str(p)!r} is not valid JSON ({err})") from None
    if not isinstance(rec, dict):
        raise ValueError(f"training record {str(p)!r} is not a JSON object")  # noqa: TRY004
    if rec.get("ckpt_sha256") != file_sha256(ckpt_path):
        raise ValueError(f"training record {str(p)!r} belongs to another checkpoint (the "
                         f"SHA-256 of {str(ckpt_path)!r} differs): the split is unknown; "
                         "evaluate with eval.split=all data=...")
    return rec
