"""The fitted fields of a model file that are lists (checked the same way on save and load).

* :func:`speed_fields` / :func:`speed_values_ok`: each component's speed prior
  (``speed_log_means_``, ``speed_log_stds_``, :mod:`torchpromp.model.phase_estimation`);
* :func:`label_field` / :func:`check_label_field`: each component's task label
  (``component_labels_``, :mod:`torchpromp.model.partition`).

A file that ``save`` writes always loads: saving refuses what loading would refuse.
"""

from __future__ import annotations

import torch

__all__ = ["MAX_LOG_STD", "SPEED_FIELDS", "check_label_field", "label_field", "label_ok",
           "speed_fields", "speed_values_ok"]

#: bound on the stored speed-prior spreads and centres (``log alpha``): a log duration
#: spread of 10 is durations e^10 apart; larger values are damaged files (and overflow)
MAX_LOG_STD = 10.0


def speed_fields(model) -> dict:
    """``speed_log_means_`` / ``speed_log_stds_`` as lists of K floats (or both None), as
    loading accepts them: a file that ``save`` writes always loads.

    Args:
        model: the model being saved.

    Raises:
        ValueError: one given without the other, a length other than K, or a value that
            loading refuses.
    """
    K = model.n_components
    means = getattr(model, "speed_log_means_", None)
    stds = getattr(model, "speed_log_stds_", None)
    if means is None and stds is None:
        return {"speed_log_means_": None, "speed_log_stds_": None}
    if (means is None) != (stds is None):
        raise ValueError("save: speed_log_means_ and speed_log_stds_ go together (both None "
                         "for the shared speed prior)")
    out = {}
    for (name, low), v in zip(SPEED_FIELDS, (means, stds)):
        vals = [float(x) for x in (v.tolist() if isinstance(v, torch.Tensor) else v)]
        if not speed_values_ok(vals, K, low):
            raise ValueError(f"save: {name} must be {K} numbers in ({low:g}, {MAX_LOG_STD:g}], "
                             f"got {vals}")
        out[name] = vals
    return out


#: the stored speed-prior fields and the lower bound of their values (above: ``MAX_LOG_STD``)
SPEED_FIELDS = (("speed_log_means_", -MAX_LOG_STD), ("speed_log_stds_", 0.0))


def speed_values_ok(values: list, K: int, low: float) -> bool:
    """Whether a speed-prior field holds K numbers in ``(low, MAX_LOG_STD]`` (saving and
    loading accept the same values).

    Args:
        values: the field's values.
        K: the number of components.
        low: the exclusive lower bound.
    """
    return len(values) == K and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                    and low < x <= MAX_LOG_STD for x in values)


def label_ok(value, K: int) -> bool:
    """Whether ``component_labels_`` is None or K entries, each None, an integer or a name.

    Args:
        value: the field's value.
        K: the number of components.
    """
    return value is None or (isinstance(value, list) and len(value) == K and all(
        v is None or isinstance(v, str) or (isinstance(v, int) and not isinstance(v, bool)
                                            and v >= 0) for v in value))


def label_field(model) -> list | None:
    """``component_labels_`` as stored: None or K entries (None, integer labels or names).

    Args:
        model: the model being saved.

    Raises:
        ValueError: a value that loading refuses.
    """
    value = getattr(model, "component_labels_", None)
    if not label_ok(value, model.n_components):
        raise ValueError(f"save: component_labels_ must be None or a list of "
                         f"{model.n_components} labels (None, integers >= 0 or names), got "
                         f"{value!r}")
    return None if value is None else list(value)


def check_label_field(fail, value, K: int) -> list | None:
    """A loaded ``component_labels_`` (absent in older files: None), or ``fail``.

    Args:
        fail: ``fail(field, why)`` raises the caller's error.
        value: the stored value.
        K: the number of components.
    """
    if not label_ok(value, K):
        fail("component_labels_", f"must be null or a list of {K} labels (null, integers >= 0 "
                                  f"or strings), got {value!r}")
    return None if value is None else list(value)
