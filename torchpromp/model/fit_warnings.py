"""What ``fit`` tells the user about the data: DoFs in units too small to learn, recordings
in other units or clocks (:func:`~torchpromp.data.outliers.odd_demos`), and mixture
components with too few demos for their covariance.

Each warning points at the user's call (:func:`~torchpromp.core.exceptions.user_stacklevel`)
and names the DoFs or the demos.
"""

from __future__ import annotations

import contextlib
import threading
import warnings

import torch

from ..core.em_result import EMResult, final_log_resp
from ..core.exceptions import (
    DegenerateComponentWarning,
    LabelDisagreementWarning,
    user_stacklevel,
)
from ..core.regularization import VARIANCE_FLOOR, floored_columns
from ..data.demonstrations import Demonstrations
from ..data.orientation import quaternion_messages
from ..data.outliers import odd_demos, residual_outliers
from .partition import component_labels

__all__ = ["LABEL_AGREEMENT", "MIN_EFFECTIVE_DEMOS", "Notes", "adjusted_rand_index",
           "collect_degenerate", "warn_data", "warn_degenerate", "warn_label_disagreement",
           "warn_single_demo"]

#: fewer effective demos than this make a component degenerate (no sample covariance)
MIN_EFFECTIVE_DEMOS = 2.0
#: fitted components that agree less than this (adjusted Rand index) with the demos' own
#: labels, as many components as labels, are warned about
LABEL_AGREEMENT = 0.8


def warn_data(dof_names: list, demos: Demonstrations, sums: torch.Tensor,
              shift: torch.Tensor, fitted: list | None = None) -> None:
    """Warn about the training data before EM.

    A DoF whose values are far below another's variation (units about 1e5 times apart, e.g.
    micrometres next to metres; :func:`~torchpromp.core.regularization.floored_columns`) has
    its variance floored: its regularizer and noise dwarf its own variation, and
    conditioning on it does nothing. A demo in other units, or with a clock in other units,
    is named (:func:`~torchpromp.data.outliers.odd_demos`), and so is a demo whose samples
    set most of a DoF's noise estimate (:func:`~torchpromp.data.outliers.residual_outliers`),
    and demos with fewer samples than basis functions (their weights are the ridge's), and
    quaternion DoFs that switch between ``q`` and ``-q``
    (:func:`~torchpromp.data.orientation.quaternion_messages`).

    Args:
        dof_names: the D DoF names.
        demos: the M training demonstrations.
        sums: ``(3, 4*D + D*N)`` moment sums of the training data
            (:func:`~torchpromp.core.regularization.data_sums`).
        shift: ``(4*D + D*N,)`` their common shift
            (:func:`~torchpromp.core.regularization.data_shift`).
        fitted: M tensors ``(T_i, D)``, the demos' own fitted trajectories; None: the
            residuals are not checked.
    """
    D = len(dof_names)
    small = floored_columns(sums[:, D:2 * D], shift[D:2 * D])
    if small:
        names = [dof_names[d] for d in small]
        warnings.warn(f"DoF(s) {names}: values and variance below {VARIANCE_FLOOR:g} "
                      "of the largest DoF's variance, so their variance is floored "
                      "there and the model cannot learn their variation (conditioning "
                      "on them does nothing). Give every DoF in units of comparable "
                      "size (e.g. all positions in metres)", UserWarning,
                      stacklevel=user_stacklevel())
    N = (sums.shape[1] - 4 * D) // D
    short = [i for i, t in enumerate(demos.times) if t.shape[0] < N]
    if short:
        fewest = min(demos.times[i].shape[0] for i in short)
        warnings.warn(f"{len(short)} demo(s) have fewer samples than the {N} basis functions "
                      f"per DoF ({', '.join(demos.describe(i) for i in short[:3])}"
                      f"{', ...' if len(short) > 3 else ''}: {fewest} samples): their weights "
                      "are set by the ridge between the samples, not by the movement. "
                      f"Record them at a higher rate, or give n_basis <= {max(2, fewest)}",
                      UserWarning, stacklevel=user_stacklevel())
    messages = odd_demos(demos)
    if fitted is not None and not messages:     # a file in other units has odd residuals too
        messages = residual_outliers(demos, fitted)
    for message in messages + quaternion_messages(demos):
        warnings.warn(message, UserWarning, stacklevel=user_stacklevel())


def warn_single_demo(reg_covar, obs_noise, provisional: float) -> None:
    """Warn (:class:`~torchpromp.DegenerateComponentWarning`) that one demo cannot choose
    the data-chosen regularization, and which values the fit uses instead.

    Args:
        reg_covar: the model's ``reg_covar`` argument.
        obs_noise: its ``obs_noise`` argument.
        provisional: the ``reg_covar_`` the fit uses.
    """
    warnings.warn(f"one demonstration: the data-chosen regularization "
                  f"(reg_covar={reg_covar!r}, obs_noise={obs_noise!r}) needs at least 2 "
                  f"demos; this fit uses reg_covar={provisional:g} (x each DoF's variance) "
                  f"and, for obs_noise='auto', the demo's own residual variance as the "
                  f"noise. Record more demos, or give both as numbers",
                  DegenerateComponentWarning, stacklevel=user_stacklevel())


