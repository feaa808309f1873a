"""The summary table that ends a ``train.py -m`` sweep.

Every training job writes its record (``model.run.json``, see
:mod:`torchpromp.pipeline.provenance`) with its command-line overrides and final metrics.
:class:`SweepSummary`, a Hydra callback (``hydra.callbacks`` in ``train.yaml``), reads the
records of the sweep folder when the sweep ends, writes ``sweep.md`` there and prints the
table: the swept values of each job -> validation RMS, its ratios to the prior mean and to
the nearest training demo, the leave-one-out RMS of the training demos, lower bound, EM
iterations, with the K that :func:`~torchpromp.pipeline.model_selection.select_n_components`'s
rule chooses (or the best job) marked.
"""

from __future__ import annotations

import json
import logging
import math
import sys
from pathlib import Path

from torchpromp.data.atomic import atomic_write_text
from torchpromp.pipeline.provenance import RECORD_SUFFIX

__all__ = ["SweepSummary", "collect_sweep", "sweep_table"]

logger = logging.getLogger(__name__)


def collect_sweep(sweep_dir) -> list[dict]:
    """The training records of a sweep folder, in job order.

    Args:
        sweep_dir: the ``hydra.sweep.dir`` of the sweep.

    Returns:
        one dict per job: ``{"job": subdir name, "overrides": {key: value}, "metrics":
        {...}, "val_observed_fraction": float or None}`` (jobs without a record, e.g.
        failed ones, are left out).
    """
    rows = []
    for rec in sorted(Path(sweep_dir).glob(f"*/*{RECORD_SUFFIX}")):
        try:
            data = json.loads(rec.read_text())
        except (OSError, json.JSONDecodeError):
            logger.warning("sweep summary: unreadable record %s", rec)
            continue
        ov = dict(o.split("=", 1) for o in data.get("overrides", []) if "=" in o)
        rows.append({"job": rec.parent.name, "overrides": ov, "metrics": data.get("metrics", {}),
                     "val_observed_fraction": data.get("val_observed_fraction")})

    def num(row):
        head = row["job"].split("_", 1)[0]
        return int(head) if head.isdigit() else math.inf

    return sorted(rows, key=num)


def sweep_table(rows: list[dict]) -> str:
    """A markdown table of a sweep: swept values -> validation RMS, its ratios to the
    baselines, the leave-one-out RMS of the training demos, with one job marked.

    The mark: when every job has a leave-one-out score (``loocv_rms``, ``train.py
    loocv=true``) and only ``model.n_components`` is swept, ``<- chosen`` by the rule of
    :func:`~torchpromp.pipeline.model_selection.select_n_components` (the smallest K within
    5 % of the best score); else ``<- best``, the lowest leave-one-out RMS, or without
    it the lowest validation RMS.

    Args:
        rows: :func:`collect_sweep`'s output.

    Returns:
        the table (keys whose value is the same in every job are left out of the columns).
    """
    from torchpromp.pipeline.model_selection import DEFAULT_TOLERANCE, smallest_within_tolerance

    if not rows:
        return "sweep: no finished job wrote a training record\n"
    keys = sorted({k for r in rows for k in r["overrides"]})
    swept = [k for k in keys if len({r["overrides"].get(k) for r in rows}) > 1] or keys

    def number(m, key):
        v = m.get(key)
        return v if isinstance(v, (int, float)) and math.isfinite(v) else None

    vals = [number(r["metrics"], "val_rms") for r in rows]
    loo = [number(r["metrics"], "loocv_rms") for r in rows]
    mark, marked = "<- best", None
    if all(v is not None for v in loo):
        ks = [r["overrides"].get("model.n_components", "") for r in rows]
        if swept == ["model.n_components"] and all(k.isdigit() for k in ks):
            order = sorted(range(len(rows)), key=lambda i: int(ks[i]))
            k = smallest_within_tolerance([int(ks[i]) for i in order], [loo[i] for i in order])
            mark, marked = "<- chosen", [int(x) for x in ks].index(k)
        else:
            marked = loo.index(min(loo))
    elif any(v is not None for v in vals):
        marked = vals.index(min(v for v in vals if v is not None))
    header = [*swept, "val RMS", "x prior", "x NN", "95 % band", "LOOCV RMS", "lower bound",
              "EM iterations", "choice"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]

    def cell(m, key, fmt):                       # records of older runs lack some keys
        v = m.get(key)
        return "-" if not isinstance(v, (int, float)) else format(v, fmt)

    for i, r in enumerate(rows):
        m = r["metrics"]
        cells = [str(r["overrides"].get(k, "")) for k in swept]
        cells += [cell(m, "val_rms", ".6g"), cell(m, "val_vs_prior", ".3g"),
                  cell(m, "val_vs_nn", ".3g"), cell(m, "val_coverage_95", ".3g"),
                  cell(m, "loocv_rms", ".6g"),
                  f"{m.get('lower_bound', float('nan')):.6g}", str(m.get("n_iter", "")),
                  mark if i == marked else ""]
        lines.append("| " + " | ".join(cells) + " |")
    fractions = {r.get("val_observed_fraction") for r in rows} - {None}
    seen = (f"the first {100 * float(next(iter(fractions))):g} % of their observed DoFs' "
            "samples (val_observed_fraction; tp.select_n_components's fraction)"
            if len(fractions) == 1 else "their observed DoFs")
    note = ("validation RMS: error of the inferred DoFs of the held-out demos, predicted from "
            f"{seen} (lower is better); x prior / x NN: that RMS over the RMS of "
            "the recognized task's prior mean / of the nearest training demo replayed; "
            "95 % band: the fraction of the held-out true values inside it; LOOCV RMS: the "
            "same error in leave-one-out folds of the training demos, the score of "
            "tp.select_n_components; lower bound: EM's, per demo, not comparable across K "
            "or regularizations")
    if mark == "<- chosen":
        note += (f"; chosen: the smallest K within {100 * DEFAULT_TOLERANCE:g} % of the "
                 "best LOOCV RMS (select_n_components's rule)")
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
        rows = collect_sweep(sweep_dir)
        done = {r["job"] for r in rows}
        failed = sorted((p.name for p in sweep_dir.iterdir() if p.is_dir()
                         and p.name.split("_", 1)[0].isdigit() and p.name not in done),
                        key=lambda n: int(n.split("_", 1)[0])) if sweep_dir.is_dir() else []
        table = sweep_table(rows)
        if failed:
            table += (f"\n{len(failed)} job(s) failed (no training record; the error is in "
                      f"their train.log): {', '.join(failed)}\n")
        if sweep_dir.is_dir():
            atomic_write_text(sweep_dir / "sweep.md", table)
        sys.stdout.write(f"\nsweep summary ({sweep_dir}):\n{table}")
        sys.stdout.flush()
        if failed:
            sys.exit(1)
