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
from ..core.exceptions import DegenerateComponentWarning, user_stacklevel
from ..core.regularization import VARIANCE_FLOOR, floored_columns
from ..data.demonstrations import Demonstrations
from ..data.outliers import odd_demos

__all__ = ["LABEL_AGREEMENT", "MIN_EFFECTIVE_DEMOS", "adjusted_rand_index",
           "collect_degenerate", "warn_data", "warn_degenerate", "warn_label_disagreement"]

#: fewer effective demos than this make a component degenerate (no sample covariance)
MIN_EFFECTIVE_DEMOS = 2.0
#: fitted components that agree less than this (adjusted Rand index) with the demos' own
#: labels, as many components as labels, are warned about
LABEL_AGREEMENT = 0.8


def warn_data(dof_names: list, demos: Demonstrations, sums: torch.Tensor,
              shift: torch.Tensor) -> None:
    """Warn about the training data before EM.

    A DoF whose values are far below another's variation (units about 1e5 times apart, e.g.
    micrometres next to metres; :func:`~torchpromp.core.regularization.floored_columns`) has
    its variance floored: its regularizer and noise dwarf its own variation, and
    conditioning on it does nothing. A demo in other units, or with a clock in other units,
    is named (:func:`~torchpromp.data.outliers.odd_demos`).

    Args:
        dof_names: the D DoF names.
        demos: the M training demonstrations.
        sums: ``(3, 4*D + D*N)`` moment sums of the training data
            (:func:`~torchpromp.core.regularization.data_sums`).
        shift: ``(4*D + D*N,)`` their common shift
            (:func:`~torchpromp.core.regularization.data_shift`).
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
    for message in odd_demos(demos):
        warnings.warn(message, UserWarning, stacklevel=user_stacklevel())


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


@contextlib.contextmanager
def collect_degenerate():
    """Collect the degenerate-component messages of the fits run in the block, in this
    thread, instead of warning (the fits of candidates that a selection may not choose).

    Thread-safe (the LOOCV's K values run in threads; ``warnings.catch_warnings`` is not):
    the messages of :func:`warn_degenerate` go to the innermost block of the calling
    thread; every other warning is shown as usual.

    Yields:
        the list the messages are appended to.
    """
    stack = getattr(_COLLECTORS, "stack", None)
    if stack is None:
        stack = _COLLECTORS.stack = []
    messages: list[str] = []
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


def warn_label_disagreement(owner: torch.Tensor, labels, n_components: int) -> float | None:
    """Warn when the fitted components split the demos unlike their own task labels.

    ``fit`` does not use labels (the paper's setting), but demos often carry them for
    evaluation. With as many components as labels, a fitted partition that agrees less
    than :data:`LABEL_AGREEMENT` (adjusted Rand index) with them mixes tasks: typically
    many DoFs that only jitter, or a shared offset (where a pair stood), outweigh the few
    that tell the tasks apart. ``fit(demos, labels=True)`` starts EM from the labels.

    Args:
        owner: ``(M,)`` each demo's fitted component.
        labels: ``(M,)`` the demos' labels, or None (nothing to compare).
        n_components: K.

    Returns:
        the adjusted Rand index, or None when not compared (no labels, or another number
        of labels than components).
    """
    if labels is None or len(set(torch.as_tensor(labels).tolist())) != n_components \
            or n_components < 2:
        return None
    ari = adjusted_rand_index(owner, labels)
    if ari < LABEL_AGREEMENT:
        warnings.warn(
            f"the {n_components} fitted components split the demos unlike their labels "
            f"(adjusted Rand index {ari:.2f}; fit does not use labels): the fit mixes tasks, "
            "e.g. when many DoFs only jitter or a shared offset outweighs the DoFs that "
            "tell the tasks apart. fit(demos, labels=True) (train.py: use_labels=true) "
            "starts EM from the labels; or fit on the DoFs that differ between tasks",
            UserWarning, stacklevel=user_stacklevel())
    return ari