def warn_degenerate(weights: torch.Tensor, demos: Demonstrations, res: EMResult,
                    W: torch.Tensor) -> None:
    """Warn (:class:`~torchpromp.DegenerateComponentWarning`) for every component with
    fewer than ``MIN_EFFECTIVE_DEMOS`` effective demos (``weights * M``): its covariance is
    then only the regularizer, not an estimate from data. The message names the demos the
    component holds (an odd recording often has a component of its own). Inside
    :func:`collect_degenerate` the message is collected instead.

    Args:
        weights: ``(K,)`` the fitted mixture weights (``weights_``).
        demos: the M fitted demonstrations.
        res: the EM result (its responsibilities assign the demos).
        W: ``(M, D*N)`` their weights.
    """
    n_demos = len(demos)
    counts = weights * n_demos
    owner = None
    for k, c in enumerate(counts.tolist()):
        if c >= MIN_EFFECTIVE_DEMOS:
            continue
        if owner is None:
            ones = torch.ones(1, W.shape[0], dtype=W.dtype, device=W.device)
            owner = final_log_resp(res, W[None], ones)[0].argmax(-1).tolist()
        held = [demos.describe(i) for i, o in enumerate(owner) if o == k]
        which = (f", mostly {', '.join(held[:3])}" + (" ..." if len(held) > 3 else "")
                 if held else "")
        message = (f"mixture component {k} is responsible for {c:.3g} effective "
                   f"demonstrations (of {n_demos}{which}); its covariance cannot be "
                   "estimated from them: use fewer components or more demos (or check "
                   "that recording: other units, another task)")
        collecting = getattr(_COLLECTORS, "stack", None)
        if collecting:                                   # a candidate of a selection
            collecting[-1].append(message)
        else:
            warnings.warn(message, DegenerateComponentWarning, stacklevel=user_stacklevel())


#: per thread, the message lists of the active :func:`collect_degenerate` blocks
_COLLECTORS = threading.local()


class Notes(list):
    """The degenerate-component messages of :func:`collect_degenerate` (a list of str),
    with the label-disagreement messages of the same fits in ``label_messages``."""

    def __init__(self):
        super().__init__()
        self.label_messages: list[str] = []


@contextlib.contextmanager
def collect_degenerate():
    """Collect the degenerate-component messages of the fits run in the block, in this
    thread, instead of warning (the fits of candidates that a selection may not choose).

    Thread-safe (the LOOCV's K values run in threads; ``warnings.catch_warnings`` is not):
    the messages of :func:`warn_degenerate` go to the innermost block of the calling
    thread, those of :func:`warn_label_disagreement` to its ``label_messages``; every other
    warning is shown as usual.

    Yields:
        the :class:`Notes` the messages are appended to.
    """
    stack = getattr(_COLLECTORS, "stack", None)
    if stack is None:
        stack = _COLLECTORS.stack = []
    messages = Notes()
    stack.append(messages)
    try:
        yield messages
    finally:
        stack.pop()


def adjusted_rand_index(a: torch.Tensor, b: torch.Tensor) -> float:
    """The adjusted Rand index of two ``(M,)`` labelings (Hubert & Arabie 1985): 1 for the
    same partition, about 0 for unrelated ones (scikit-learn's ``adjusted_rand_score``).

    Args:
        a: ``(M,)`` integer labels.
        b: ``(M,)`` integer labels.
    """
    _, ia = torch.unique(torch.as_tensor(a).cpu(), return_inverse=True)
    _, ib = torch.unique(torch.as_tensor(b).cpu(), return_inverse=True)
    table = torch.zeros(int(ia.max()) + 1, int(ib.max()) + 1, dtype=torch.float64)
    table.index_put_((ia, ib), torch.ones(ia.shape[0], dtype=torch.float64), accumulate=True)

    def pairs(x):
        return float((x * (x - 1) / 2).sum())

    both, rows, cols = pairs(table), pairs(table.sum(1)), pairs(table.sum(0))
    total = ia.shape[0] * (ia.shape[0] - 1) / 2
    expected = rows * cols / total if total else 0.0
    top = (rows + cols) / 2
    return 1.0 if top == expected else (both - expected) / (top - expected)


