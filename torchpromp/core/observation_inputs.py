"""Observed inputs as checked tensors: values and phases converted once, with errors that
name the argument (not numbers, booleans or complex numbers, NaN or out-of-range phases,
values whose square overflows).
"""

from __future__ import annotations

import numpy as np
import torch

from .basis import PHASE_TOL, check_phase

__all__ = ["as_phase", "as_tensor", "check_has_values", "max_magnitude", "phase_in_range"]


def max_magnitude(dtype: torch.dtype = torch.float64) -> float:
    """The largest ``|value|`` an observation or a demo may hold in ``dtype``: larger
    values overflow when squared (eq. 18; alignment costs and standard deviations).

    Args:
        dtype: a floating torch dtype.

    Returns:
        ``sqrt(finfo(dtype).max) / 16``.
    """
    return float(torch.finfo(dtype).max) ** 0.5 / 16


def _non_real(x) -> str | None:
    """``"boolean"`` or ``"complex"`` for such a number, tensor or array, else None."""
    if isinstance(x, bool):
        return "boolean"
    if isinstance(x, complex):
        return "complex"
    if isinstance(x, torch.Tensor):
        return "boolean" if x.dtype == torch.bool else "complex" if x.is_complex() else None
    if isinstance(x, np.ndarray):
        return {"b": "boolean", "c": "complex"}.get(x.dtype.kind)
    if isinstance(x, (list, tuple)):
        try:
            return {"b": "boolean", "c": "complex"}.get(np.asarray(x).dtype.kind)
        except (TypeError, ValueError, RuntimeError):
            return None             # ragged, not numbers, tensors with grad: as_tensor decides
    return None


def check_has_values(x, what: str) -> None:
    """Refuse a tensor on the meta device (it keeps shapes only), naming the argument.

    Args:
        x: anything; only a meta tensor is refused.
        what: the argument's name, used in the error message.

    Raises:
        TypeError: ``x`` is a tensor on the meta device.
    """
    if isinstance(x, torch.Tensor) and x.is_meta:
        raise TypeError(f"{what}: a tensor on the meta device holds no values (shapes "
                        "only); give the data on 'cpu' or 'cuda'")


def as_tensor(x, dtype, device, what: str) -> torch.Tensor:
    """``torch.as_tensor(x, dtype, device)`` that also takes numpy views with negative
    strides (``a[::-1]``, copied) and names the argument when ``x`` is not numeric.

    Args:
        x: tensor, ndarray, number or nested sequence of numbers, any shape.
        dtype: the tensor's dtype.
        device: the tensor's device.
        what: the argument's name, used in the error message.

    Returns:
        a tensor of ``x``'s shape (sharing memory with ``x`` where torch can).

    Raises:
        TypeError: ``x`` cannot be converted to a numeric tensor, holds booleans or
            complex numbers (almost always a mask or a result passed by mistake), or is a
            meta tensor (no values).
    """
    kind = _non_real(x)
    if kind:
        raise TypeError(f"{what}: got {kind} values; give real numbers")
    check_has_values(x, what)
    if isinstance(x, np.ndarray) and any(st < 0 for st in x.strides):
        x = x.copy(order="C")
    try:
        return torch.as_tensor(x, dtype=dtype, device=device)
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(f"{what}: cannot convert {type(x).__name__} to a {dtype} tensor "
                        f"({str(err).splitlines()[0]})") from None


def phase_in_range(z: torch.Tensor) -> bool:
    """Whether every phase is a number in [0, 1] (tolerance ``PHASE_TOL``): one pass.

    The cheap check of the common case; callers run the full checks (which name the
    problem) only when this is False.

    Args:
        z: ``(...)`` phases (NaN and inf make it False).

    Returns:
        True when ``z`` is empty or all its entries are finite and in range.
    """
    if z.numel() == 0:
        return True
    z = z.detach()                         # a check: no graph, no autograd warning
    if z.numel() == 1:                     # one phase: one read, no reduction
        v = float(z)
        return -PHASE_TOL <= v <= 1 + PHASE_TOL
    lo, hi = torch.aminmax(z)              # NaN propagates, inf is out of range
    lo, hi = float(lo), float(hi)
    return lo >= -PHASE_TOL and hi <= 1 + PHASE_TOL


def as_phase(phase, dtype, device, what: str = "phase") -> torch.Tensor:
    """Observation phases as a tensor ``(..., n)``, checked: finite, in [0, 1], no NaN.

    Args:
        phase: ``(..., n)`` phases (tensor, ndarray, number or nested sequence).
        dtype: the tensor's dtype.
        device: the tensor's device.
        what: the argument's name, used in error messages.

    Returns:
        ``(..., n)`` phases (a 0-d phase becomes ``(1,)``).

    Raises:
        ValueError: NaN, inf or a phase outside [0, 1].
    """
    z = as_tensor(phase, dtype, device, what)
    if z.ndim == 0:
        z = z[None]
    if phase_in_range(z):
        return z
    if bool(torch.isnan(z).any()):
        idx = torch.isnan(z).nonzero()[0].tolist()
        raise ValueError(f"{what}: contains NaN at index {idx} (phases are numbers in [0, 1]; "
                         "mark a missing observation with NaN in values, not in phase)")
    check_phase(z, what)
    return z
