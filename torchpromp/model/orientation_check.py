"""Observed quaternion DoFs in another sign convention than the training demos'.

``q`` and ``-q`` are one orientation, but a ProMP learns the four values: a model trained
on continuous quaternions (:func:`torchpromp.data.continuous_quaternions`) and given the
raw export of a live recording (which may keep the scalar part non-negative, or switch
sign from one frame to the next) conditions on values it never saw, and predicts
nonsense without any value being out of range for a unit quaternion (a test: a wrist
quaternion given as ``-q``, the robot's error 80x that of ``q``). The model's own mean
says which orientations it learned: :func:`learned_quaternions` finds the groups of four
adjacent DoFs whose mean is a unit quaternion at every phase of every component, and
:func:`quaternion_sign_messages` names an observed group whose samples point, at their
median, away from every learned orientation (the other hemisphere), or that switches sign
between consecutive observations.
"""

from __future__ import annotations

import numpy as np
import torch

from ..data.orientation import GIVEN_NORM_TOLERANCE, adjacent_groups

__all__ = ["learned_quaternions", "quaternion_sign_messages"]


def learned_quaternions(model) -> list[tuple[list[int], np.ndarray]]:
    """The groups of four adjacent DoFs whose fitted mean is a unit quaternion.

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.

    Returns:
        ``[(cols, ref (R, 4))]``: the 4 DoF indices of each group and its learned
        orientations (every component's mean at 50 phases, normalized; float64 numpy).
    """
    z = torch.linspace(0, 1, 50, dtype=model.dtype, device=model.device)
    mean = model.trajectory(z, predictive=False).mean.detach().cpu().double()   # (K, T, D)
    flat = mean.reshape(-1, mean.shape[-1])
    norm = {}

    def unit(cols):
        norm[cols[0]] = flat[:, cols].norm(dim=-1)
        return bool(((norm[cols[0]] - 1).abs() <= GIVEN_NORM_TOLERANCE).all())

    return [(cols, (flat[:, cols] / norm[cols[0]][:, None]).numpy())
            for cols in adjacent_groups(flat.shape[-1], unit)]


def quaternion_sign_messages(groups, values, dofs, names) -> list[str]:
    """What is wrong with the sign of observed quaternion DoFs.

    Args:
        groups: :func:`learned_quaternions` of the model.
        values: ``(..., n, P)`` observed values (NaN = missing; tensor or array).
        dofs: the P observed DoF indices.
        names: the D DoF names.

    Returns:
        one message per group of ``groups`` among ``dofs`` whose samples point, at their
        median, into the other hemisphere than every learned orientation (the largest dot
        product with them is negative), or that switches between ``q`` and ``-q`` between
        consecutive observations (empty: none).
    """
    if not groups or not isinstance(values, (torch.Tensor, np.ndarray)):
        return []                                    # the usual case: no quaternion
    dofs = [int(d) for d in dofs]
    v = values.detach().cpu().double().numpy() if isinstance(values, torch.Tensor) \
        else np.asarray(values, dtype=np.float64)
    if v.ndim < 2 or v.shape[-1] != len(dofs):
        return []
    out = []
    for cols, ref in groups:
        if not all(c in dofs for c in cols):
            continue
        q = v[..., [dofs.index(c) for c in cols]].reshape(-1, v.shape[-2], 4)   # (B, n, 4)
        label = [names[c] for c in cols]
        rows = q.reshape(-1, 4)
        rows = rows[np.isfinite(rows).all(-1)]
        if rows.shape[0] and float(np.median((rows @ ref.T).max(-1))) < 0:
            out.append(f"the observed quaternion DoFs {label} point into the other "
                       "hemisphere than every orientation the model learned (they are "
                       "the training demos' -q: the same orientation, other values): give "
                       "them in the training data's sign convention "
                       "(tp.data.continuous_quaternions(recording, reference=train) for a "
                       "recording; live, negate a sample whose dot product with the "
                       "previous one is negative). The recognition and prediction below "
                       "are not to be trusted")
            continue
        dots = (q[:, 1:] * q[:, :-1]).sum(-1)                                 # NaN: no
        if bool((dots < 0).any()):
            b, k = (int(i) for i in np.argwhere(dots < 0)[0])
            out.append(f"the observed quaternion DoFs {label} switch between q and -q (the "
                       f"same orientation) between observations {k} and {k + 1}"
                       f"{f' of query {b}' if q.shape[0] > 1 else ''}: the model learned "
                       "continuous values; give every sample in the training data's "
                       "sign convention (negate a sample whose dot product with the "
                       "previous one is negative)")
    return out
