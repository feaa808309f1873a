"""A directory of CSV files, one per demo, as plain arrays (no :class:`Demonstrations`).

Layout: one file per demo, a header row of column names, one row per time step; one column
holds the time in seconds, every other column is a DoF. Errors name the file, the line
(1-based, the header is line 1) and the column. :mod:`torchpromp.data.demonstrations`
builds :class:`~torchpromp.data.Demonstrations` from these arrays.
"""

from __future__ import annotations

import csv
import fnmatch
import io
import itertools
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .atomic import atomic_write

__all__ = ["csv_files", "number_order", "read_csv_dir", "write_csv_dir"]

#: cells read as a missing sample with missing="interpolate" (spreadsheet, R and pandas
#: exports; "nan" also parses as a float)
_MISSING_CELLS = ("", "na", "n/a", "nan", "null", "none", "#n/a")
#: what a missing-sample error adds
_HINT = ("; a missing sample (occlusion)? missing='interpolate' (train.py data=csv_dir: "
         "data.missing=interpolate) reads empty, NaN and NA cells as missing and fills them "
         "linearly in time")


def _read_csv(file: Path, time_column: str, dof_columns: list[str] | None,
              missing: str = "error", ignore_extra: bool = False, first: str | None = None):
    """Parse one demo file (``missing="interpolate"``: an empty or NaN cell of a DoF
    column is read as NaN, a missing sample; ``ignore_extra``: columns other than the time
    and ``dof_columns`` are not read; ``first``: the name of a file already read, which
    had the time column).

    Returns:
        ``(times (T,), values (T, D), dof_columns)``; dof_columns in the first file's order.
    """
    name = file.name
    try:
        with open(file, newline="", encoding="utf-8-sig") as f:
            rows = list(csv.reader(f))
    except UnicodeDecodeError as err:
        raise ValueError(f"{name}: not UTF-8 text ({err.reason} at byte {err.start}); save "
                         "the file as UTF-8 CSV") from None
    except csv.Error as err:
        raise ValueError(f"{name}: malformed CSV ({err})") from None
    header, dof_columns = _columns(name, rows, time_column, dof_columns, ignore_extra, first)
    order = [header.index(time_column)] + [header.index(c) for c in dof_columns]
    data = []
    for ln, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue  # blank line
        if len(row) != len(header):
            raise ValueError(f"{name}, line {ln}: {len(row)} fields but the header has "
                             f"{len(header)} columns")
        data.append((ln, [_cell(name, ln, row[k].strip(), header[k], time_column, missing,
                                ignore_extra) for k in order]))
    if len(data) < 2:
        raise ValueError(f"{name}: {len(data)} data row(s); at least 2 needed")
    for (ln0, a), (ln1, b) in itertools.pairwise(data):
        if b[0] <= a[0]:
            raise ValueError(f"{name}, line {ln1}, column {time_column!r}: time {b[0]!r} is not "
                             f"greater than {a[0]!r} at line {ln0} (times must be strictly "
                             "increasing)")
    arr = np.array([v for _, v in data], dtype=np.float64)
    return arr[:, 0], arr[:, 1:], dof_columns


