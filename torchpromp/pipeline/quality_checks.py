"""The argument checks of :mod:`torchpromp.pipeline.quality`: two sets of demos (or demos
and a model) with the same DoFs, finite test trajectories, valid scoring arguments."""

from __future__ import annotations

import torch

from torchpromp.data.demonstrations import Demonstrations
from torchpromp.data.validation import check_integer, check_number, dof_difference, labels_by_name

__all__ = ["check_finite", "check_same_dofs", "check_scoring", "check_sets"]


def check_finite(demos: Demonstrations, what: str) -> None:
    """Refuse NaN or inf in the trajectories (e.g. written into a tensor after loading):
    the RMS and coverage of such a demo would be NaN."""
    for i, y in enumerate(demos.trajectories):
        bad = ~torch.isfinite(y)
        if bool(bad.any()):
            step, dof = (int(v) for v in bad.nonzero()[0])
            raise ValueError(f"{what} demo {i}: non-finite value {y[step, dof].item()} at time "
                             f"step {step}, DoF {dof} ({demos.dof_names[dof]!r})")


def check_sets(train, test, observed_fraction, label_samples) -> None:
    """The argument checks of :func:`~torchpromp.pipeline.quality.evaluate_quality`, before
    anything is fitted."""
    if not isinstance(train, Demonstrations) or not isinstance(test, Demonstrations):
        raise TypeError("train and test must be torchpromp.Demonstrations")
    check_same_dofs("train and test must have the same DoFs and observed DoFs", "train",
                    train, "test", test)
    labels_by_name(train, test)                 # refuses named against numbered tasks
    check_scoring(test, observed_fraction, label_samples)


def check_same_dofs(what: str, a_name: str, a, b_name: str, b) -> None:
    """Refuse two sets (demos or a model) whose DoF names or observed DoFs differ."""
    if list(a.dof_names) != list(b.dof_names):
        raise ValueError(f"{what}: {dof_difference(a.dof_names, b.dof_names, a_name, b_name)}")
    if list(a.observed) != list(b.observed):
        raise ValueError(f"{what}: {a_name} observes DoFs {list(a.observed)}, {b_name} "
                         f"{list(b.observed)}")


def check_scoring(test, observed_fraction, label_samples) -> None:
    """The checks of the scoring arguments shared by
    :func:`~torchpromp.pipeline.quality.evaluate_quality` and ``fitted_quality``."""
    check_number("observed_fraction", observed_fraction, 0.0, 1.0, lower_open=True)
    if label_samples is not None:
        check_integer("label_samples", label_samples, 1)
    if not test.inferred:
        raise ValueError("the data set has no inferred DoFs: every DoF is observed")
    check_finite(test, "test")
