"""Broadcasting of shapes without torch's symbolic-shape machinery.

``torch.broadcast_shapes`` imports ``torch.fx.experimental.symbolic_shapes`` (and sympy) on
its first call in a process, ~0.7 s: the first conditioning of a process, the first update
of a live stream, paid it. The same rule is computed here by numpy.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["broadcast_shapes"]


def broadcast_shapes(*shapes) -> torch.Size:
    """The broadcast of shapes, as ``torch.broadcast_shapes``.

    Args:
        *shapes: tuples (or ``torch.Size``) of non-negative ints.

    Returns:
        ``torch.Size``.

    Raises:
        RuntimeError: the shapes do not broadcast (as ``torch.broadcast_shapes``).
    """
    try:
        return torch.Size(np.broadcast_shapes(*(tuple(int(d) for d in s) for s in shapes)))
    except ValueError as err:
        raise RuntimeError(f"shape mismatch: {err}") from None
