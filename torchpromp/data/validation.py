"""Argument checks shared by :class:`~torchpromp.data.Demonstrations` and its loaders.

Every function names the offending argument in its error message.
"""

from __future__ import annotations

import math
import numbers
import unicodedata
import warnings
from collections.abc import Sequence

import numpy as np
import torch

from ..core.observation_inputs import check_has_values

__all__ = ["as_float64", "as_float_tensor", "as_labels", "check_bool", "check_integer", "check_number",
           "dof_difference", "labels_by_name", "resolve_dofs", "task_labels"]


def check_integer(name: str, value, lower: int | None = None) -> int:
    """An integer argument: never a bool, a string, or a float with a fraction.

    Args:
        name: the argument's name, used in the error message.
        value: an int, numpy integer or integral float (``3.0``).
        lower: smallest allowed value (None: no bound).

    Returns:
        ``int(value)``.

    Raises:
        TypeError: a bool, a string, a float with a fractional part or another type.
        ValueError: below ``lower``.
    """
    if isinstance(value, torch.Tensor) and value.ndim == 0 and \
            value.dtype != torch.bool:
        value = value.item()
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if not isinstance(value, numbers.Integral) and \
            not (math.isfinite(float(value)) and float(value).is_integer()):
        raise TypeError(f"{name} must be an integer, got {value!r} (it is never rounded)")
    if lower is not None and int(value) < lower:
        raise ValueError(f"{name} must be >= {lower}, got {int(value)}")
    return int(value)


def check_number(name: str, value, lower: float = -math.inf, upper: float = math.inf,
                 lower_open: bool = False, upper_open: bool = False) -> float:
    """A finite real argument in ``[lower, upper]`` (``(`` / ``)`` where open).

    Args:
        name: the argument's name, used in the error message.
        value: an int, float or numpy number (never a bool or a string).
        lower: smallest allowed value.
        upper: largest allowed value.
        lower_open: exclude ``lower`` itself.
        upper_open: exclude ``upper`` itself.

    Returns:
        ``float(value)``.

    Raises:
        TypeError: a bool, a string or another non-number.
        ValueError: NaN, inf or outside the interval.
    """
    if isinstance(value, torch.Tensor) and value.ndim == 0 and \
            value.dtype != torch.bool:
        value = value.item()
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a number, got {value!r}")
    v = float(value)
    lo_ok = v > lower if lower_open else v >= lower
    hi_ok = v < upper if upper_open else v <= upper
    if not (math.isfinite(v) and lo_ok and hi_ok):
        interval = f"{'(' if lower_open else '['}{lower:g}, {upper:g}{')' if upper_open else ']'}"
        raise ValueError(f"{name} must be a finite number in {interval}, got {value!r}")
    return v


def check_bool(name: str, value) -> bool:
    """A boolean flag (``True``/``False``, numpy bools): a string such as ``"no"`` or a
    number is an error, never truthiness.

    Args:
        name: the argument's name, used in the error message.
        value: the flag.

    Returns:
        ``bool(value)``.

    Raises:
        TypeError: not a boolean.
    """
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def as_float_tensor(x, what: str) -> torch.Tensor:
    """A float64 CPU copy of an array-like (the caller's data is never shared or modified).

    Numpy views with negative strides (``a[::-1]``), non-contiguous views, integer arrays
    and nested lists are accepted (copied).

    Args:
        x: tensor, ndarray or nested sequence of numbers, any shape.
        what: the argument's name, used in the error message.

    Returns:
        float64 CPU tensor of the same shape, contiguous, not sharing memory with ``x``.

    Raises:
        TypeError: ``x`` cannot be converted to a float array (or is a meta tensor).
    """
    check_has_values(x, what)
    if isinstance(x, torch.Tensor):
        return x.detach().to(dtype=torch.float64, device="cpu").clone()
    try:
        arr = np.array(x, dtype=np.float64, copy=True, order="C")  # also fixes negative strides
    except (TypeError, ValueError) as err:
        raise TypeError(f"{what}: cannot convert to a float array ({err})") from None
    return torch.from_numpy(arr)


def as_float64(x, what: str) -> torch.Tensor:
    """``x`` as float64: a tensor keeps its device and autograd graph (``x.to``), other
    array-likes are copied as in :func:`as_float_tensor`.

    Args:
        x: tensor, ndarray or nested sequence of numbers, any shape.
        what: the argument's name, used in the error message.

    Returns:
        float64 tensor of the same shape.

    Raises:
        TypeError: ``x`` cannot be converted to a float array.
    """
    return x.to(torch.float64) if isinstance(x, torch.Tensor) else as_float_tensor(x, what)


