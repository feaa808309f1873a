"""The files a config names, checked before anything runs: the data (``data.path`` exists;
``data=csv_dir`` names its observed columns, each name a column, and one label per file)
and the training record behind ``evaluate.py``'s ``eval.split`` (a run that kept no
validation demos). Part of :func:`~.config_schema.validate_config`.
"""

from __future__ import annotations

import re
from pathlib import Path

from ..data.csv import csv_files
from ..data.gaps import MISSING_MODES
from .config_error import check_number, fail

__all__ = ["check_data", "check_split_exists"]


def _csv_columns(first: Path) -> list[str]:
    """The column names of a CSV file's header row (quoted or not, a UTF-8 byte-order mark
    dropped), as the loader reads them."""
    import csv

    with open(first, encoding="utf-8-sig", errors="replace", newline="") as fh:
        row = next(csv.reader(fh), [])
    return [c.strip() for c in row if c.strip()]


def _guess_observed(dofs: list) -> list:
    """A guess at the human's columns for a hint: those named ``human*`` / ``obs*``, else
    the columns sharing the first column's prefix (``wrist_x, wrist_y, wrist_z``)."""
    named = [c for c in dofs if c.lower().startswith(("human", "obs"))]
    if named or not dofs:
        return named
    prefix = re.split(r"[_\-. ]|(?<=[a-zA-Z])(?=\d)", dofs[0])[0]
    return [c for c in dofs if c.startswith(prefix)] or dofs[:1]


def _corrected(given: list, dofs: list) -> list:
    """``given`` with each name that is not a column replaced by its closest column (a
    typo), or dropped when none is close; no name twice."""
    import difflib

    out = []
    for name in given:
        name = str(name)
        close = [name] if name in dofs else difflib.get_close_matches(name, dofs, n=1,
                                                                      cutoff=0.6)
        if close and close[0] not in out:
            out.append(close[0])
    return out


def _observed_fix(names: list) -> str:
    return (f"data.observed=[{','.join(names)}]" if names else
            "data.observed=[<the DoF columns you will observe at run time>]")


def _check_labels(labels, n_files: int) -> None:
    """A list of ``data.labels`` must hold one label per CSV file (a mapping is checked
    when the files are read)."""
    if labels is None or isinstance(labels, str) or hasattr(labels, "items") or \
            not hasattr(labels, "__len__"):                  # (a dict or DictConfig: a map)
        return
    if len(labels) != n_files:
        fail("data.labels", f"{len(labels)} labels for {n_files} CSV files",
              "one label per CSV file, in sorted file order (or a mapping file name -> "
              "task)")


