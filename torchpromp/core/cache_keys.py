"""Keys of the library's caches of tensors derived from other tensors (basis rows of a
phase tensor, index tensors of a DoF list, gathered prior blocks).

A cache entry is valid while its source tensor is the same object and unmodified: torch
counts in-place modifications of a tensor in its version counter. Tensors made under
``torch.inference_mode()`` have no such counter; :func:`version` then returns a key that
equals nothing, so their entries are never reused (inference mode works, uncached), and
:func:`may_cache` says not to store what is computed there.
"""

from __future__ import annotations

import torch

__all__ = ["may_cache", "version"]


def version(t: torch.Tensor):
    """The in-place modification counter of ``t`` (an int), or, for an inference tensor,
    a new object equal to nothing (no cache entry of it ever matches).

    Args:
        t: any tensor.
    """
    if t.is_inference():
        return object()
    return t._version


def may_cache() -> bool:
    """Whether results computed now may be stored for later calls (not under
    ``torch.inference_mode()``: its tensors cannot enter autograd afterwards)."""
    return not torch.is_inference_mode_enabled()