def _columns(name, rows, time_column, dof_columns, ignore_extra, first=None):
    """``(header, dof_columns)`` of a file's rows, or a clear error for a bad header."""
    if not rows or not any(c.strip() for c in rows[0]):
        raise ValueError(f"{name}: empty file or missing header row of column names")
    header = [c.strip() for c in rows[0]]
    for c, col in enumerate(header):
        if col == "":
            raise ValueError(f"{name}, line 1: column {c + 1} has an empty name")
    dups = sorted({c for c in header if header.count(c) > 1})
    if dups:
        raise ValueError(f"{name}, line 1: duplicated column(s) {dups}")
    if time_column not in header:
        sep = next((d for d in (";", "\t", "|") if len(header) == 1 and d in header[0]), None)
        hint = (f" (the file looks {'tab' if sep == chr(9) else repr(sep)}-separated: "
                "save it comma-separated)" if sep else "")
        timeish = [c for c in header if re.search(r"time|stamp|^t$|^sec", c, re.IGNORECASE)]
        if first is not None and not hint:        # other files of the folder have it
            g = _glob_for([first], [name])
            hint = (f", which {first} has: the folder holds files of different kinds; read "
                    "only the demos' files" + (f" with pattern={g!r}" if g else " with pattern=")
                    + " (data.pattern on the command line), or move the others out")
        if not hint:
            hint = (f"; give time_column={timeish[0]!r} (data.time_column={timeish[0]} on the "
                    "command line)" if timeish else "; give time_column=<its name> "
                    "(data.time_column=<its name> on the command line)")
        raise ValueError(f"{name}: missing time column {time_column!r}; columns: "
                         f"{header}{hint}")
    here = [c for c in header if c != time_column]
    if not here:
        raise ValueError(f"{name}: no DoF columns besides the time column {time_column!r}")
    if dof_columns is None:
        dof_columns = here
    else:
        absent = [c for c in dof_columns if c not in here]
        if absent:
            where = "named by columns=" if ignore_extra else "as in the first file"
            raise ValueError(f"{name}: missing column {absent[0]!r} (expected DoF columns "
                             f"{dof_columns}, {where})")
        extra = [c for c in here if c not in dof_columns]
        if extra and not ignore_extra:
            raise ValueError(f"{name}: unexpected column {extra[0]!r} (expected DoF columns "
                             f"{dof_columns}, as in the first file; columns=[...] keeps "
                             "only the DoF columns you name)")
    return header, dof_columns


def _cell(name, ln, cell, col, time_column, missing, ignore_extra) -> float:
    """One stripped cell's value (NaN for a missing sample where allowed), or a clear error
    naming the file, line and column."""
    may_miss = missing != "error" and col != time_column
    if may_miss and cell.lower() in _MISSING_CELLS:
        return math.nan
    if cell == "":
        hint = _HINT if col != time_column else ""
        raise ValueError(f"{name}, line {ln}, column {col!r}: empty cell{hint}")
    try:
        v = float(cell)
    except ValueError:
        hint = _HINT if cell.lower() in _MISSING_CELLS and col != time_column else (
            "" if ignore_extra or col == time_column else
            " (if this column is not a DoF, name the DoF columns to read with "
            "columns=[...])")
        raise ValueError(f"{name}, line {ln}, column {col!r}: non-numeric value "
                         f"{cell!r}{hint}") from None
    if math.isnan(v) and may_miss:
        return v
    if not math.isfinite(v):
        hint = _HINT if math.isnan(v) and col != time_column else ""
        raise ValueError(f"{name}, line {ln}, column {col!r}: non-finite value "
                         f"{cell!r} (NaN/inf cells are not allowed){hint}")
    return v


def csv_files(path, pattern: str = "*.csv") -> list:
    """The demo files of a directory that :func:`read_csv_dir` reads, in its order.

    Args:
        path: the directory (must exist).
        pattern: as :func:`read_csv_dir`.

    Returns:
        the sorted list of ``Path`` (empty when none matches).
    """
    root = Path(path)
    # hidden files (macOS "._name.csv" resource forks, editor backups) are not demos; the
    # pattern matches regardless of case ("*.csv" also reads "DEMO.CSV")
    # (a pattern with a folder part, "sub/*.csv" or "**/*.csv", is globbed as given)
    if "/" in pattern or "**" in pattern:
        found = root.glob(pattern)
    else:
        rx = re.compile(fnmatch.translate(pattern), re.IGNORECASE)
        found = (p for p in root.iterdir() if rx.match(p.name))
    return sorted(p for p in found if p.is_file() and not p.name.startswith("."))


def number_order(names: Sequence[str]) -> tuple[str, str] | None:
    """Two file names that the text order puts the other way round from their numbers
    (``trial_10.csv`` before ``trial_2.csv``), or None.

    Args:
        names: the file names in text order (:func:`csv_files`).

    Returns:
        ``(earlier, later)`` in text order, or None when the orders agree.
    """
    def key(n):
        return [int(x) if x.isdigit() else x.lower() for x in re.split(r"(\d+)", n)]

    for a, b in itertools.pairwise(names):
        if key(b) < key(a):
            return a, b
    return None


