"""Intra-op threads chosen by problem size in the hot paths (EM, conditioning).

Small tensor operations gain nothing from several intra-op threads and, on a small or
loaded CPU, lose a lot: on the project's shared 2-core machine one conditioning query took
1.1 ms with one thread and 32 ms with two, a 48-demo EM fit 31 ms and 50-900 ms (see
``bench/bench_core.py``). :func:`threads_for` runs a block on one thread when its work is
below :data:`SMALL_WORK` multiply-adds and leaves the setting alone otherwise.

The one setting: ``torchpromp.core.threads.SMALL_WORK`` (read at every call). Set it to 0
to never change the thread count, or to ``float("inf")`` to always run the library on one
intra-op thread (the best choice on a loaded machine). ``torch.set_num_threads`` is
process-wide: the block's thread count is restored afterwards.
"""

from __future__ import annotations

import functools
from contextlib import contextmanager

import numpy as np
import torch

__all__ = ["SMALL_WORK", "num_threads", "numel", "sized_threads", "threads_for"]

#: problems with fewer multiply-adds than this run on one intra-op thread
SMALL_WORK = 5e7


@contextmanager
def num_threads(n: int | None):
    """Run a block with ``torch.set_num_threads(n)`` (restored after).

    Many small tensor ops run faster on one thread than on two on a small or loaded CPU.

    Args:
        n: the number of intra-op threads; None or 0 leaves the setting unchanged.

    Yields:
        None.
    """
    old = torch.get_num_threads()
    if not n or int(n) == old:
        yield
        return
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(old)


@contextmanager
def threads_for(work: float):
    """Run a block on one intra-op thread if ``work < SMALL_WORK`` (restored after).

    Args:
        work: an estimate of the block's multiply-adds.

    Yields:
        None.
    """
    with num_threads(1 if work < SMALL_WORK else None):
        yield


def sized_threads(work):
    """Decorator: run the function under :func:`threads_for` with ``work(*args, **kw)``.

    Args:
        work: callable with the function's arguments returning its multiply-adds estimate.

    Returns:
        the decorator.
    """
    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            with threads_for(work(*args, **kwargs)):
                return fn(*args, **kwargs)
        return wrapper
    return decorate


def numel(x) -> int:
    """Number of entries of a tensor, array, nested list or scalar (1 for None)."""
    return x.numel() if isinstance(x, torch.Tensor) else int(np.size(x))
