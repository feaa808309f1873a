"""Checks of the constructor arguments of :class:`~torchpromp.InteractionProMP`: strict
types (a float with a fraction, a bool or a string is an error, never coerced)."""

from __future__ import annotations

import math

import numpy as np
import torch

from ..data.validation import check_integer, check_number, task_labels

__all__ = ["STRING_OPTIONS", "check_auto_or_number", "check_integer", "check_labels",
           "check_number", "check_seed"]


def check_seed(name: str, value) -> int | None:
    """A seed: None or an integer >= 0 (never a bool or a float with a fraction).

    Args:
        name: the argument's name, used in the message.
        value: the seed.

    Returns:
        None or the seed as an int.
    """
    return None if value is None else check_integer(name, value, 0)


#: the strings each argument accepts besides a number (default: only ``"auto"``);
#: ``reg_covar`` also takes the analytic shrinkage estimators
#: (:mod:`torchpromp.core.analytic_shrinkage`)
STRING_OPTIONS = {"reg_covar": ("auto", "ledoit_wolf", "oas")}


def check_auto_or_number(name: str, value, upper: float = math.inf, positive: bool = False):
    """``"auto"`` (or another of ``STRING_OPTIONS[name]``) or a finite number in [0, upper]
    (in (0, upper] when ``positive``).

    Args:
        name: the argument's name (the key of ``STRING_OPTIONS``; used in the messages).
        value: the string or number given.
        upper: the largest number allowed (default unbounded).
        positive: refuse 0 as well.

    Returns:
        the string, or the number as a float.

    Raises:
        ValueError: another string, or a number out of range.
        TypeError: neither a string nor a number (a bool is neither).
    """
    options = STRING_OPTIONS.get(name, ("auto",))
    what = " or ".join(repr(o) for o in options)
    if isinstance(value, str):
        if value not in options:
            raise ValueError(f"{name} must be {what} or a number, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating,
                                                         np.integer)):
        raise TypeError(f"{name} must be {what} or a number, got {value!r}")
    v = float(value)
    if positive and not (math.isfinite(v) and 0 < v <= upper):
        raise ValueError(f"{name} must be {what} or a finite number > 0, got {value!r}")
    if not (math.isfinite(v) and 0 <= v <= upper):
        raise ValueError(f"{name} must be a finite number in [0, {upper}], got {value!r}")
    return v


def check_labels(labels, demos, n_components: int, has_init: bool = False):
    """``fit``'s ``labels`` (EM's start), checked, as an ``(M,)`` long tensor and the
    task names where the labels have them.

    Named tasks (string labels, or ``labels=True`` on demos with ``label_names``) are
    numbered among the tasks present, in the names' order: a subset that lacks a task
    fits its K present tasks.

    Args:
        labels: None / False (k-means), True (``demos.labels``), M task names
            (``demos.label_names``, where set, must hold them), or ``(M,)`` integers in
            ``[0, n_components)`` with every component present.
        demos: the M demonstrations to fit.
        n_components: K.
        has_init: whether ``weights_init`` / ``means_init`` / ``covariances_init`` are
            given (another start: then labels are refused).

    Returns:
        ``((M,) long tensor, K names or None)``, or ``(None, None)``.
    """
    if isinstance(labels, (bool, np.bool_)) or (isinstance(labels, torch.Tensor) and
                                                labels.dtype == torch.bool and labels.ndim == 0):
        labels = bool(labels)
    if labels is None or labels is False:
        return None, None
    if has_init:
        raise ValueError("labels and weights_init / means_init / covariances_init are two "
                         "starts of EM: give one of them")
    names = None
    if labels is True:
        if demos.labels is None:
            raise ValueError("fit(labels=True): these demonstrations have no labels "
                             "(Demonstrations(..., labels=...), data.labels)")
        labels, names = demos.labels, demos.label_names
    if not isinstance(labels, (torch.Tensor, str)) and hasattr(labels, "__iter__"):
        labels = list(labels)
        if any(isinstance(v, (str, np.str_)) for v in labels):    # task names
            if len(labels) != len(demos):
                raise ValueError(f"labels: {len(labels)} labels for {len(demos)} demos")
            labels, names = task_labels(labels, len(demos), demos.label_names)
    try:
        lab = torch.as_tensor(labels)
    except (TypeError, ValueError, RuntimeError):
        raise TypeError(f"labels: integers in [0, {n_components}) or task names expected, "
                        f"got {type(labels).__name__} {labels!r:.80}") from None
    if lab.dtype == torch.bool or lab.is_complex() or lab.dtype.is_floating_point and \
            not bool((torch.isfinite(lab) & (lab == lab.round())).all()):
        raise TypeError(f"labels: integers in [0, {n_components}) expected, got "
                        f"{lab.dtype} values")
    if lab.ndim != 1:
        raise ValueError(f"labels: one label per demo, shape ({len(demos)},), got "
                         f"{tuple(lab.shape)}")
    lab = lab.long()
    if lab.shape[0] != len(demos):
        raise ValueError(f"labels: {lab.shape[0]} labels for {len(demos)} demos")
    if names is not None:                          # numbered among the tasks present
        present = sorted(set(lab.tolist()))
        lab = torch.as_tensor([present.index(v) for v in lab.tolist()], dtype=torch.long)
        names = [names[v] for v in present]
        if len(names) != n_components:
            raise ValueError(f"labels: the demos hold {len(names)} tasks {names}, "
                             f"n_components={n_components}: one component per task "
                             f"(n_components={len(names)}), or fit unlabeled")
    missing = sorted(set(range(n_components)) - set(lab.tolist()))
    if bool((lab < 0).any()) or bool((lab >= n_components).any()) or missing:
        raise ValueError(f"labels: one of 0 .. {n_components - 1} per demo with every "
                         f"component present (n_components={n_components}); got "
                         f"values {sorted(set(lab.tolist()))}")
    return lab, names