def read_csv_dir(path, time_column: str = "time", pattern: str = "*.csv",
                 missing: str = "error", columns=None):
    """Read one demo per CSV file of a directory (files in sorted name order).

    Args:
        path: the directory.
        time_column: name of the time column (seconds, strictly increasing).
        pattern: glob pattern of the file names, matched regardless of case (one with a
            folder part, ``"**/*.csv"``, is globbed as given); hidden files (names starting
            with ``.``, such as macOS ``._x.csv``) are skipped.
        missing: ``"error"``, or ``"interpolate"``: empty, ``NaN``, ``NA``, ``N/A``,
            ``null``, ``None`` and ``#N/A`` cells of the DoF columns are returned as NaN
            (the time column must be complete).
        columns: the D DoF columns to read, in this order (every file must have them; its
            other columns, e.g. a frame counter or a comment, are not read); default: every
            column but the time column, in the first file's order.

    Returns:
        ``(times, values, dof_columns, file_names)``: M arrays ``(T_i,)``, M arrays
        ``(T_i, D)`` (float64), the D DoF column names and the M file names.

    Raises:
        FileNotFoundError: no such directory, or no file matches ``pattern``.
        ValueError: naming the file, line and column of a bad cell (empty, NaN,
            non-numeric), a missing/unexpected column, a non-increasing time, or a file
            that is not UTF-8 text.
    """
    root = Path(path)
    if not root.is_dir():
        raise FileNotFoundError(f"demonstrations_from_csv_dir: no such directory {str(root)!r}")
    files = csv_files(root, pattern)
    if not files:
        raise FileNotFoundError(f"demonstrations_from_csv_dir: no file matches {pattern!r} in "
                                f"{str(root)!r}")
    cols = None if columns is None else _check_columns(columns, time_column)
    _check_kinds(files, time_column, cols)
    times, values = [], []
    for f in files:
        t, y, cols = _read_csv(f, time_column, cols, missing, ignore_extra=columns is not None,
                               first=files[0].name if times else None)
        values.append(y)
        times.append(t)
    return times, values, cols, [f.name for f in files]


def _header(file: Path) -> frozenset | None:
    """The stripped column names of a file's first row (None where it cannot be read)."""
    try:
        with open(file, newline="", encoding="utf-8-sig") as f:
            row = next(csv.reader(f), None)
    except (UnicodeDecodeError, csv.Error, OSError):
        return None
    return frozenset(c.strip() for c in row) if row else None


def _glob_for(names: list[str], others: list[str]) -> str | None:
    """A glob (matched regardless of case) that matches every one of ``names`` and none of
    ``others``: a suffix (``trial_00_mocap.csv`` -> ``*_mocap.csv``), a prefix
    (``mocap_01.csv`` -> ``mocap_*``) or a word (``alice_mocap.csv`` -> ``*mocap*``) of the
    first name; None when none does."""
    stem, dot, ext = names[0].rpartition(".")
    seps = [i for i, ch in enumerate(stem) if not ch.isalnum()]
    digits = [m.start() for m in re.finditer(r"\d+", stem)]
    tries = [f"*{stem[i:]}{dot}{ext}" for i in reversed(seps)]              # shortest first
    tries += [f"{stem[:i]}*{dot}{ext}" for i in sorted({*(i + 1 for i in seps), *digits}) if i]
    tries += [f"*{w}*" for w in re.findall(r"[A-Za-z]+", stem)]
    for g in tries:
        rx = re.compile(fnmatch.translate(g), re.IGNORECASE)
        if all(rx.match(n) for n in names) and not any(rx.match(n) for n in others):
            return g
    return None


