"""The summary table that ends a ``train.py -m`` sweep.

Every training job writes its record (``model.run.json``, see
:mod:`torchpromp.pipeline.provenance`) with its command-line overrides and final metrics.
:class:`SweepSummary`, a Hydra callback (``hydra.callbacks`` in ``train.yaml``), reads the
records of the sweep folder when the sweep ends, writes ``sweep.md`` there and prints the
table: the swept values of each job -> validation RMS (best marked), lower bound, EM
iterations.
"""

from __future__ import annotations

import json
import logging
import math
import sys
from pathlib import Path

from torchpromp.pipeline.provenance import RECORD_SUFFIX

__all__ = ["SweepSummary", "collect_sweep", "sweep_table"]

logger = logging.getLogger(__name__)


def collect_sweep(sweep_dir) -> list[dict]:
    """The training records of a sweep folder, in job order.

    Args:
        sweep_dir: the ``hydra.sweep.dir`` of the sweep.

    Returns:
        one dict per job: ``{"job": subdir name, "overrides": {key: value}, "metrics":
        {...}}`` (jobs without a record, e.g. failed ones, are left out).
    """
    rows = []
    for rec in sorted(Path(sweep_dir).glob(f"*/*{RECORD_SUFFIX}")):
        try:
            data = json.loads(rec.read_text())
        except (OSError, json.JSONDecodeError):
            logger.warning("sweep summary: unreadable record %s", rec)
            continue
        ov = dict(o.split("=", 1) for o in data.get("overrides", []) if "=" in o)
        rows.append({"job": rec.parent.name, "overrides": ov, "metrics": data.get("metrics", {})})

    def num(row):
        head = row["job"].split("_", 1)[0]
        return int(head) if head.isdigit() else math.inf

    return sorted(rows, key=num)


def sweep_table(rows: list[dict]) -> str:
    """A markdown table of a sweep: swept values -> validation RMS (best marked ``<- best``).

    Args:
        rows: :func:`collect_sweep`'s output.

    Returns:
        the table (keys whose value is the same in every job are left out of the columns).
    """
    if not rows:
        return "sweep: no finished job wrote a training record\n"
    keys = sorted({k for r in rows for k in r["overrides"]})
    swept = [k for k in keys if len({r["overrides"].get(k) for r in rows}) > 1] or keys
    vals = [r["metrics"].get("val_rms") for r in rows]
    finite = [v for v in vals if isinstance(v, (int, float)) and math.isfinite(v)]
    best = min(finite) if finite else None
    header = [*swept, "val RMS", "x prior", "x NN", "lower bound", "EM iterations", ""]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]

    def ratio(m, key):                       # records of older runs have no baselines
        v = m.get(key)
        return "-" if not isinstance(v, (int, float)) else f"{v:.3g}"

    for r, v in zip(rows, vals):
        m = r["metrics"]
        cells = [str(r["overrides"].get(k, "")) for k in swept]
        cells += ["-" if v is None else f"{v:.6g}", ratio(m, "val_vs_prior"),
                  ratio(m, "val_vs_nn"), f"{m.get('lower_bound', float('nan')):.6g}",
                  str(m.get("n_iter", "")), "<- best" if v is not None and v == best else ""]
        lines.append("| " + " | ".join(cells) + " |")
    note = ("validation RMS: error of the inferred DoFs of the held-out demos, predicted from "
            "their observed DoFs (lower is better); x prior / x NN: that RMS over the RMS of "
            "the recognized task's prior mean / of the nearest training demo replayed")
    return "\n".join(lines) + "\n\n" + note + "\n"


def _callback_base():
    try:
        from hydra.experimental.callback import Callback
    except ImportError:  # hydra-core is in the ``train`` extra
        return object
    return Callback


class SweepSummary(_callback_base()):
    """Hydra callback: at the end of a multirun, write ``sweep.md`` into the sweep folder
    and print the table of :func:`sweep_table` on stdout."""

    def on_multirun_end(self, config, **kwargs) -> None:
        """Collect the jobs' records, write and print the table.

        Args:
            config: the multirun's config (its ``hydra.sweep.dir`` is read).
            **kwargs: Hydra's further arguments (unused).
        """
        sweep_dir = Path(str(config.hydra.sweep.dir))
        table = sweep_table(collect_sweep(sweep_dir))
        if sweep_dir.is_dir():
            (sweep_dir / "sweep.md").write_text(table)
        sys.stdout.write(f"\nsweep summary ({sweep_dir}):\n{table}")
        sys.stdout.flush()