def as_labels(labels, n: int, what: str = "labels") -> torch.Tensor:
    """Integer task labels as a long tensor.

    Args:
        labels: ``(n,)`` integers (ints, integer arrays/tensors, or floats with integral
            values such as ``1.0``); views with negative strides are accepted.
        n: the expected number of labels (one per demo).
        what: the argument's name, used in error messages.

    Returns:
        ``(n,)`` long tensor.

    Raises:
        TypeError: labels are not numbers (e.g. strings) or are booleans.
        ValueError: wrong count, non-finite or negative values, or floats with a
            fractional part (they are never truncated).
    """
    if isinstance(labels, torch.Tensor):
        arr = labels.detach().cpu().numpy()
    else:
        arr = np.array(labels, copy=True)
    arr = arr.reshape(-1)
    if arr.dtype == np.bool_:
        raise TypeError(f"{what}: expected integer labels, got booleans")
    if arr.dtype.kind in "iu":
        out = torch.from_numpy(arr.astype(np.int64, copy=True))
    elif arr.dtype.kind == "f":
        if not np.isfinite(arr).all():
            i = int(np.flatnonzero(~np.isfinite(arr))[0])
            raise ValueError(f"{what}: non-finite label {float(arr[i])!r} at position {i}")
        frac = arr != np.round(arr)
        if frac.any():
            i = int(np.flatnonzero(frac)[0])
            raise ValueError(f"{what}: label {float(arr[i])!r} at position {i} is not an integer "
                             "(labels are task indices; they are not rounded or truncated)")
        out = torch.from_numpy(arr.astype(np.int64))
    else:
        raise TypeError(f"{what}: expected integer labels, got dtype {arr.dtype}")
    if out.shape[0] != n:
        raise ValueError(f"{what}: {out.shape[0]} labels for {n} demos")
    if bool((out < 0).any()):
        i = int((out < 0).nonzero()[0, 0])
        raise ValueError(f"{what}: label {int(out[i])} at position {i} is negative (labels are "
                         "task indices 0, 1, ...)")
    return out


def task_labels(labels, n: int, names=None) -> tuple[torch.Tensor, list[str] | None]:
    """Task labels as integers and, where the tasks are named, their names.

    Args:
        labels: ``(n,)`` integer labels (see :func:`as_labels`), or n task names
            (strings, e.g. ``"plate"``).
        n: the expected number of labels (one per demo).
        names: the task names that integer labels index, or that string labels must be
            among; default None: the sorted distinct names of string labels (none for
            integer labels).

    Returns:
        ``(n,)`` long tensor of labels and the list of names (or None).

    Raises:
        TypeError: names and integers mixed, or names that are not strings.
        ValueError: as :func:`as_labels`; a name not in ``names``; an integer label with no
            name; duplicated names.
    """
    if isinstance(labels, str):
        raise TypeError(f"labels: expected one label per demo, got the string {labels!r}")
    if not isinstance(labels, (torch.Tensor, np.ndarray)) and hasattr(labels, "__iter__"):
        labels = list(labels)                         # (a config's ListConfig too)
    seq = list(labels) if isinstance(labels, (list, np.ndarray)) else []
    strings = [isinstance(v, (str, np.str_)) for v in seq]
    if names is not None:
        if not isinstance(names, str) and hasattr(names, "__iter__"):
            names = list(names)                       # (a generator is read once)
        if isinstance(names, str) or not all(isinstance(s, (str, np.str_)) for s in names):
            raise TypeError(f"label_names: expected a list of task names, got {names!r}")
        names = [str(s) for s in names]
        if len(set(names)) != len(names):
            raise ValueError(f"label_names: duplicated names in {names}")
    if strings and all(strings):
        names = sorted({str(v) for v in labels}) if names is None else names
        unknown = [str(v) for v in labels if str(v) not in names]
        if unknown:
            raise ValueError(f"labels: task {unknown[0]!r} is not among label_names {names}")
        labels = [names.index(str(v)) for v in labels]
    elif any(strings):
        few = not strings[0] if 2 * sum(strings) == len(strings) else \
            2 * sum(strings) < len(strings)
        i = strings.index(few)                   # the first of the kind there are fewer of
        raise TypeError(f"labels: task names and integers mixed (position {i}: "
                        f"{seq[i]!r}); give all as names or all as integers")
    out = as_labels(labels, n)
    if names is not None:
        _warn_look_alike(names)
    if names is not None and bool((out >= len(names)).any()):
        raise ValueError(f"labels: label {int(out.max())} has no name among the "
                         f"{len(names)} label_names {names}")
    return out, names


def _warn_look_alike(names: list[str]) -> None:
    """Warn of task names that differ only in case, surrounding spaces or Unicode form
    (``"plate"``, ``"Plate "``): typed by hand in a CSV, they are two tasks here."""
    seen: dict = {}
    for name in names:
        key = unicodedata.normalize("NFC", name).strip().casefold()
        if key in seen:
            warnings.warn(f"labels: the task names {seen[key]!r} and {name!r} differ only in "
                          "case, spaces or Unicode form; they are two tasks", stacklevel=3)
            return
        seen[key] = name


