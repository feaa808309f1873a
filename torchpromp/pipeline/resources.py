"""Resource settings shared by the batched evaluations: the memory budget of one batched
call and a scoped ``torch.set_num_threads``.

The library's hot paths (EM, ``condition``, ``trajectory``) already run small problems on
one intra-op thread (:mod:`torchpromp.core.threads`, setting ``SMALL_WORK``);
:func:`num_threads` fixes the count for a whole block (e.g. 1 on a loaded machine)."""

from __future__ import annotations

from contextlib import contextmanager

import torch

__all__ = ["MAX_BYTES", "num_threads"]

#: Memory budget [bytes] of the largest intermediate of one batched call (conditioning, EM).
MAX_BYTES = 256 * 2 ** 20


@contextmanager
def num_threads(n: int | None):
    """Run a block with ``torch.set_num_threads(n)`` (restored after).

    These evaluations are many small tensor ops; on a small or loaded CPU one thread can be
    several times faster than two.

    Args:
        n: the number of intra-op threads; None or 0 leaves the setting unchanged.

    Yields:
        None.
    """
    old = torch.get_num_threads()
    if n:
        torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(old)