def check_data(data: dict | None, required: bool) -> None:
    """Check a ``data`` config node (see the module notes); ``required``: a missing node
    fails too."""
    if not data:
        if required:
            fail("data", "no data set selected", "data=toolbox (or data=file data.path=...)")
        return
    target = str(data.get("_target_", ""))
    if not target:
        fail("data._target_", "missing", "choose a data option, e.g. data=toolbox")
    if "seed" in data:
        check_number("data.seed", data["seed"], integer=True)
    if target.endswith(("from_csv_dir", "load_demonstrations")):
        p = data.get("path")
        if p in (None, "???"):
            fail("data.path", "not set", f"data.path=<your {'folder' if 'csv' in target else 'file'}>")
        path = Path(str(p)).expanduser()
        if target.endswith("from_csv_dir"):
            if not path.is_dir():
                fail("data.path", f"{str(path)!r} is not a directory",
                      "data.path=<a folder holding one CSV per demo>")
            pattern = str(data.get("pattern", "*.csv"))
            if target.endswith("streams_from_csv_dir"):
                _check_streams(data, path)
            files = csv_files(path, pattern)
            if not files:
                fail("data.path", f"{str(path)!r} holds no file matching {pattern!r}",
                     "data.path=<a folder holding one CSV per demo>")
            cols = _csv_columns(files[0])
            if not cols:
                fail("data.path", f"the first file, {files[0].name!r}, has no header row "
                     "(it is empty or starts with a blank line)", "one header row of column "
                     "names on the first line of every CSV file")
            time_col = data.get("time_column", "time")
            if data.get("missing", "error") not in MISSING_MODES:
                fail("data.missing", f"{data.get('missing')!r} is not one of "
                     f"{list(MISSING_MODES)}", "data.missing=interpolate")
            every = [c for c in cols if c != time_col]
            dofs, keep = every, data.get("columns")
            if isinstance(keep, str):
                fail("data.columns", f"{keep!r} is one string, not a list of column names",
                     f"data.columns=[{keep}]")
            if keep:
                absent = [c for c in keep if c not in every]
                if absent:
                    fail("data.columns", f"{absent} are not DoF columns of the CSVs "
                         f"(columns: {cols})", f"data.columns=[{','.join(_corrected(keep, every))}]")
                dofs = [str(c) for c in keep]
            obs = data.get("observed")
            if isinstance(obs, (str, int)) and not isinstance(obs, bool):
                obs = [obs]                       # one column, as the loader takes it
            if not obs:
                option = "csv_streams" if "streams" in target else "csv_dir"
                fail("data.observed", f"data={option} needs the observed (human) columns; "
                     f"the DoF columns of the CSVs are {dofs}",
                     f"{_observed_fix(_guess_observed(dofs))} (the columns you will observe "
                     "at run time)")
            names = [o for o in obs if isinstance(o, str)]
            if time_col in names:
                fail("data.observed", f"{time_col!r} is the time column, not a DoF",
                     _observed_fix([o for o in names if o != time_col]))
            bad = [o for o in obs if not isinstance(o, str) and not (
                isinstance(o, int) and not isinstance(o, bool) and 0 <= o < len(dofs))]
            if bad:
                fail("data.observed", f"{bad} are neither column names nor DoF indices "
                     f"0..{len(dofs) - 1}", _observed_fix(_guess_observed(dofs)))
            unknown = [o for o in names if o not in dofs]
            elsewhere = [o for o in unknown if o in every]       # left out by data.columns
            if elsewhere:
                fail("data.observed", f"{elsewhere} are not among data.columns {list(keep)}",
                     f"data.columns=[{','.join([*map(str, keep), *elsewhere])}]")
            if unknown:
                fail("data.observed", f"{unknown} are not DoF columns of the CSVs "
                     f"(DoF columns: {dofs})", _observed_fix(_corrected(names, dofs)))
            _check_labels(data.get("labels"), len(files))
        elif not path.exists():
            from torchpromp.data.registry import available_datasets

            names = available_datasets()
            if str(p) not in names and path.name not in {f"{n}.npz" for n in names}:
                fail("data.path", f"{str(path)!r} does not exist", "data.path=<an .npz "
                      f"written by Demonstrations.save> (or a bundled name: {names})")


def _check_streams(data, path: Path) -> None:
    """``data=csv_streams``: both patterns given, each matching as many files."""
    found = []
    for key, example in (("pattern", "*_mocap.csv"), ("second_pattern", "*_robot.csv")):
        g = data.get(key)
        if g in (None, "???", ""):
            fail(f"data.{key}", "not set", f'data.{key}="{example}" (the '
                 f"{'observed' if key == 'pattern' else 'other'} stream's files)")
        found.append(csv_files(path, str(g)))
        if not found[-1]:
            fail(f"data.{key}", f"{str(path)!r} holds no file matching {str(g)!r}",
                 f'data.{key}="{example}"')
    if len(found[0]) != len(found[1]):
        fail("data.second_pattern", f"{len(found[0])} files match data.pattern and "
             f"{len(found[1])} match data.second_pattern: one of each per trial",
             "patterns that pick one file of each stream per trial")
    second = found[1][0]
    time_col = data.get("second_time_column") or data.get("time_column", "time")
    cols = _csv_columns(second)
    if cols and time_col not in cols:
        timeish = [c for c in cols if any(w in c.lower() for w in ("time", "stamp"))]
        fail("data.second_time_column", f"the second stream's {second.name!r} has no column "
             f"{time_col!r} (columns: {cols})",
             f"data.second_time_column={timeish[0] if timeish else '<its time column>'}")


def check_split_exists(ckpt: Path, split: str) -> None:
    """``eval.split=val`` / ``train`` of a run that kept no such demos (``val_fraction=0``)
    fails before anything runs (the record is verified again when it is used)."""
    import json

    from .provenance import record_path

    if split not in ("val", "train"):
        return
    try:
        rec = json.loads(record_path(ckpt).read_text())
        idx, frac = rec["split"][split], rec["split"].get("val_fraction")
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return                     # no record (or a damaged one): the run says why
    if isinstance(idx, list) and not idx:
        fail("eval.split", f"eval.split={split} but the training run kept no {split} demos "
              f"(val_fraction={frac})", "eval.split=all data=csv_dir data.path=<your test "
              "recordings> ... (or eval.split=train)")