def labels_by_name(train, test) -> bool:
    """Whether the labels of two sets of demonstrations are compared by task name (both
    name their tasks: their indices may differ where one set lacks a task) or by index.

    Args:
        train: :class:`~torchpromp.data.Demonstrations` (or None).
        test: :class:`~torchpromp.data.Demonstrations`.

    Returns:
        True when both have ``label_names``.

    Raises:
        ValueError: both are labelled and only one names its tasks (an index of one set
            cannot be told to be a task of the other).
    """
    if train is None or train.labels is None or test.labels is None:
        return False
    if (train.label_names is None) != (test.label_names is None):
        named, numbered = ("training", "test") if test.label_names is None else \
            ("test", "training")
        raise ValueError(f"labels: the {named} demos name their tasks "
                         f"({(train.label_names or test.label_names)}) and the {numbered} "
                         "demos number them: give both sets task names as labels")
    return train.label_names is not None


def _as_index(d, what: str) -> int:
    if isinstance(d, (bool, np.bool_)) or (isinstance(d, torch.Tensor) and d.dtype == torch.bool):
        raise TypeError(f"{what}: expected DoF names or integer indices, got the boolean {d!r}")
    if isinstance(d, torch.Tensor) and d.ndim == 0:
        d = d.item()
    if isinstance(d, numbers.Integral):
        return int(d)
    if isinstance(d, numbers.Real):
        if float(d).is_integer():
            return int(d)
        raise ValueError(f"{what}: DoF index {d!r} is not an integer")
    raise TypeError(f"{what}: expected DoF names or integer indices, got {type(d).__name__} "
                    f"{d!r}")


def resolve_dofs(dofs, dof_names: Sequence[str], what: str = "dofs") -> list[int]:
    """Turn DoF names or indices into a list of indices.

    Args:
        dofs: an int, a str, or a sequence (list, tuple, array, tensor) of ints / names;
            negative indices count from the end. Integral floats (``1.0``) are accepted.
        dof_names: the D names of the model's or data set's DoFs.
        what: the argument's name, used in error messages (e.g. ``"observed"``).

    Returns:
        list of indices in ``range(D)``.

    Raises:
        TypeError: a boolean (``observed=True``), ``None`` or another non-index entry.
        ValueError: an unknown name, an index out of range, a fractional index
            (``[1.7]``) or a repeated DoF.
    """
    if isinstance(dofs, (bool, np.bool_)):
        raise TypeError(f"{what}: expected DoF names or integer indices, got the boolean "
                        f"{dofs!r}")
    if isinstance(dofs, (str, numbers.Number)):
        dofs = [dofs]
    elif isinstance(dofs, (torch.Tensor, np.ndarray)):
        dofs = dofs.reshape(-1).tolist()
    elif dofs is None or not isinstance(dofs, (Sequence, set, frozenset)) and \
            not hasattr(dofs, "__iter__"):
        raise TypeError(f"{what}: expected DoF names or integer indices, got "
                        f"{type(dofs).__name__}")
    dofs = list(dofs)
    out = []
    names = list(dof_names)
    D = len(names)
    for d in dofs:
        if isinstance(d, str):
            if d not in names:
                raise ValueError(f"{what}: unknown DoF name {d!r}; known DoFs: {names}")
            out.append(names.index(d))
        else:
            i = _as_index(d, what)
            if not -D <= i < D:
                raise ValueError(f"{what}: DoF index {i} out of range for {D} DoFs")
            out.append(i % D)
    if len(set(out)) != len(out):
        raise ValueError(f"{what}: repeated DoF in {dofs}")
    return out


def dof_difference(have, want, have_name: str = "the data", want_name: str = "the model") -> str:
    """What differs between two lists of DoF names, in words (for error messages).

    Args:
        have: the DoF names found (e.g. the data's).
        want: the DoF names expected (e.g. the model's).
        have_name: what ``have`` belongs to.
        want_name: what ``want`` belongs to.

    Returns:
        e.g. ``"the data has 'frame_id' that the model lacks"``, ``"the data lacks
        'robot_q7'"``, or ``"the same names in another order (first at position 3: 'b' for
        'a')"``.
    """
    have, want = [str(n) for n in have], [str(n) for n in want]
    extra = [n for n in have if n not in want]
    lacks = [n for n in want if n not in have]

    def few(names):
        return ", ".join(repr(n) for n in names[:5]) + (f" and {len(names) - 5} more"
                                                       if len(names) > 5 else "")

    parts = []
    if extra:
        parts.append(f"{have_name} has {few(extra)} that {want_name} lacks")
    if lacks:
        parts.append(f"{have_name} lacks {few(lacks)}")
    if not parts:
        pos = next((i for i, (a, b) in enumerate(zip(have, want)) if a != b), None)
        if pos is None:
            return "the same names"
        return (f"the same names in another order (first at position {pos}: "
                f"{have[pos]!r} for {want[pos]!r})")
    return "; ".join(parts)
