"""Resource settings shared by the batched evaluations: the memory budget of one batched
call, a scoped ``torch.set_num_threads`` and independent jobs run in threads.

The library's hot paths (EM, ``condition``, ``trajectory``) already run small problems on
one intra-op thread (:mod:`torchpromp.core.threads`, setting ``SMALL_WORK``), whose
:func:`~torchpromp.core.threads.num_threads` fixes the count for a whole block (e.g. 1 on a
loaded machine)."""

from __future__ import annotations

import os
import warnings
from concurrent.futures import ThreadPoolExecutor

from torchpromp.core.threads import num_threads

__all__ = ["MAX_BYTES", "n_jobs_for", "thread_map"]

#: Memory budget [bytes] of the largest intermediate of one batched call (conditioning, EM).
MAX_BYTES = 256 * 2 ** 20


def n_jobs_for(n_jobs, n_tasks: int) -> int:
    """The number of parallel jobs for ``n_tasks`` independent tasks (scikit-learn's
    convention).

    Args:
        n_jobs: None or 1 (one job), an int > 1, or -1 (one per CPU this process may use).
        n_tasks: the number of tasks (no more jobs than tasks).

    Returns:
        an int in ``[1, max(n_tasks, 1)]``.

    Raises:
        TypeError: ``n_jobs`` is not None or an int.
        ValueError: ``n_jobs`` is 0 or below -1.
    """
    if n_jobs is None:
        return 1
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, int):
        raise TypeError(f"n_jobs must be None or an int, got {type(n_jobs).__name__}")
    if n_jobs == -1:
        n_jobs = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
            os.cpu_count() or 1)
    elif n_jobs < 1:
        raise ValueError(f"n_jobs must be >= 1 or -1 (every CPU), got {n_jobs}")
    return max(1, min(int(n_jobs), int(n_tasks)))


def thread_map(fn, items, n_jobs: int) -> list:
    """``[fn(x) for x in items]``, in ``n_jobs`` threads when ``n_jobs > 1``.

    PyTorch releases the GIL inside its operators, so independent jobs of medium-sized
    tensor work (the K values of a cross-validation) run on several cores at once. While
    the jobs run, torch's intra-op threads are set to 1 (the jobs use the cores, not the
    operators; restored after), so the results equal a serial run at one intra-op thread
    bit for bit, and the library's size-dependent thread switch
    (:mod:`torchpromp.core.threads`) leaves the process-wide setting alone. The warning
    filters are restored after the jobs (``warnings.catch_warnings`` is process-wide in
    Python < 3.14, so jobs that suppress a warning could otherwise leave it suppressed).
    Items are submitted in the given order: put the longest first.

    Args:
        fn: a function of one item.
        items: the items.
        n_jobs: the number of threads (:func:`n_jobs_for`).

    Returns:
        the results, in the order of ``items``; the first exception of a job is raised.
    """
    items = list(items)
    if n_jobs <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    with num_threads(1), warnings.catch_warnings(), \
            ThreadPoolExecutor(max_workers=n_jobs) as pool:
        return list(pool.map(fn, items))