def warn_label_disagreement(owner: torch.Tensor, demos, n_components: int) -> float | None:
    """Warn when the fitted components split the demos unlike their own task labels.

    ``fit`` does not use labels (the paper's setting), but demos often carry them for
    evaluation. With as many components as labels, a fitted partition that agrees less
    than :data:`LABEL_AGREEMENT` (adjusted Rand index) with them mixes tasks: typically
    many DoFs that only jitter, or a shared offset (where a pair stood), outweigh the few
    that tell the tasks apart. ``fit(demos, labels=True)`` starts EM from the labels.

    One component fitted to demos of several labels is said too (a ``n_components``
    left at its default of 1 fits one Gaussian to every task, and recognition has nothing
    to choose from), and so is a labelled task that is the majority of no component (it
    can never be recognized; a task of 3 demos merged into another one's component still
    leaves the index near 0.9), and, where the partition otherwise follows the labels, a
    demo in the component of another task (a recording labelled wrongly).

    Args:
        owner: ``(M,)`` each demo's fitted component.
        demos: the M :class:`Demonstrations` (their ``labels`` and ``label_names``; no
            labels: nothing to compare).
        n_components: K.

    Returns:
        the adjusted Rand index, or None when not compared (no labels, or another number
        of labels than components).
    """
    labels, names = demos.labels, demos.label_names
    n_labels = 0 if labels is None else len(set(torch.as_tensor(labels).tolist()))
    ari, message = None, None
    if n_components == 1 and n_labels > 1:
        message = (f"one component (n_components=1) was fitted to demos of {n_labels} "
                   f"labelled tasks: a single Interaction ProMP for all of them, so there is "
                   f"no task to recognize. Give n_components={n_labels}, or choose K with "
                   f"tp.select_n_components")
    elif n_labels == n_components and n_components >= 2:
        ari = adjusted_rand_index(owner, labels)
        if ari < LABEL_AGREEMENT:
            message = (
                f"the {n_components} fitted components split the demos unlike their labels "
                f"(adjusted Rand index {ari:.2f}; fit does not use labels): the fit mixes "
                "tasks, e.g. when many DoFs only jitter or a shared offset outweighs the "
                "DoFs that tell the tasks apart. fit(demos, labels=True) (train.py: "
                "use_labels=true) starts EM from the labels; or fit on the DoFs that "
                "differ between tasks")
            lost = _unrecognizable(owner, labels, n_components, names)
            if lost:                       # said with it: the index alone does not name them
                message += ". Also: " + lost
        else:
            message = _unrecognizable(owner, labels, n_components, names) or \
                _strays(owner, demos, n_components)
    if message is not None:
        collecting = getattr(_COLLECTORS, "stack", None)
        if collecting:                                   # a candidate of a selection
            collecting[-1].label_messages.append(message)
        else:
            warnings.warn(message, LabelDisagreementWarning, stacklevel=user_stacklevel())
    return ari


def _majority(owner: torch.Tensor, lab: torch.Tensor, n_components: int) -> torch.Tensor:
    """``(K,)`` the label of each component of the hard partition ``owner`` (its majority,
    :func:`~torchpromp.model.partition.component_labels`)."""
    hard = torch.nn.functional.one_hot(owner.long().cpu(), n_components).to(torch.float64)
    return component_labels(hard.log()[None], torch.ones(1, lab.numel(), dtype=torch.float64),
                            lab)[0]


def _strays(owner: torch.Tensor, demos, n_components: int) -> str | None:
    """The message for demos in the component of another labelled task, where the fitted
    partition otherwise follows the labels (a recording labelled wrongly, or done unlike
    its task's others), or None."""
    lab = torch.as_tensor(demos.labels).long().cpu()
    task = _majority(owner, lab, n_components)[owner.long().cpu()]             # (M,)
    odd = (task != lab).nonzero().flatten().tolist()
    if not odd:
        return None
    names = demos.label_names

    def name(t):
        return repr(names[t]) if names is not None else repr(t)

    said = "; ".join(f"{demos.describe(i)} (labelled {name(int(lab[i]))}, with the demos of "
                     f"{name(int(task[i]))})" for i in odd[:3])
    return (f"{len(odd)} demo(s) lie in the fitted component of another labelled task, the "
            f"partition otherwise following the labels: {said}"
            f"{'; ...' if len(odd) > 3 else ''}. A recording labelled wrongly, or done "
            "unlike its task's others: check it (fit does not use labels; "
            "fit(demos, labels=True) starts EM from them)")


def _unrecognizable(owner: torch.Tensor, labels, n_components: int, names) -> str | None:
    """The message for labelled tasks that are the majority of no fitted component (as many
    components as labels; :func:`~torchpromp.model.partition.component_labels` of the hard
    partition), or None."""
    lab = torch.as_tensor(labels).long().cpu()
    held = set(_majority(owner, lab, n_components).tolist())
    lost = [t for t in sorted(set(lab.tolist())) if t not in held]
    if not lost:
        return None
    said = ", ".join(f"{names[t] if names is not None else t!r} ({int((lab == t).sum())} "
                     f"demos)" for t in lost)
    return (f"labelled task(s) {said} are the majority of none of the {n_components} fitted "
            "components: such a task is never recognized (its demos went to the components "
            "of other tasks, or a component holds an odd demo of its own). fit(demos, "
            "labels=True) (train.py: use_labels=true) starts EM from the labels; or record "
            "more demos of it")
