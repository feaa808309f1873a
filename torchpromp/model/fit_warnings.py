"""What ``fit`` tells the user about the data: DoFs in units too small to learn, recordings
in other units or clocks (:func:`~torchpromp.data.outliers.odd_demos`), and mixture
components with too few demos for their covariance.

Each warning points at the user's call (:func:`~torchpromp.core.exceptions.user_stacklevel`)
and names the DoFs or the demos.
"""

from __future__ import annotations

import warnings

import torch

from ..core.em_result import EMResult, final_log_resp
from ..core.exceptions import DegenerateComponentWarning, user_stacklevel
from ..core.regularization import VARIANCE_FLOOR, floored_columns
from ..data.demonstrations import Demonstrations
from ..data.outliers import odd_demos

__all__ = ["MIN_EFFECTIVE_DEMOS", "warn_data", "warn_degenerate"]

#: fewer effective demos than this make a component degenerate (no sample covariance)
MIN_EFFECTIVE_DEMOS = 2.0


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
        sums: ``(3, 4*D)`` moment sums of the training data
            (:func:`~torchpromp.core.regularization.data_sums`).
        shift: ``(4*D,)`` their common shift
            (:func:`~torchpromp.core.regularization.data_shift`).
    """
    D = sums.shape[-1] // 4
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
    component holds (an odd recording often has a component of its own).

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
        warnings.warn(f"mixture component {k} is responsible for {c:.3g} effective "
                      f"demonstrations (of {n_demos}{which}); its covariance cannot be "
                      "estimated from them: use fewer components or more demos (or "
                      "check that recording: other units, another task)",
                      DegenerateComponentWarning, stacklevel=user_stacklevel())

