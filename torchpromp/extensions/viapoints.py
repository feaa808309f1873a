"""Via-point conditioning of the robot's part of an Interaction ProMP (Sect. 5.2, Fig. 18c).

A via-point is a desired value of some (by default the robot's, i.e. inferred) DoFs at a
phase. Conditioning on it is the ordinary conditioning of eq. (5) with the via-point as an
"observation" of those DoFs, so this module only validates the input and calls
:meth:`InteractionProMP.condition` or :meth:`Posterior.condition` (the recursive form, so a
posterior that already holds the human's observations is refined further). The conditioned
mean is the weight vector of smallest Mahalanobis distance to the prior mean that passes
through the via-points (within their noise).
"""

from __future__ import annotations

import torch

from ..data.validation import as_float64
from ..model.interaction import InteractionProMP
from ..model.posterior import Posterior

__all__ = ["condition_on_viapoints"]


def _check_viapoints(phase, values, n_dofs: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Validated ``(phase (n,), values (n, P))`` float64 tensors (see the caller)."""
    z = as_float64(phase, "via-point phase")
    if z.ndim == 0:
        z = z[None]
    if z.ndim != 1 or z.numel() == 0:
        raise ValueError(f"via-point phase must be a non-empty 1-D sequence, got shape "
                         f"{tuple(z.shape)}")
    if not bool(torch.isfinite(z).all()):
        raise ValueError(f"via-point phase must be finite, got {z.tolist()}")
    bad = ((z < 0) | (z > 1)).nonzero().flatten().tolist()
    if bad:
        raise ValueError(f"via-point phase must lie in the phase range [0, 1]; via-point(s) "
                         f"{bad} have phase {[float(z[i]) for i in bad]}")
    v = as_float64(values, "via-point values")
    if v.ndim == 0 and n_dofs == 1 and z.numel() == 1:
        v = v.reshape(1, 1)
    elif v.ndim == 1 and n_dofs == 1 and v.numel() == z.numel():
        v = v[:, None]
    elif v.ndim == 1 and z.numel() == 1 and v.numel() == n_dofs:
        v = v[None]
    if v.shape != (z.numel(), n_dofs):
        raise ValueError(f"via-point values must have shape (n_viapoints, n_dofs) = "
                         f"({z.numel()}, {n_dofs}), got {tuple(v.shape)}")
    if not bool(torch.isfinite(v).all()):
        raise ValueError("via-point values must be finite (a via-point is a constraint, "
                         "not a missing observation)")
    return z, v


def condition_on_viapoints(source, phase, values, dofs=None, noise=None) -> Posterior:
    """Condition a model or posterior on via-points of some DoFs (eq. 5, Sect. 5.2).

    Parameters
    ----------
    source : InteractionProMP or Posterior
        A fitted model (the prior) or a posterior (e.g. already conditioned on the
        human's observations), which then becomes the prior (recursive eq. 5).
    phase : array-like, shape (n,)
        Phases of the n via-points; each must lie in [0, 1] (else ``ValueError``).
    values : array-like, shape (n, P)
        Desired values of the P DoFs ``dofs`` at those phases (``(n,)`` when P = 1, a
        scalar for one via-point of one DoF).
    dofs : list of int or str, optional
        The P DoFs the via-points constrain; default the inferred (robot) DoFs.
    noise : float or tensor, optional
        Observation noise variance of the via-points, in the forms accepted by
        :meth:`InteractionProMP.condition` (scalar, ``(P,)``, ``(P, P)`` or
        ``(n*P, n*P)``); default the model's ``obs_noise_``. A small value makes the
        conditioned mean pass (almost) exactly through the via-points.

    Returns
    -------
    Posterior
        The conditioned mixture; ``trajectory(...)`` gives the via-point trajectories
        (eq. 19). For a single query, batch shape ``()``.

    Raises
    ------
    TypeError
        If ``source`` is neither an InteractionProMP nor a Posterior.
    ValueError
        If a via-point lies outside the phase range [0, 1], values have the wrong shape or
        are not finite, or the noise is malformed (checked by the conditioning).
    """
    if isinstance(source, InteractionProMP):
        source.check_fitted()
        layout = source.layout()
    elif isinstance(source, Posterior):
        layout = source.layout
    else:
        raise TypeError(f"condition_on_viapoints: source must be a fitted InteractionProMP or "
                        f"a Posterior, got {type(source).__name__}")
    dof_list = layout.resolve(dofs, layout.inferred or range(layout.n_dofs))
    z, v = _check_viapoints(phase, values, len(dof_list))
    dtype, device = layout.basis.centers.dtype, layout.basis.centers.device
    z, v = z.to(dtype=dtype, device=device), v.to(dtype=dtype, device=device)
    return source.condition(z, v, dofs=dof_list, noise=noise)
