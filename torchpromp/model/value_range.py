"""Observations far outside the range of the training data: a units mistake at run time.

A live recording in millimetres given to a model trained in metres is recognized with
certainty as some task and predicts nonsense, with nothing wrong in any single value. The
prior's own band says what a DoF's values look like: :func:`value_range` takes, per DoF,
the span of every component's mean +- 2 std over the phase (eq. 19 of the prior), and
:func:`far_outside` names the observed DoFs whose values lie, at their median, more than
:data:`FAR` half-spans from the centre of that span -- values that no component could have
produced, as a changed unit gives (x1000 for mm, x57 for degrees).
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["FAR", "SAMPLE_QUERIES", "far_outside", "value_range"]

#: median distance from a DoF's centre, in half-spans of its prior band, beyond which
#: observations are named (a value 2 half-spans out is already outside every component)
FAR = 30.0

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
        observations of some query exceeds :data:`FAR` (empty when every DoF is plausible).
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
    far = np.abs(v - centre[dofs]) / half_span[dofs]
    far[~np.isfinite(far)] = np.nan                  # missing (or refused) entries
    if far.shape[1] == 1:
        med = far[:, 0]
    elif np.isnan(far).any():
        seen = ~np.isnan(far).all(1)                 # (B, P): an all-NaN DoF has no median
        med = np.full(far.shape[::2], np.nan)
        for q, d in zip(*np.nonzero(seen)):
            med[q, d] = np.nanmedian(far[q, :, d])
    else:
        med = np.median(far, 1)
    hit = (med > FAR).any(0)                          # NaN > FAR is False
    return [str(names[d]) for d, h in zip(dofs, hit.tolist()) if h]
