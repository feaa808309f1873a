"""The observation model of eq. (9): which weights an observation sees, its value, its noise.

An observed sequence ``y*`` of n time steps of P DoFs (positions and optionally velocities)
becomes ``m`` entries, each a basis row ``phi_j`` (N,) acting on the weights of DoF
``d_j`` (the DoF-major layout of eq. 8), its value, whether it is present (NaN = missing)
and the noise covariance ``Sigma_y*`` of all entries. ``H`` itself is never built.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .basis import RBFBasis
from .cache_keys import version
from .compression import MIN_STEPS_PER_BASIS, compress_positions, may_be_exact
from .observation_inputs import as_phase, as_tensor, max_magnitude
from .shapes import broadcast_shapes

#: (DoF tuple, repeats, device) -> the ``dof_idx`` tensor of :func:`build_observations`
#: (reused so that per-DoF-set caches downstream are hit; bounded)
_DOF_IDX_CACHE: dict = {}


@dataclass
class Observations:
    """Entries of ``y*`` (``m = n * P`` per kind, time-major).

    Attributes:
        phi: ``(..., m, N)`` basis row of each entry.
        dof_idx: ``(m,)`` long, the DoF of each entry.
        y: ``(..., m)`` values (NaN where missing).
        mask: ``(..., m)`` bool, True where present.
        noise: ``(m, m)`` or ``(..., m, m)`` noise covariance ``Sigma_y*``.
        rows: ``(U, N)`` the distinct basis rows of the entries when many queries share
            few phases (``phi[..., j, :] == rows[row_idx[..., j]]``), else None.
        row_idx: ``(..., m)`` long index of each entry's row in ``rows``, or None.
        log_constant: ``(...)`` for entries compressed to their sufficient statistics
            (:func:`~torchpromp.core.compression.compress_positions`): the term that turns
            their log-likelihood into that of the original sequence (eq. 18); else None.
    """

    phi: torch.Tensor
    dof_idx: torch.Tensor
    y: torch.Tensor
    mask: torch.Tensor
    noise: torch.Tensor
    rows: torch.Tensor | None = None
    row_idx: torch.Tensor | None = None
    log_constant: torch.Tensor | None = None


def noise_matrix(noise, P: int, n: int, default: torch.Tensor, what: str = "noise"):
    """Noise covariance of one time step's P entries, or of all n*P entries.

    Args:
        noise: None (then ``diag(default)``), a scalar, ``(P,)`` per DoF, ``(P, P)`` per
            time step or ``(..., n*P, n*P)`` for the whole sequence (time-major).
        P: DoFs per time step.
        n: time steps.
        default: ``(P,)`` default variances.
        what: name used in error messages.

    Returns:
        ``(matrix, whole_sequence)``: ``(P, P)`` and False, or ``(..., n*P, n*P)`` and True.
    """
    dt, dev = default.dtype, default.device
    if noise is None:
        return torch.diag(default), False
    nz = as_tensor(noise, dt, dev, what)
    if not bool(torch.isfinite(nz).all()) or (nz.ndim <= 1 and bool((nz < 0).any())):
        raise ValueError(f"{what}: must be finite and non-negative")
    if nz.ndim == 0:
        return nz * torch.eye(P, dtype=dt, device=dev), False
    if nz.ndim == 1 and nz.shape[0] == P:
        return torch.diag(nz), False
    if nz.ndim == 2 and nz.shape == (P, P):
        return nz, False
    if nz.ndim >= 2 and nz.shape[-2:] == (n * P, n * P):
        return nz, True
    raise ValueError(f"{what}: expected a scalar, ({P},) per DoF, ({P}, {P}) per time step "
                     f"or ({n * P}, {n * P}) for the whole sequence; got {tuple(nz.shape)}")


def entry_variances(noise, P: int, n: int, default: torch.Tensor):
    """The noise variance of each of the ``n * P`` entries when the noise is independent
    across entries (a diagonal :func:`noise_matrix`), else None.

    Args:
        noise: as :func:`noise_matrix` (checked there).
        P: DoFs per time step.
        n: time steps.
        default: ``(P,)`` default variances.

    Returns:
        ``(n, P)`` variances (time-major, as the entries), or None: noise correlated across
        the DoFs of a step or across steps, or whole-sequence noise with query dims.
    """
    matrix, whole = noise_matrix(noise, P, n, default)
    if whole and matrix.ndim > 2:
        return None
    var = matrix.diagonal()
    if int(torch.count_nonzero(matrix)) != int(torch.count_nonzero(var)):
        return None                                 # a nonzero entry off the diagonal
    return var.reshape(n, P) if whole else var.expand(n, P)


def _batch_shape(z: torch.Tensor, kinds: list) -> torch.Size:
    """The query batch shape of the phases, the values (velocities) and whole-sequence
    noise matrices: their leading dims, broadcast, or a ``ValueError`` naming them."""
    shapes = {"phase": z.shape[:-1]}
    for kind, v, R, _, full in kinds:
        shapes[kind] = v.shape[:-2]
        if full and R.ndim > 2:
            shapes[kind + " noise"] = R.shape[:-2]
    if all(sh == z.shape[:-1] for sh in shapes.values()):
        return z.shape[:-1]
    try:
        batch = broadcast_shapes(*shapes.values())
    except RuntimeError:
        batch = None
    if batch is None or math.prod(batch) == 0:
        given = ", ".join(f"{k} {tuple(sh)}" for k, sh in shapes.items())
        raise ValueError(f"the leading (query batch) dims do not broadcast or are empty: "
                         f"{given}; give each query's phases, values and noise with the same "
                         "leading dims (or leave them out where one serves all)")
    return batch


def _checked_kind(kind, vals, nse, default, n, dof_list, dof_names, duration, dt, dev):
    """``(kind, v (..., n, P), R (P, P) or whole, complete, full)`` of one kind of
    observation (``"values"`` or ``"velocities"``), or a clear error naming the time step
    and DoF of a bad entry."""
    P = len(dof_list)
    v = as_tensor(vals, dt, dev, kind)
    if v.ndim == 1 and P == 1 and n == v.shape[0]:
        v = v[:, None]
    if v.ndim == 1 and n == 1 and v.shape[0] == P:
        v = v[None]
    if v.ndim < 2 or v.shape[-1] != P:
        whole = (v.ndim >= 2 and v.shape[-1] == len(dof_names) and P < len(dof_names))
        hint = (f" (all {len(dof_names)} DoFs of a recording: give only the DoFs above, "
                f"e.g. y[:, model.observed], or name them with dofs=...)" if whole else "")
        raise ValueError(f"{kind}: expected shape (..., n, {P}) for DoFs "
                         f"{[dof_names[d] for d in dof_list]}, got {tuple(v.shape)}{hint}")
    if v.shape[-2] != n:
        raise ValueError(f"{kind}: {v.shape[-2]} time steps but phase has {n}")
    # a finite sum of squares: no NaN (missing), no inf (refused) and no value whose
    # square overflows (refused: eq. 18 would be NaN); else the entry-wise checks
    complete = math.isfinite(float((v * v).sum().detach()))
    if not complete and bool(torch.isinf(v).any()):
        idx = torch.isinf(v).nonzero()[0].tolist()
        raise ValueError(f"{kind}: inf at index {idx} (query..., time step, DoF "
                         f"{dof_names[dof_list[idx[-1]]]!r})")
    if not complete:
        huge = v.abs() > max_magnitude(v.dtype)
        if bool(huge.any()):
            idx = huge.nonzero()[0].tolist()
            raise ValueError(f"{kind}: {float(v[tuple(idx)]):.3g} at index {idx} (query..., "
                             f"time step, DoF {dof_names[dof_list[idx[-1]]]!r}) is too "
                             f"large: its square overflows {v.dtype}. Give the values "
                             "in the units of the demonstrations")
    if kind != "values" and not (duration > 0 and duration < float("inf")):
        raise ValueError(f"duration must be a positive finite number of seconds, "
                         f"got {duration}")
    R, full = noise_matrix(nse, P, n, default, kind + " noise")  # (P, P) per step
    return kind, v, R, complete, full


def build_observations(basis: RBFBasis, phase, dof_list: list[int], dof_names: list[str],
                       values=None, noise=None, default_noise=None, velocities=None,
                       velocity_noise=None, default_velocity_noise=None,
                       duration: float = 1.0, compress: float | None = None) -> Observations:
    """The entries of ``y*`` for eq. (9) from user arrays.

    Args:
        basis: the model's basis.
        phase: ``(..., n)`` phases of the observations.
        dof_list: the P observed DoF indices.
        dof_names: all D DoF names (for error messages).
        values: ``(..., n, P)`` positions; NaN = missing.
        noise: None (``default_noise``), a scalar, ``(P,)`` per DoF, ``(P, P)`` per time
            step or ``(..., n*P, n*P)`` for the whole sequence (see :func:`noise_matrix`).
        default_noise: ``(P,)`` default position noise variances.
        velocities: optional ``(..., n, P)`` velocities (units per second).
        velocity_noise: as ``noise``, for velocities.
        default_velocity_noise: ``(P,)``.
        duration: seconds per unit phase (velocity = ``psi'(z)^T w / duration``).
        compress: None, or a bound on the predicted variance ``phi^T Sigma phi`` of every
            entry: then a long position sequence (more than ``MIN_STEPS_PER_BASIS * N``
            time steps) whose noise is independent across entries is replaced by its
            ``N * P`` sufficient pseudo-observations
            (:func:`~torchpromp.core.compression.compress_positions`), unless some noise
            variance could count as exact for
            :func:`~torchpromp.core.conditioning.check_exact_observations` (whose
            errors then decide); the caller must add ``log_constant`` to the
            log-likelihood.

    Returns:
        :class:`Observations`.
    """
    dt, dev = basis.centers.dtype, basis.centers.device
    P = len(dof_list)
    N = basis.n_basis
    z = as_phase(phase, dt, dev)
    if z.shape[-1] == 0:
        raise ValueError(f"phase: no observations (shape {tuple(z.shape)}); conditioning needs "
                         "at least one observed time step (the prior is model.trajectory)")
    if z.numel() == 0:
        raise ValueError(f"phase: an empty batch of queries (shape {tuple(z.shape)}); "
                         "condition at least one query")
    n = z.shape[-1]
    kinds = []
    for kind, vals, nse, default in (("values", values, noise, default_noise),
                                     ("velocities", velocities, velocity_noise,
                                      default_velocity_noise)):
        if vals is not None:
            kinds.append(_checked_kind(kind, vals, nse, default, n, dof_list, dof_names,
                                       duration, dt, dev))
    if not kinds:
        raise ValueError("no observations: give values (and/or velocities)")
    _refuse_exact_excess(kinds, n, N, dof_list, dof_names)
    batch = _batch_shape(z, kinds)
    if compress is not None and len(kinds) == 1 and kinds[0][0] == "values":
        out = _compressed(basis, z, kinds[0], dof_list, float(compress))
        if out is not None:
            return out
    # the noise of all n steps: block diagonal over the steps unless given whole
    kinds = [(kind, v, R if full or n == 1 else torch.block_diag(*([R] * n)), complete)
             for kind, v, R, complete, full in kinds]
    table = shared_phases(z, P * len(kinds), math.prod(batch))
    rows, row_idx, phis, ys, Rs, masks = [], [], [], [], [], []
    for kind, v, R, complete in kinds:
        if table is not None:                  # the basis at the distinct phases, gathered
            zu, inv = table
            r = basis(zu) if kind == "values" else basis.derivative(zu) / duration
            ix = (inv + len(rows) * zu.shape[0]).expand(*batch, n)
            row_idx.append(ix.unsqueeze(-1).expand(*batch, n, P).reshape(*batch, n * P))
            rows.append(r)
        else:
            if kind == "values" and z.ndim == 1 and n == 1 and not batch \
                    and not z.requires_grad:
                # one query at one phase: N numbers without torch ops, repeated per DoF
                phis.append(torch.stack([basis.row(float(z))] * P))
            else:
                phi = basis.derivative(z) / duration if kind != "values" else basis(z)
                phi = phi.expand(*batch, n, N)
                phis.append(phi.unsqueeze(-2).expand(*batch, n, P, N).reshape(*batch, n * P, N))
        ys.append(v.expand(*batch, n, P).reshape(*batch, n * P))
        masks.append(torch.ones(ys[-1].shape, dtype=torch.bool, device=dev) if complete
                     else ~torch.isnan(ys[-1]))
        Rs.append(R)
    if table is not None:
        rows = torch.cat(rows) if len(rows) > 1 else rows[0]
        row_idx = torch.cat(row_idx, -1) if len(row_idx) > 1 else row_idx[0]
        phi = rows.index_select(0, row_idx.reshape(-1)).reshape(*row_idx.shape, N)
    else:
        rows = row_idx = None
        phi = torch.cat(phis, -2) if len(phis) > 1 else phis[0]
    y = torch.cat(ys, -1) if len(ys) > 1 else ys[0]
    mask = torch.cat(masks, -1) if len(masks) > 1 else masks[0]
    R = torch.block_diag(*Rs) if len(Rs) > 1 and all(r.ndim == 2 for r in Rs) else Rs[0]
    if len(Rs) > 1 and R.shape[-1] != y.shape[-1]:
        raise ValueError("a full sequence noise matrix cannot be combined with velocities")
    return Observations(phi, entry_dofs(dof_list, y.shape[-1] // P, dev), y, mask, R, rows,
                        row_idx)


def _refuse_exact_excess(kinds: list, n: int, N: int, dof_list: list[int],
                         dof_names: list[str]) -> None:
    """Refuse more than N observed entries of one DoF with noise variance exactly 0.

    Each entry of a DoF (a position or a velocity) is a row of ``H`` in the N weights of
    that DoF (eq. 9), so more than N exact ones make ``H Sigma H^T + Sigma_y``
    singular whatever the prior: the error of
    :func:`~torchpromp.core.conditioning.check_exact_observations`, given here before
    the ``(n P)^2`` innovation matrix is formed (10,000 exact samples would need GBs).
    """
    counts = None
    for _, v, R, _, full in kinds:
        d = R.diagonal(dim1=-2, dim2=-1)                          # (..., n P) or (..., P)
        zero = d.reshape(*d.shape[:-1], n if full else 1, -1) == 0     # (..., n | 1, P)
        if not bool(zero.any()):
            continue
        c = (zero & ~torch.isnan(v)).sum(-2)                                   # (..., P)
        counts = c if counts is None else counts + c
    if counts is None or int(counts.max()) <= N:
        return
    idx = (counts > N).nonzero()[0].tolist()
    query = f" (query {tuple(idx[:-1])})" if len(idx) > 1 else ""
    raise ValueError(
        f"noise: {int(counts[tuple(idx)])} observed entries of DoF "
        f"{dof_names[dof_list[idx[-1]]]!r}{query} have zero noise, more than "
        f"its {N} basis weights: exact observations cannot outnumber the basis weights "
        "of a DoF (the innovation covariance H Sigma H^T + Sigma_y would be singular). "
        "Give a noise variance > 0 (e.g. the model's obs_noise_, the default)")


def _compressed(basis: RBFBasis, z: torch.Tensor, kind: tuple, dof_list: list[int],
                bound: float) -> Observations | None:
    """:func:`compressed_observations` of one kind's entries, or None where the noise is
    correlated across entries (``R`` not diagonal, or given for the whole sequence)."""
    _, v, R, complete, full = kind
    if full or not torch.equal(R, torch.diag(R.diagonal())):
        return None
    return compressed_observations(basis, z, v, R.diagonal(), dof_list, bound,
                                   None if complete else ~torch.isnan(v))


def compressed_observations(basis: RBFBasis, z: torch.Tensor, values: torch.Tensor,
                            var: torch.Tensor, dof_list: list[int], bound: float,
                            mask: torch.Tensor | None = None) -> Observations | None:
    """The :class:`Observations` of a position sequence compressed to ``N * P``
    pseudo-observations with unit noise (:func:`~.compression.compress_positions`), with
    ``log_constant`` set.

    Args:
        basis: the model's basis.
        z: ``(..., n)`` checked phases.
        values: ``(..., n, P)`` positions of the DoFs ``dof_list`` (NaN where ``mask`` is
            False).
        var: ``(P,)`` or ``(..., P)`` noise variances, independent across entries.
        dof_list: the P DoF indices.
        bound: :func:`~.compression.predicted_var_bound` of the prior.
        mask: ``(..., n, P)`` bool, True where observed; None: all.

    Returns:
        the compressed :class:`Observations`, or None: a sequence of at most
        ``MIN_STEPS_PER_BASIS * N`` steps, noise that could count as exact (the
        exact-observation checks of the full form then decide), or fewer than N observed
        entries of a DoF in some query.
    """
    N, dev = basis.n_basis, values.device
    if z.shape[-1] <= MIN_STEPS_PER_BASIS * N or may_be_exact(var, bound):
        return None
    one = torch.ones((), dtype=torch.bool, device=dev)
    out = compress_positions(basis(z), values, one.expand(values.shape) if mask is None
                             else mask, var)
    if out is None:
        return None
    phi, y, const = out
    return Observations(phi, entry_dofs(dof_list, N, dev), y, one.expand(y.shape),
                        torch.eye(y.shape[-1], dtype=y.dtype, device=dev),
                        log_constant=const)


def shared_phases(z: torch.Tensor, per_phase: int, n_queries: int):
    """The distinct phases of a batch of queries, when conditioning profits from them.

    Many queries observed at few distinct phases (e.g. samples of demos on one time grid)
    share their basis rows, and the innovation blocks ``H Sigma H^T`` between entries can
    be gathered from the table of all distinct (row, DoF) pairs instead of being computed
    per query. That pays when the table (``(U * per_phase)^2`` entries) is no larger than
    the per-query blocks (``n_queries * (n * per_phase)^2``).

    Args:
        z: ``(..., n)`` checked phases.
        per_phase: entries per phase (P DoFs times the number of kinds).
        n_queries: the number of queries (the batch size).

    Returns:
        ``(zu (U,), inv (..., n) long)`` with ``z == zu[inv]``, or None (a single query, or
        too many distinct phases).
    """
    n = z.shape[-1]
    if z.ndim < 2 or n_queries < 2:
        return None
    zu, inv = torch.unique(z, sorted=True, return_inverse=True)
    if (zu.shape[0] * per_phase) ** 2 > n_queries * (n * per_phase) ** 2:
        return None
    return zu, inv


def entry_dofs(dof_list: list[int], repeats: int, device) -> torch.Tensor:
    """``dof_idx`` of entries time-major over the DoFs ``dof_list``, ``repeats`` times.

    The same (cached, read-only) tensor for the same arguments.

    Args:
        dof_list: the P DoF indices.
        repeats: the number of time steps (times kinds).
        device: the tensor's device.

    Returns:
        ``(repeats * P,)`` long.
    """
    key = (tuple(dof_list), int(repeats), str(device))
    hit = _DOF_IDX_CACHE.get(key)
    if hit is not None and version(hit[0]) == hit[1]:
        return hit[0]
    if len(_DOF_IDX_CACHE) > 256:
        _DOF_IDX_CACHE.clear()
    t = torch.as_tensor(list(dof_list) * int(repeats), dtype=torch.long, device=device)
    _DOF_IDX_CACHE[key] = (t, version(t))
    return t
