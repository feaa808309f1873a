"""What a fit records from its final partition of the demos (the responsibilities, eq. 12).

* :func:`component_labels`: the majority ground-truth label of each component's demos,
  from soft counts, for a batch of fits (the evaluations and the model's own map);
* :func:`label_map`: a fitted model's ``component_labels_``, in the demos' own label names;
* :func:`record_partition`: what every fit route (``fit``, the sharded fit, the subset
  fits) sets from its final responsibilities: each component's speed prior
  (:func:`~torchpromp.model.phase_estimation.learn_speed_prior`) and ``component_labels_``.
"""

from __future__ import annotations

import torch

from ..data.demonstrations import Demonstrations
from .phase_estimation import learn_speed_prior

__all__ = ["component_labels", "label_map", "record_partition"]


def component_labels(log_resp: torch.Tensor, masks: torch.Tensor, labels) -> torch.Tensor:
    """Majority ground-truth label of each component's training demos (soft counts of the
    responsibilities, eq. 12).

    Args:
        log_resp: ``(B, M, K)`` log-responsibilities.
        masks: ``(B, M)`` the training subsets (demos outside a subset do not vote).
        labels: ``(M,)`` integer labels.

    Returns:
        ``(B, K)`` long: label of each component of each fitted model; -1 for a component
        that holds less than half a demo of the voting ones (e.g. a task that the scored
        demos lack): it has no label to give, so a demo recognized as it is never counted
        as correct.
    """
    lab = torch.as_tensor(labels).long().to(log_resp.device)
    onehot = torch.nn.functional.one_hot(lab, int(lab.max()) + 1).to(log_resp.dtype)
    r = torch.nan_to_num(log_resp.exp()) * masks[..., None].to(log_resp.dtype)
    votes = torch.einsum("bmk,ml->bkl", r, onehot)
    out = votes.argmax(-1)
    return torch.where(votes.sum(-1) < 0.5, torch.full_like(out, -1), out)


def label_map(resp: torch.Tensor, labels, names=None) -> list | None:
    """The task label of each fitted component: the majority label of its demos.

    Args:
        resp: ``(n, K)`` the final responsibilities of the n demos the model was fitted to.
        labels: ``(n,)`` their integer labels, or None.
        names: the label names (``Demonstrations.label_names``), or None.

    Returns:
        K entries: the label name (or the integer label without names) of the component's
        demos by majority of the soft counts, None for a component that holds less than
        half a demo; None when there are no labels.
    """
    if labels is None:
        return None
    ones = torch.ones(1, resp.shape[0], dtype=resp.dtype, device=resp.device)
    lab = component_labels(resp.clamp_min(0).log()[None], ones, labels)[0].tolist()
    return [None if k < 0 else (names[k] if names is not None else int(k)) for k in lab]


def record_partition(model, demos: Demonstrations, resp: torch.Tensor, rows=None,
                     labels=None, names=None) -> None:
    """Set a fitted model's speed prior and ``component_labels_`` from its partition.

    Args:
        model: the :class:`~torchpromp.InteractionProMP` just fitted.
        demos: the demonstrations (their durations and labels).
        resp: ``(n, K)`` the final responsibilities of the n demos it was fitted to.
        rows: the n indices of those demos in ``demos``; default None (all of them).
        labels: ``(n,)`` the labels EM started from (``fit(labels=...)``), which name
            the components instead of ``demos.labels``; default None.
        names: those labels' task names, or None.
    """
    rows = list(range(len(demos))) if rows is None else rows
    learn_speed_prior(model, demos.durations[rows], resp)
    if labels is None:
        labels = None if demos.labels is None else demos.labels[rows]
        names = demos.label_names
    model.component_labels_ = label_map(resp, labels, names)
