"""Observations far outside the range of the training data: a units mistake at run time.

A live recording in millimetres given to a model trained in metres is recognized with
certainty as some task and predicts nonsense, with nothing wrong in any single value. The
prior's own band says what a DoF's values look like: :func:`value_range` takes, per DoF,
the span of every component's mean +- 2 std over the phase (eq. 19 of the prior), and
:func:`far_outside` names the observed DoFs whose values lie, at their median, more than
:data:`FAR` half-spans from the centre of that span -- values that no component could have
produced, as a changed unit gives (x1000 for mm, x57 for degrees). The other direction
(metres given to a model in millimetres, radians to one in degrees) puts the values near
zero, a few half-spans from the centre only; it is named where zero lies well outside
the band (``|centre| > ZERO_OUTSIDE`` half-spans: every learned value is at least 2/3 of
``|centre|``) and the values' median magnitude is below ``|centre| / SHRUNK``: more than 20
times nearer zero than any value the model learned.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["FAR", "SAMPLE_QUERIES", "SHRUNK", "ZERO_OUTSIDE", "far_outside", "value_range"]

#: median distance from a DoF's centre, in half-spans of its prior band, beyond which
#: observations are named (a value 2 half-spans out is already outside every component)
FAR = 30.0

#: half-spans between a DoF's centre and zero beyond which values near zero are suspect
ZERO_OUTSIDE = 3.0
#: how many times smaller than ``|centre|`` the median magnitude of such values must be
SHRUNK = 30.0

#: queries of a batch read by :func:`far_outside`
SAMPLE_QUERIES = 512


def value_range(model) -> tuple[np.ndarray, np.ndarray]:
    """Per-DoF centre and half-span of the fitted prior's band (every component, 50 phases).

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.

    Returns:
        ``(centre (D,), half_span (D,))`` in the DoFs' units (float64 numpy arrays, so that
        the check of one observation costs microseconds).
    """
    z = torch.linspace(0, 1, 50, dtype=model.dtype, device=model.device)
    tr = model.trajectory(z)                                     # (K, T, D)
    lo = (tr.mean - 2 * tr.std).amin((0, 1))
    hi = (tr.mean + 2 * tr.std).amax((0, 1))
    centre = ((lo + hi) / 2).detach().cpu().double().numpy()
    half = ((hi - lo) / 2).detach().cpu().double().numpy()
    return centre, np.maximum(half, np.finfo(np.float64).tiny)


def far_outside(centre: np.ndarray, half_span: np.ndarray, values, dofs,
                names) -> list[str]:
    """The observed DoFs whose values lie far outside the training range.

    Args:
        centre: ``(D,)`` of :func:`value_range`.
        half_span: ``(D,)`` of :func:`value_range`.
        values: ``(..., n, P)`` observed values (NaN = missing; tensor or array).
        dofs: the P observed DoF indices.
        names: the D DoF names.

    Returns:
        the names of the DoFs whose median ``|value - centre| / half_span`` over the
        observations of some query exceeds :data:`FAR`, or, where ``|centre| >
        ZERO_OUTSIDE * half_span``, whose median ``|value|`` is below ``|centre| /
        SHRUNK`` (empty when every DoF is plausible).
    """
    try:
        if isinstance(values, torch.Tensor):
            values = values.detach()
            if values.device.type != "cpu" or values.dtype not in (torch.float64,
                                                                   torch.float32):
                values = values.cpu().double()
            v = values.numpy()
        else:
            v = np.asarray(values, dtype=np.float64)
    except (ValueError, TypeError, RuntimeError):
        return []                                  # conditioning names what is wrong
    P = len(dofs)
    if v.ndim == 0 or v.size == 0 or v.shape[-1] != P:
        return []
    # per query (leading dims flattened): the median over its n observations; a batch of
    # recordings, one of them in other units, names that one's DoFs too. At most
    # SAMPLE_QUERIES queries, evenly spread, are read (batched queries stay cheap)
    v = v.reshape(-1, v.shape[-2] if v.ndim > 1 else 1, P)
    if v.shape[0] > SAMPLE_QUERIES:
        v = v[np.linspace(0, v.shape[0] - 1, SAMPLE_QUERIES).astype(int)]
    c, h = centre[dofs], half_span[dofs]
    hit = (_median(np.abs(v - c) / h) > FAR).any(0)   # NaN > FAR is False
    zero_out = np.abs(c) > ZERO_OUTSIDE * h
    if zero_out.any():
        hit |= zero_out & (_median(np.abs(v)) < np.abs(c) / SHRUNK).any(0)
    return [str(names[d]) for d, hv in zip(dofs, hit.tolist()) if hv]


def _median(x: np.ndarray) -> np.ndarray:
    """``(B, P)`` median over the n observations of ``(B, n, P)``, NaN (missing, refused)
    entries left out; NaN where a query has none of a DoF."""
    x = np.where(np.isfinite(x), x, np.nan)
    if x.shape[1] == 1:
        return x[:, 0]
    if not np.isnan(x).any():
        return np.median(x, 1)
    med = np.full(x.shape[::2], np.nan)
    for q, d in zip(*np.nonzero(~np.isnan(x).all(1))):
        med[q, d] = np.nanmedian(x[q, :, d])
    return med
