"""Progress bars (``tqdm``) for the long loops of the library: EM iterations, LOOCV folds,
the paper's experiments, the alignment optimizations.

A leaf module (standard library only, ``tqdm`` imported lazily) so that every layer may use
it; :mod:`torchpromp.pipeline.progress` re-exports it under its historical name.

A bar is shown on process rank 0 only, immediately when stderr is a terminal and otherwise
(logs, CI, pytest) only once the work has lasted :data:`DELAY_SECONDS`, with rare updates.
``enabled=False`` turns one bar off, :func:`set_progress` (``progress=false`` on the command
line of ``train.py``/``evaluate.py``) every bar of the process; without ``tqdm`` installed
(it is in the ``train`` extra) the bar is a silent no-op.
"""

from __future__ import annotations

import functools
import math
import os
import sys
from contextlib import contextmanager

__all__ = ["DELAY_SECONDS", "NullBar", "process_rank", "progress_bar", "progress_enabled",
           "progress_switch", "set_progress"]

#: Without a terminal, a bar appears only after this many seconds of work.
DELAY_SECONDS = 5.0

_ENABLED = {"on": True}


def set_progress(enabled: bool) -> None:
    """Switch every progress bar of this process on or off (the CLI's ``progress=``).

    Args:
        enabled: False: :func:`progress_bar` returns a :class:`NullBar` whatever its
            ``enabled`` argument.
    """
    if not isinstance(enabled, bool):
        raise TypeError(f"set_progress: enabled must be a bool, got {enabled!r}")
    _ENABLED["on"] = enabled


def progress_enabled() -> bool:
    """Whether progress bars are switched on for this process (see :func:`set_progress`)."""
    return _ENABLED["on"]


@contextmanager
def progress_switch(enabled: bool):
    """:func:`set_progress` for the duration of a ``with`` block (restored after).

    Args:
        enabled: the switch inside the block.
    """
    previous = _ENABLED["on"]
    set_progress(enabled)
    try:
        yield
    finally:
        _ENABLED["on"] = previous


class NullBar:
    """A do-nothing stand-in with the part of the ``tqdm`` interface used here."""

    def __init__(self, total: int | None = None):
        self.total, self.n = total, 0

    def update(self, n: int = 1) -> None:
        """Advance the counter by ``n`` (nothing is drawn)."""
        self.n += n

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        """Ignored."""

    def refresh(self) -> None:
        """Ignored."""

    def close(self) -> None:
        """Ignored."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def process_rank() -> int:
    """Global rank of this process from the usual launcher variables (``RANK``,
    ``GLOBAL_RANK``, ``LOCAL_RANK``); 0 when none is set."""
    for var in ("RANK", "GLOBAL_RANK", "LOCAL_RANK"):
        v = os.environ.get(var)
        if v is not None and v.strip().lstrip("-").isdigit():
            return int(v)
    return 0


def progress_bar(total: int | None, desc: str, enabled: bool = True, rank: int | None = None,
                 unit: str = "it", delay: float | None = None):
    """A ``tqdm`` bar on stderr, or a :class:`NullBar`.

    Args:
        total: number of steps (None: unknown).
        desc: the bar's label.
        enabled: False returns a :class:`NullBar` (so does :func:`set_progress` (False)).
        rank: process rank; only rank 0 draws (default :func:`process_rank`).
        unit: the step's unit shown by ``tqdm``.
        delay: seconds before the bar appears; default 0 on a terminal, else
            :data:`DELAY_SECONDS`.

    Returns:
        an object with ``update(n)``, ``set_postfix_str(s)``, ``total``, ``n``, ``close()``
        (a context manager).
    """
    rank = process_rank() if rank is None else int(rank)
    if not enabled or not _ENABLED["on"] or rank != 0:
        return NullBar(total)
    try:
        from tqdm import tqdm
    except ImportError:
        return NullBar(total)
    tty = bool(getattr(sys.stderr, "isatty", lambda: False)())
    if delay is None:
        delay = 0.0 if tty else DELAY_SECONDS
    return _line_ending_bar(tqdm)(total=total, desc=desc, unit=unit, file=sys.stderr,
                                  delay=float(delay), mininterval=0.1 if tty else 5.0,
                                  dynamic_ncols=tty, leave=True)


@functools.cache
def _line_ending_bar(tqdm):
    """``tqdm`` whose ``close`` ends the line whenever the bar was drawn: tqdm counts only
    the draws of ``update`` as shown, so a bar drawn by ``refresh`` / ``set_postfix_str``
    alone (a new postfix, the next update throttled) was left without its final state or
    newline, and the next log record was written on its line; and ``refresh`` drew before
    the bar's delay."""
    class LineEndingBar(tqdm):
        def refresh(self, *args, **kwargs):
            if self._time() < getattr(self, "start_t", -math.inf) + self.delay:
                return False                           # not shown yet: keep to the delay
            drawn = super().refresh(*args, **kwargs)
            if hasattr(self, "last_print_t"):       # (set by tqdm after its first draw)
                self.last_print_t = max(self.last_print_t, self._time())
            return drawn

    return LineEndingBar
