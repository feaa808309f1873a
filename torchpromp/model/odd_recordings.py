"""Recordings in other units are left out of a fit (``fit(..., odd_demos="leave_out")``).

A file in millimetres among files in metres (or a clock in milliseconds) is not the same
data: no mixture component can model it, and keeping it distorts every component, not only
one. Its values set the per-DoF variances that the regularizer is a fraction of, the
residual variance that sets the noise, and (through the pooled prior) every covariance. A
user probe (4 hand-over tasks, 31 recordings of two people's 12 + 12 marker DoFs, one file
in millimetres, ``labels=True``): recognition 1.00 -> 0.25, every component labelled with
the same task, the robot's error 48 -> 88 mm, with the data-chosen ``reg_covar_`` at the top
of its grid. :func:`~torchpromp.data.outliers.odd_demos` finds such demos by a factor of
30 against the others (:data:`~torchpromp.data.outliers.ODD_FACTOR`); a demo off in every
DoF, or in its duration, is named in a warning and left out, and ``odd_demos="keep"`` fits
it anyway (the behaviour before 2026-12-25). A demo off in *some* DoFs is named and kept:
that is also what an agent looks like that moves in this demo only.
"""

from __future__ import annotations

import warnings

import torch

from ..core.exceptions import user_stacklevel
from ..data.demonstrations import Demonstrations
from ..data.outliers import odd_demo_list

__all__ = ["ODD_DEMOS_OPTIONS", "leave_out_odd", "odd_recordings", "warn_left_out"]

#: what ``fit`` does with a demo in other units: leave it out (default) or fit it
ODD_DEMOS_OPTIONS = ("leave_out", "keep")


def odd_recordings(demos: Demonstrations) -> list:
    """The whole recordings in other units (every DoF, or the clock, 30x off the others):
    what ``fit(..., odd_demos="leave_out")`` leaves out.

    Args:
        demos: the M demonstrations.

    Returns:
        ``[(index, finding), ...]`` (a demo named by :meth:`Demonstrations.describe`).
    """
    return [(i, finding) for i, whole, finding, _ in odd_demo_list(demos) if whole]


def warn_left_out(finding: str, where: str = "this fit") -> None:
    """Warn that the recording of ``finding`` (:func:`odd_recordings`) is left out of
    ``where``."""
    warnings.warn(f"{finding}: a recording in other units, left out of {where} (it would "
                  "distort every component). Convert it and fit again, or give "
                  "fit(..., odd_demos='keep') to fit it as it is", UserWarning,
                  stacklevel=user_stacklevel())


def leave_out_odd(demos: Demonstrations, labels, names, option: str, check: bool = True):
    """The demos of a fit without those in other units, and their start labels.

    Args:
        demos: the M checked demonstrations.
        labels: ``(M,)`` long start labels of ``fit(labels=...)``, or None.
        names: the K task names of those labels, or None.
        option: ``"leave_out"`` or ``"keep"`` (:data:`ODD_DEMOS_OPTIONS`).
        check: False: nothing is looked for (the fold fits of a fit's own choices get the
            demos that fit kept).

    Returns:
        ``(demos, labels)``: unchanged with ``"keep"`` or when no whole recording is odd
        (the fit then names the odd demos as before, one with *some* DoFs in other units
        too: that is also what an agent looks like that moves in this demo only); else
        the others, whose messages keep the given numbering (``"demo 4 (demo 5 of those
        given)"`` where the demos have no files).

    Raises:
        ValueError: ``option`` is not one of :data:`ODD_DEMOS_OPTIONS`, or every demo of a
            labelled task would be left out.
    """
    if option not in ODD_DEMOS_OPTIONS:
        raise ValueError(f"odd_demos must be one of {ODD_DEMOS_OPTIONS}, got {option!r}")
    found = odd_recordings(demos) if option == "leave_out" and check else []
    if not found:
        return demos, labels
    odd = sorted({i for i, _ in found})
    keep = [i for i in range(len(demos)) if i not in odd]
    kept = None if labels is None else labels[torch.as_tensor(keep, device=labels.device)]
    if labels is not None:
        gone = sorted(set(labels.tolist()) - set(kept.tolist()))
        if gone:
            task = [names[k] if names else k for k in gone]
            raise ValueError(f"fit: every demo of task(s) {task} is in other units than the "
                             f"others ({', '.join(demos.describe(i) for i in odd)}); convert "
                             "them, or give fit(..., odd_demos='keep')")
    for _, finding in found:
        warn_left_out(finding)
    sub = demos[keep]
    if not getattr(demos, "sources", None):
        sub.sources = [f"demo {i} of those given" for i in keep]
    return sub, kept
