"""One observation, one query: :meth:`InteractionProMP.condition` by the streaming kernel.

The commonest call of a controller that does not stream, ``model.condition(z, y)`` with one
observation of the P observed DoFs at one phase, is conditioning on P entries: the
innovation covariance is ``P x P`` (eq. 18) and the whole computation is a few hundred
multiply-adds per component. Through the general torch path it costs some 60 torch
operators of 3-10 us each (input checks, the observation rows of eq. 9, the innovation and
its factor, the scores). Here the same numbers come from the *one* implementation of the
streaming step, :func:`~torchpromp.core.online_kernels.innovation`, on the cached
observed-weights state ``[Sigma_oo | mu_o]`` of the prior
(:meth:`~torchpromp.model.posterior.PriorBlocks.observed_state`), and are wrapped, without copies,
as the :class:`~torchpromp.core.conditioning.Conditioned` factors of a :class:`Posterior`.
Everything the posterior computes from them (means, covariances, trajectories) is the
general code. Tested equal to the general path (1e-10, ``tests/unit/test_one_shot.py``).

The fast path applies only where it gives exactly what the general one gives: float64 CPU
models and values without gradients, one phase (a float or a one-element tensor), values
``(P,)`` or ``(1, P)`` all finite, the default noise (``obs_noise_``), positions only, the
observed DoFs in increasing order. Anything else, and any observation the kernel cannot
factor (``S`` not positive definite), goes through the general path, with its checks,
jitter and error messages. The kernels are compiled (or loaded from numba's disk cache) by
the first such call.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import torch

from ..core.conditioning import Conditioned
from .posterior import Posterior

__all__ = ["condition_one"]

_KERNELS = []


def _kernels():
    """:mod:`~torchpromp.core.online_kernels`, imported and warmed up on first use (numba's import is not
    paid by ``import torchpromp``)."""
    if not _KERNELS:
        from ..core import online_kernels

        online_kernels.warm_up()
        _KERNELS.append(online_kernels)
    return _KERNELS[0]


def _phase(phase) -> float | None:
    """The phase as a float when it is one number (a float, an int or a one-element float
    tensor of at most one dimension), else None."""
    if isinstance(phase, torch.Tensor):
        if phase.ndim > 1 or phase.numel() != 1 or not phase.is_floating_point() \
                or phase.requires_grad or phase.is_meta:
            return None
        return float(phase)
    if isinstance(phase, float) or (isinstance(phase, int) and not isinstance(phase, bool)):
        return float(phase)
    return None


def condition_one(model, phase, values, dofs=None) -> Posterior | None:
    """``model.condition(phase, values, dofs)`` for one observation at one phase, by the
    streaming kernel (eq. 5, 9, 16-18), or None where the general path must run.

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.
        phase: one phase in [0, 1]: a float or a one-element tensor (``()`` or ``(1,)``).
        values: ``(P,)`` or ``(1, P)`` float64 CPU tensor, the P observed positions.
        dofs: the P observed DoFs (indices or names); default ``model.observed``.

    Returns:
        the :class:`Posterior` of batch shape ``()`` (as the general path returns it, with
        ``probs`` and ``component`` already set), or None.
    """
    if not (isinstance(values, torch.Tensor) and values.dtype == torch.float64
            and values.device.type == "cpu" and not values.requires_grad):
        return None
    means, covs = model.means_, model.covariances_
    if means.dtype != torch.float64 or means.device.type != "cpu" or means.requires_grad \
            or covs.requires_grad:
        return None
    z = _phase(phase)
    if z is None or not 0.0 <= z <= 1.0:                    # NaN too: the general checks
        return None
    lay = model.layout()
    dof_list = lay.resolve(dofs, lay.observed)
    P = len(dof_list)
    if tuple(values.shape) not in ((P,), (1, P)) or any(
            a >= b for a, b in itertools.pairwise(dof_list)):
        return None
    y = values.numpy().reshape(P)                            # no gradient: checked above
    if not math.isfinite(y.sum()):                           # NaN (missing), inf (refused)
        return None
    if not (y.flags.c_contiguous and y.flags.writeable):
        y = np.array(y)
    kernels = _kernels()
    prior = model.prior_blocks()
    dof_idx, blocks, pos, Z = prior.observed_state(dof_list)
    K, PN = Z.shape[0], Z.shape[1]
    psi = lay.basis.row_numpy(z)                             # (N,), eq. (1)
    r = lay.obs_noise.numpy()[dof_list]                      # (P,) default noise
    logw = np.log(model.weights_.numpy())
    X, W = np.empty((K, P, PN + 1)), np.empty((K, P, PN + 1))
    ll, probs = np.empty(K), np.empty(K)
    chol, alpha = np.empty((K, P, P)), np.empty((K, P))
    C = kernels.innovation(Z, psi, y, r, np.zeros(K), logw, W, X, ll, probs, chol, alpha)
    if C < 0:                                                # the general path decides
        return None
    phi = torch.from_numpy(psi).expand(P, psi.shape[0])      # the rows of H (eq. 9)
    # X[k] = L^{-1} [H S | H m - y], so the whitened innovation z = L^{-1} (y - H m) is
    # minus its last column
    cond = Conditioned(phi, dof_idx, blocks, pos, torch.from_numpy(chol),
                       torch.from_numpy(-X[:, :, PN]), torch.from_numpy(ll))
    cond.known_alpha(torch.from_numpy(alpha))
    post = Posterior(lay, torch.from_numpy(logw), means, covs, cond, cond.log_likelihood,
                     prior)
    post.probs = torch.from_numpy(probs)
    post.component = torch.from_numpy(np.array(C, dtype=np.int64))
    return post
