"""Regularizers scaled to the data: ``reg_covar`` and the observation noise per DoF.

With ``scaling="dof"`` both are *fractions of each DoF's variance* (of its weights across
demos, and of its samples / velocities), so a DoF in millimetres and one in radians, or data
at 1e6 scale, are regularized alike. The variances come from moment *sums*, which add up
over data shards (Fabric processes) and subsets of demos (cross-validation folds).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

#: floor of the residual variance, relative to each DoF's sample variance
RESIDUAL_FLOOR = 1e-8


def moment_sums(x: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    """Per-column ``[count, sum, sum of squares]`` of ``x - shift``.

    Args:
        x: ``(n, c)`` samples.
        shift: ``(c,)`` a common value near the data (avoids the cancellation of
            ``E[x^2] - E[x]^2`` far from 0).

    Returns:
        ``(3, c)``.
    """
    y = x - shift
    n = torch.full_like(x[0], float(x.shape[0]))
    return torch.stack([n, y.sum(0), y.pow(2).sum(0)])


#: a column whose variance is below this fraction of the largest column's is floored there
VARIANCE_FLOOR = 1e-10


def _moments(sums: torch.Tensor, shift: torch.Tensor) -> tuple:
    """``(variance (c,), mean square about 0 (c,))`` of each column from its sums."""
    n = sums[0].clamp_min(1)
    mean_y = sums[1] / n
    v = (sums[2] / n - mean_y.pow(2)).clamp_min(0)
    return v, v + (shift + mean_y).pow(2)


def floored_columns(sums: torch.Tensor, shift: torch.Tensor) -> list:
    """The columns in units far smaller than another's: their variance *and* their mean
    square are below ``VARIANCE_FLOOR`` of the largest column's variance, so
    :func:`variance_scale` floors them, and their regularizer and noise dwarf their
    variation (a DoF in micrometres next to one in metres). A column that merely hardly
    moves (a joint held near 0.5 rad) has a large mean square, and one within round-off
    of 0 (RMS below 1e-12 of the largest) is a constant: neither is reported.

    Args:
        sums: ``(3, c)`` (:func:`moment_sums`).
        shift: ``(c,)``.

    Returns:
        the column indices (empty when none).
    """
    v, ms = _moments(sums, shift)
    limit = VARIANCE_FLOOR * v.max()
    # values within round-off of 0 (RMS below 1e-12 of the largest) are a constant 0
    small = (v < limit) & (ms < limit) & (ms > 1e-24 * ms.max())
    return [int(i) for i in small.nonzero().flatten()]


def variance_scale(sums: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    """Per-column variance from :func:`moment_sums`.

    Falls back to the mean square, then 1, for a constant column, and is floored at
    ``VARIANCE_FLOOR`` (1e-10) times the largest column's (:func:`floored_columns`).

    Args:
        sums: ``(3, c)``.
        shift: ``(c,)`` the shift the sums were taken about.

    Returns:
        ``(c,)``.
    """
    v, ms = _moments(sums, shift)
    v = torch.where(v > 0, v, ms)                  # an exactly constant column: its scale
    v = torch.where(v > 0, v, torch.ones_like(v))
    return torch.maximum(v, VARIANCE_FLOOR * v.max())


def data_columns(trajectories, times, W: torch.Tensor, n_basis: int, fitted):
    """Per-DoF columns of the weights, samples, finite-difference velocities and residuals.

    Args:
        trajectories: M tensors ``(T_i, D)``.
        times: M tensors ``(T_i,)`` in seconds.
        W: ``(M, D*N)`` weights (DoF-major, eq. 8).
        n_basis: N.
        fitted: M tensors ``(T_i, D)``, each demo's own ProMP fit ``psi(z)^T w_i``.

    Returns:
        ``(weights (M*N, D), samples (sum T_i, D), velocities (sum (T_i - 1), D),
        residuals (sum T_i, D), W (M, D*N))``: the last, each weight on its own, gives the
        profile of :func:`weight_profile`.
    """
    D = trajectories[0].shape[1]
    dt, dev = W.dtype, W.device
    samples = torch.cat(list(trajectories)).to(dtype=dt, device=dev)
    vel = torch.cat([torch.diff(y, dim=0) / torch.diff(t)[:, None]
                     for y, t in zip(trajectories, times)]).to(dtype=dt, device=dev)
    w_cols = W.reshape(-1, D, n_basis).transpose(1, 2).reshape(-1, D)
    res = samples - torch.cat(list(fitted)).to(dtype=dt, device=dev)
    return w_cols, samples, vel, res, W


def data_shift(trajectories, times, W: torch.Tensor, n_basis: int, fitted) -> torch.Tensor:
    """``(4*D + D*N,)`` a common shift for :func:`data_sums`: the first weight, sample,
    velocity and residual of each DoF of the first demo, then its weights (pass the same for
    every shard or subset; arguments as :func:`data_columns`)."""
    cols = data_columns(trajectories[:1], times[:1], W[:1], n_basis, fitted[:1])
    return torch.cat([c[0] for c in cols])


def data_sums(trajectories, times, W: torch.Tensor, n_basis: int, fitted,
              shift: torch.Tensor) -> torch.Tensor:
    """Moment sums ``(3, 4*D + D*N)`` of the weights, samples, velocities and residuals of
    each DoF, then of each weight, about ``shift``, additive over shards and subsets of the
    demos (:func:`column_groups` slices them).

    Args:
        trajectories: M tensors ``(T_i, D)``.
        times: M tensors ``(T_i,)``.
        W: ``(M, D*N)``.
        n_basis: N.
        fitted: M tensors ``(T_i, D)`` (see :func:`data_columns`).
        shift: ``(4*D + D*N,)`` from :func:`data_shift`.
    """
    D = trajectories[0].shape[1]
    cols = data_columns(trajectories, times, W, n_basis, fitted)
    return torch.cat([moment_sums(c, shift[g]) for g, c in zip(column_groups(D, n_basis), cols)],
                     -1)


def column_groups(D: int, n_basis: int) -> list:
    """The column slices of :func:`data_sums`: the weights, samples, velocities and
    residuals of each DoF (D columns each), then each weight (``D*N`` columns).

    Args:
        D: DoFs.
        n_basis: N.
    """
    return [slice(i * D, (i + 1) * D) for i in range(4)] + [slice(4 * D, 4 * D + D * n_basis)]


def data_sums_per_demo(trajectories, times, W: torch.Tensor, n_basis: int, fitted,
                       shift: torch.Tensor) -> torch.Tensor:
    """:func:`data_sums` of each demo separately, ``(M, 3, 4*D + D*N)``, in one pass: the rows
    of the columns of :func:`data_columns` are summed into their demo (a subset's sums
    are the sum of its demos' rows).

    Args:
        trajectories: M tensors ``(T_i, D)``.
        times: M tensors ``(T_i,)``.
        W: ``(M, D*N)``.
        n_basis: N.
        fitted: M tensors ``(T_i, D)`` (see :func:`data_columns`).
        shift: ``(4*D + D*N,)`` from :func:`data_shift`.
    """
    D, M = trajectories[0].shape[1], len(trajectories)
    cols = data_columns(trajectories, times, W, n_basis, fitted)
    dev, dt = W.device, W.dtype
    T = torch.tensor([int(t.shape[0]) for t in trajectories], device=dev)
    demo = torch.arange(M, device=dev)
    owners = (demo.repeat_interleave(n_basis), demo.repeat_interleave(T),
              demo.repeat_interleave(T - 1), demo.repeat_interleave(T), demo)
    out = []
    for g, c, own in zip(column_groups(D, n_basis), cols, owners):
        y = c - shift[g]
        w = y.shape[1]
        n = torch.zeros(M, dtype=dt, device=dev).index_add_(
            0, own, torch.ones_like(y[:, 0]))[:, None].expand(M, w)
        s1 = torch.zeros(M, w, dtype=dt, device=dev).index_add_(0, own, y)
        s2 = torch.zeros(M, w, dtype=dt, device=dev).index_add_(0, own, y.pow(2))
        out.append(torch.stack([n, s1, s2], 1))
    return torch.cat(out, -1)


#: the smallest weight of :func:`weight_profile` (a weight whose demos agree exactly still
#: gets this fraction of its DoF's regularizer)
PROFILE_FLOOR = 1e-6


def weight_profile(sums: torch.Tensor, shift: torch.Tensor, D: int, n_basis: int,
                   dofs) -> torch.Tensor:
    """How a DoF's regularizer is spread over its N weights: each weight's variance across
    the demos divided by the mean of its DoF's (mean 1 over the DoF), for ``dofs``; 1
    elsewhere. The regularizer ``reg_covar`` times the DoF's weight variance then follows
    how much the demos vary along the movement (little at a common start, much where they
    differ) instead of being spread evenly over it, so the band of a DoF at rest is not
    widened by the range it moves over later.

    Args:
        sums: ``(3, D*N)`` moment sums of each weight (the last group of :func:`data_sums`).
        shift: ``(D*N,)``.
        D: DoFs.
        n_basis: N.
        dofs: the DoF indices to profile.

    Returns:
        ``(D*N,)`` factors, at least :data:`PROFILE_FLOOR` (1 for a DoF whose weights do not
        vary).
    """
    v = _moments(sums, shift)[0].reshape(D, n_basis)
    mean = v.mean(-1, keepdim=True)
    shape = torch.where(mean > 0, v / mean.clamp_min(1e-300), torch.ones_like(v))
    out = torch.ones_like(v)
    idx = torch.as_tensor(list(dofs), dtype=torch.long, device=v.device)
    out[idx] = shape[idx].clamp_min(PROFILE_FLOOR)
    return out.reshape(-1)


@dataclass
class Regularizers:
    """Absolute regularizers of one fit.

    Attributes:
        reg: ``(D*N,)`` added to every covariance diagonal in the M-step.
        obs_noise: ``(D,)`` default position observation-noise variances.
        velocity_noise: ``(D,)`` default velocity observation-noise variances.
        residual_var: ``(D,)`` variance of the demos' samples about their own fitted
            trajectories (the noise of a new recording around its ProMP trajectory).
        band_reg: ``(D*N,)`` the regularizer of the fitted covariances, profiled along the
            movement for some DoFs (:func:`weight_profile`), or None (``reg``). EM runs with
            ``reg`` (the mixture's partition does not depend on it); the difference is
            added to the covariances' diagonals after EM.
    """

    reg: torch.Tensor
    obs_noise: torch.Tensor
    velocity_noise: torch.Tensor
    residual_var: torch.Tensor
    band_reg: torch.Tensor | None = None


def scale_regularizers(sums: torch.Tensor, shift: torch.Tensor, n_basis: int,
                       reg_covar: float, obs_noise: float, scaling: str = "dof",
                       profiled=None) -> Regularizers:
    """Absolute regularizers from the relative hyper-parameters.

    Args:
        sums: ``(3, 4*D + D*N)`` from :func:`data_sums` (possibly all-reduced).
        shift: ``(4*D + D*N,)``.
        n_basis: N.
        reg_covar: with ``scaling="dof"`` a fraction of each DoF's weight variance;
            else absolute.
        obs_noise: with ``scaling="dof"`` a fraction of each DoF's sample (velocity)
            variance; else absolute.
        scaling: ``"dof"`` or ``"none"``.
        profiled: DoF indices whose fitted covariances' regularizer follows
            :func:`weight_profile` (``band_reg``; with ``scaling="dof"``: the inferred DoFs
            of an ``"auto"`` fit); None: none.

    Returns:
        :class:`Regularizers`.
    """
    D = sums.shape[-1] // (4 + n_basis)
    dt, dev = sums.dtype, sums.device
    groups = column_groups(D, n_basis)
    var = [variance_scale(sums[:, g], shift[g]) for g in groups[:4]]
    # the residual variance, floored relative to the sample variance (a perfect fit would
    # otherwise claim noise-free recordings)
    residual = torch.maximum(var[3], RESIDUAL_FLOOR * var[1])
    if scaling == "dof":
        reg = (reg_covar * var[0]).repeat_interleave(n_basis)
        band = None if not profiled else reg * weight_profile(
            sums[:, groups[4]], shift[groups[4]], D, n_basis, profiled)
        return Regularizers(reg, obs_noise * var[1], obs_noise * var[2], residual, band)
    if scaling != "none":
        raise ValueError(f"scaling must be 'dof' or 'none', got {scaling!r}")
    noise = torch.full((D,), float(obs_noise), dtype=dt, device=dev)
    return Regularizers(torch.full((D * n_basis,), float(reg_covar), dtype=dt, device=dev),
                        noise, noise.clone(), residual)
