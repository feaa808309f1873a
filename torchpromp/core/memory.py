"""What an allocation may cost: the machine's physical memory, and a refusal, before
anything is allocated, of a tensor that cannot fit."""

from __future__ import annotations

import math
import os

__all__ = ["check_fits", "physical_memory"]


def physical_memory() -> float:
    """This machine's physical memory [bytes] (inf where the OS does not say)."""
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return math.inf


def check_fits(shape, element_size: int, what: str, hint: str, copies: int = 1) -> None:
    """Raise ``MemoryError`` when a tensor of ``shape`` would exceed physical memory.

    Args:
        shape: the tensor's shape (a sequence of ints).
        element_size: bytes per entry.
        what: the tensor's name in the message.
        hint: what to do instead, appended to the message.
        copies: how many tensors of that size its computation holds at once.
    """
    nbytes = math.prod(int(n) for n in shape) * int(element_size) * int(copies)
    if nbytes > physical_memory():
        raise MemoryError(f"{what} of shape {tuple(int(n) for n in shape)} would take "
                          f"{'' if copies == 1 else f'{copies} x '}"
                          f"{nbytes / copies / 2**30:.3g} GiB, more than this machine's "
                          f"{physical_memory() / 2**30:.3g} GiB; {hint}")