def _check_kinds(files: list, time_column: str, columns) -> None:
    """Refuse a folder that holds files of several kinds (two or more files each with
    another header: motion capture and robot logs side by side), naming a ``pattern=``
    that reads each kind, before anything is read. With ``columns`` given, headers may
    differ where every kind has the time and those columns."""
    groups: dict = {}
    for f in files:
        groups.setdefault(_header(f), []).append(f.name)
    need = None if columns is None else {time_column, *columns}
    kinds = [head for head, names in groups.items() if head is not None and len(names) > 1]
    if len(kinds) < 2 or (need is not None and all(need <= head for head in kinds)):
        return
    lines = []
    for head, names in groups.items():
        if head is None or len(names) < 2:
            continue
        others = [n for n in (f.name for f in files) if n not in names]
        g = _glob_for(names, others)
        how = f"pattern={g!r} reads them" if g else "no pattern tells them apart"
        miss = "" if time_column in head else f", no {time_column!r} column"
        lines.append(f"{len(names)} files like {names[0]} (columns {sorted(head)}{miss}): "
                     f"{how}")
    raise ValueError("the folder holds files of different kinds (read one kind, with "
                     "pattern=... or data.pattern on the command line, or move the others "
                     "out): " + "; ".join(lines))


def _check_columns(columns, time_column: str) -> list[str]:
    if isinstance(columns, str) or not hasattr(columns, "__iter__"):
        raise TypeError(f"columns must be a list of column names, got {columns!r}")
    cols = list(columns)
    if not all(isinstance(c, str) for c in cols):
        raise TypeError(f"columns must be a list of column names, got {cols!r}")
    cols = [c.strip() for c in cols]
    if not cols:
        raise ValueError("columns is empty: name the DoF columns to read")
    dups = sorted({c for c in cols if cols.count(c) > 1})
    if dups:
        raise ValueError(f"columns names {dups} more than once")
    if time_column in cols:
        raise ValueError(f"columns includes the time column {time_column!r}: name only DoFs")
    return cols


def _csv_text(time_column: str, dof_names: Sequence[str], t: np.ndarray, y: np.ndarray) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([time_column, *dof_names])
    for tk, row in zip(t.tolist(), y.tolist()):
        w.writerow([repr(tk), *(repr(v) for v in row)])
    return buf.getvalue()


def write_csv_dir(path, times, values, dof_names: Sequence[str], time_column: str = "time",
                  prefix: str = "demo_") -> list[Path]:
    """Write one CSV file per demo, ``{prefix}{i:0Nd}.csv``, each atomically.

    Floats are written with ``repr`` so that :func:`read_csv_dir` reads them back exactly.
    The directory must not already hold other CSV files (they would be read back as extra
    demos): files of the same names as the ones written are replaced, any other ``*.csv``
    makes the call fail before anything is written.

    Args:
        path: the directory (created if needed).
        times: M arrays ``(T_i,)`` of times in seconds.
        values: M arrays ``(T_i, D)``.
        dof_names: the D column names of the DoFs.
        time_column: name of the time column.
        prefix: file name prefix.

    Returns:
        the M written paths, in demo order (= sorted name order).

    Raises:
        ValueError: a DoF is named like the time column, or ``path`` holds other CSV files.
        OSError: a file could not be written (``"disk full"`` on ENOSPC).
    """
    if time_column in dof_names:
        raise ValueError(f"save_csv_dir: a DoF is named like the time column {time_column!r}")
    if len(times) != len(values):
        raise ValueError(f"save_csv_dir: {len(times)} time arrays for {len(values)} demos")
    root = Path(path)
    width = max(3, len(str(len(values) - 1)))
    names = [f"{prefix}{i:0{width}d}.csv" for i in range(len(values))]
    if root.is_dir():
        others = sorted(p.name for p in root.iterdir()
                        if p.suffix.lower() == ".csv" and p.name not in names)
        if others:
            shown = ", ".join(repr(n) for n in others[:5]) + (" ..." if len(others) > 5 else "")
            raise ValueError(
                f"save_csv_dir: {str(root)!r} already holds {len(others)} other CSV file(s) "
                f"({shown}); they would be loaded as extra demos. Save into an empty (or new) "
                "directory, or remove them first")
    root.mkdir(parents=True, exist_ok=True)
    out = []
    for name, t, y in zip(names, times, values):
        text = _csv_text(time_column, dof_names, np.asarray(t), np.asarray(y))
        file = root / name

        def write(tmp: str, text: str = text) -> None:
            with open(tmp, "w", encoding="utf-8", newline="") as f:
                f.write(text)

        atomic_write(file, write)
        out.append(file)
    return out
