"""Scoring the candidates of the ``"auto"`` selection (:mod:`.selection`) on held-out demos.

Held-out demos are read at common phases (:func:`interpolate`, :func:`held_out_queries`,
:func:`held_out_prefix_queries`), padded to one batch per prefix (:func:`stack_folds`) and
scored under every candidate at once (:func:`batched_scores`, equal to the per-candidate
:func:`predictive_score`).
"""

from __future__ import annotations

import dataclasses
import math

import torch

from ..core.conditioning import mixture_probs
from ..core.linalg import LOG_2PI
from ..core.mixture import coupling_factor
from ..core.noise_grid import condition_noise_grid
from ..core.observation_rows import (
    h_rows,
    h_times,
    h_vec,
    observed_blocks,
)
from ..core.trajectory import (
    moment_match,
    trajectory_mean,
    trajectory_var,
)
from .layout import Layout
from .posterior import condition_mixture


def interpolate(z: torch.Tensor, y: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """A demo's values at other phases, linear between its samples.

    Args:
        z: ``(T,)`` increasing sample phases.
        y: ``(T, C)`` values (NaN = missing: a grid phase next to a missing sample is
            missing).
        grid: ``(n,)`` phases in ``[z[0], z[-1]]``.

    Returns:
        ``(n, C)``.
    """
    if z.shape[0] == 1:
        return y.expand(grid.shape[0], -1).clone()
    j = torch.searchsorted(z, grid).clamp(1, z.shape[0] - 1)
    z0, z1 = z[j - 1], z[j]
    t = ((grid - z0) / (z1 - z0).clamp_min(torch.finfo(z.dtype).tiny)).clamp(0, 1)[:, None]
    return (1 - t) * y[j - 1] + t * y[j]


def held_out_queries(layout: Layout, demos, idx, n_points: int, prefix: float = 1.0):
    """Held-out queries of demos ``idx``: observe a prefix, score the whole demo.

    Every demo is observed at the same ``ceil(prefix * n_points)`` evenly spaced phases of
    ``[0, prefix]`` (the density of ``n_points`` per demo) and scored at ``n_points``
    evenly spaced phases of ``[0, 1]``, its values linearly interpolated between its
    samples (:func:`interpolate`): queries at common phases share the products with the
    observation rows (:func:`batched_scores` computes them once per fold). Returns
    ``(Zo (B, n_o), V (B, n_o, P), Zs (B, n_s), truth (B, n_s, Q))``, ``B = len(idx)``.
    """
    return held_out_prefix_queries(layout, demos, idx, n_points, (prefix,))[0]


def held_out_prefix_queries(layout: Layout, demos, idx, n_points: int, prefixes) -> list:
    """:func:`held_out_queries` of demos ``idx`` for each of several ``prefixes``; the
    demos' phases and scored values (the same for every prefix) are computed once.

    Args:
        layout: the model's layout (observed and inferred DoFs, dtype).
        demos: the demonstrations.
        idx: the B held-out demo indices.
        n_points: observed density and scored samples per demo.
        prefixes: the observed fractions of each demo, in (0, 1].

    Returns:
        one ``(Zo (B, n_o), V (B, n_o, P), Zs (B, n_s), truth (B, n_s, Q))`` per prefix.
    """
    obs, inf = layout.observed, layout.inferred
    dt = layout.basis.centers.dtype
    every = demos.phases()
    phases = [every[i].to(dt) for i in idx]
    ys = [demos.trajectories[i].to(dt) for i in idx]
    zs = torch.linspace(0, 1, n_points, dtype=dt)
    B = len(idx)
    truth = torch.stack([interpolate(z, y[:, inf], zs) for z, y in zip(phases, ys)])
    Zs = zs.expand(B, -1).clone()
    out = []
    for prefix in prefixes:
        zo = torch.linspace(0, float(prefix), max(1, math.ceil(prefix * n_points)), dtype=dt)
        V = torch.stack([interpolate(z, y[:, obs], zo) for z, y in zip(phases, ys)])
        out.append((zo.expand(B, -1).clone(), V, Zs.clone(), truth.clone()))
    return out


def held_out_prediction(layout: Layout, log_weights, means, covs, Z, V, Zs):
    """Predictive Gaussian marginals of the inferred DoFs of held-out demos.

    Conditions the mixture on the observed DoFs (eq. 5, 16-18) and returns the
    moment-matched mixture of the conditioned components' predictive marginals (eq. 19 plus
    the recording noise ``layout.residual_var``).

    Args:
        layout: the layout, with the noise to use in ``obs_noise`` / ``residual_var``.
        log_weights: ``(K,)``.
        means: ``(K, d)``.
        covs: ``(K, d, d)``.
        Z: ``(B, n)`` phases of the observations (padding holds valid phases).
        V: ``(B, n, P)`` observed values, NaN = padding.
        Zs: ``(B, n_s)`` phases of the predictions.

    Returns:
        ``(mean, var)``, each ``(B, n_s, Q)``.

    Raises:
        torch.linalg.LinAlgError, ValueError: the conditioning is numerically impossible.
    """
    post = condition_mixture(layout, log_weights, means, covs, torch.zeros_like(log_weights),
                             Z, V)
    dist = post.trajectory(Zs, dofs=layout.inferred, mode="mixture", predictive=True)
    return dist.mean, dist.var.clamp_min(torch.finfo(means.dtype).tiny)


def predictive_score(layout: Layout, log_weights, means, covs, Z, V, Zs, truth) -> float:
    """Sum of held-out predictive log-densities of the inferred DoFs.

    Args:
        layout: the layout, with the noise to use in ``obs_noise`` / ``residual_var``.
        log_weights: ``(K,)``.
        means: ``(K, d)``.
        covs: ``(K, d, d)``.
        Z: ``(B, n)`` phases of the observations (padding holds valid phases).
        V: ``(B, n, P)`` observed values, NaN = padding.
        Zs: ``(B, n_s)`` phases of the scored entries.
        truth: ``(B, n_s, Q)`` inferred values, NaN = padding.

    Returns:
        the sum over present entries of ``log N(truth; mean, var)``, or ``-inf`` when the
        conditioning is numerically impossible.
    """
    try:
        mean, var = held_out_prediction(layout, log_weights, means, covs, Z, V, Zs)
    except (torch.linalg.LinAlgError, ValueError):
        return -math.inf
    ok = ~torch.isnan(truth)
    r2 = (torch.nan_to_num(truth) - mean).pow(2) / var
    ll = -0.5 * (r2 + var.log() + LOG_2PI)
    val = float(ll[ok].sum())
    return val if math.isfinite(val) else -math.inf


def stack_folds(queries: list) -> tuple:
    """Pad the per-fold queries of :func:`held_out_queries` to one ``(F, B, n, ...)`` batch.

    Args:
        queries: F tuples ``(Zo (B_f, n_o), V (B_f, n_o, P), Zs (B_f, n_s),
            truth (B_f, n_s, Q))``.

    Returns:
        ``(Zo (F, B, n_o), V (F, B, n_o, P), Zs (F, B, n_s), truth (F, B, n_s, Q))``
        with the largest ``B_f``, ``n_o`` and ``n_s`` of the folds; padded entries are
        never scored (missing truth).
    """
    F = len(queries)
    B = max(q[0].shape[0] for q in queries)
    no = max(q[0].shape[1] for q in queries)
    ns = max(q[2].shape[1] for q in queries)
    Z0, V0, _, T0 = queries[0]
    Zo, Zs = torch.ones(F, B, no, dtype=Z0.dtype), torch.ones(F, B, ns, dtype=Z0.dtype)
    V = torch.full((F, B, no, V0.shape[-1]), math.nan, dtype=V0.dtype)
    truth = torch.full((F, B, ns, T0.shape[-1]), math.nan, dtype=T0.dtype)
    for f, (zo, v, zs, t) in enumerate(queries):
        b, k, j = zo.shape[0], zo.shape[1], zs.shape[1]
        Zo[f, :b, :k], V[f, :b, :k], Zs[f, :b, :j], truth[f, :b, :j] = zo, v, zs, t
        # rows beyond B_f repeat the fold's first query, unscored: common phases stay common
        Zo[f, b:, :k], V[f, b:, :k], Zs[f, b:, :j] = zo[:1], v[:1], zs[:1]
    return Zo, V, Zs, truth


def batched_scores(layout: Layout, log_weights, means, scatters, weight_var, grid, Z, V,
                   Zs, truth, noise_grid, scale_grid=(1.0,)) -> torch.Tensor:
    """:func:`predictive_score` of every candidate, all folds and held-out demos at once.

    A candidate covariance is ``Sigma(s, r) = (1 - s) S_k + s blockdiag(S_k) + r
    diag(weight_var)`` (:func:`~torchpromp.core.mixture.coupling_factor`), *linear* in
    ``(1 - s, r)``: the products with the observation rows ``H`` are formed once per fold
    and structure and combined per candidate, and every noise multiple comes from one
    eigendecomposition per candidate (:func:`~torchpromp.core.noise_grid.
    condition_noise_grid`). A correction ``c`` of the conditioned variances
    (``min(prior, c posterior)``) changes no mean and no recognition, so it costs no
    further factorization. Candidates are processed in chunks of at most
    ``SCORE_CHUNK_BYTES`` per intermediate (one eigendecomposition call, one pass of the
    mixture moments per chunk); the variances of the conditioned components are the same
    for queries at common phases, so their mixture (eq. 19) is one contraction with
    ``p(k | y*)``. The result equals the loop of :func:`predictive_score`.

    Args:
        layout: the layout; ``residual_var`` is the unit noise (of ``y*`` and of a new
            recording of the inferred DoFs).
        log_weights: ``(F, K)`` per-fold log component weights.
        means: ``(F, K, d)`` per-fold means.
        scatters: ``(F, K, d, d)`` per-fold covariances before shrinkage and ``reg``.
        weight_var: ``(d,)`` each weight's DoF variance.
        grid: the C candidates ``(reg, shrinkage)``.
        Z: ``(F, B, n_o)`` phases of the observations (:func:`stack_folds`).
        V: ``(F, B, n_o, P)`` observed values, NaN = missing.
        Zs: ``(F, B, n_s)`` phases of the scored entries.
        truth: ``(F, B, n_s, Q)`` inferred values, NaN = not scored.
        noise_grid: the G noise multiples ``v``.
        scale_grid: the S corrections ``c`` of the conditioned variances.

    Returns:
        ``(S, G, C)`` sums of held-out log-densities (``-inf`` where not finite).
    """
    dev, dt = scatters.device, scatters.dtype
    D, N = layout.n_dofs, layout.n_basis
    inf = torch.as_tensor(layout.inferred, dtype=torch.long, device=dev)
    Q = int(inf.shape[0])
    Z, Zs = Z.to(dev), Zs.to(dev)
    _, obs = layout.observations(Z, V.to(dev))
    phi = obs.phi * obs.mask.to(dt)[..., None]                             # (F, B, m, N)
    if bool(obs.mask.all()) and bool((Z == Z[:1, :1]).all()):
        phi = phi[:1, :1]             # common phases: H products once per fold, not query
    blocks, pos = observed_blocks(obs.dof_idx)
    rows = h_rows(phi, pos, blocks.shape[0])
    common = bool((Zs == Zs[:1, :1]).all())
    phi_out = layout.basis(Zs[:1, :1] if common else Zs)                  # (F, B, n, N)
    n = phi_out.shape[-2]
    cov = scatters[:, None]                                                # (F, 1, K, d, d)
    within = cov * coupling_factor(1.0, D, N, dt, dev)
    reg = torch.diag_embed(weight_var.to(dt))[None, None, None]          # (1, 1, 1, d, d)

    def hsh(c):                                          # H c H^T: (F, B, K', m, m)
        return torch.einsum("...kif,...jf->...kij",
                            h_times(phi, c, obs.dof_idx, D, N, blocks), rows)

    A_within, A_reg = hsh(within), hsh(reg)
    A_cross = hsh(cov) - A_within
    X = h_times(phi, cov, obs.dof_idx, D, N, inf)                         # (F, B, K, m, QN)
    X = torch.einsum("...kmqn,...tn->...kmtq", X.reshape(*X.shape[:-1], Q, N),
                     phi_out).flatten(-2)                                  # (F, B, K, m, nQ)
    mean_0 = trajectory_mean(means[:, None], phi_out, inf, D, N)         # (F, B, K, n, Q)
    var_within = trajectory_var(within, None, phi_out, inf, D, N)
    var_reg = trajectory_var(reg, None, phi_out, inf, D, N)
    r = torch.where(obs.mask[..., None, :], obs.y[..., None, :]
                    - h_vec(phi, means[:, None], obs.dof_idx, D, N),
                    torch.zeros((), dtype=dt, device=dev))                 # (F, B, K, m)
    unit_noise = obs.noise.diagonal(dim1=-2, dim2=-1)[..., None, :]
    mask = obs.mask[..., None, :].expand(r.shape)
    v = torch.as_tensor(noise_grid, dtype=dt, device=dev)
    G, S, C = v.numel(), len(scale_grid), len(grid)
    recording = (v[:, None] * layout.residual_var[inf]).repeat(1, n)      # (G, n*Q)
    logw = log_weights[:, None]                                            # (F, 1, K)
    target = torch.nan_to_num(truth.to(dev)).flatten(-2)                   # (F, B, n*Q)
    ok = ~torch.isnan(truth.to(dev)).flatten(-2)
    zero = torch.zeros((), dtype=dt, device=dev)
    corrected = [dataclasses.replace(layout, conditional_scale=float(c)) for c in scale_grid]
    out = torch.empty(S, G, C, dtype=dt)
    # candidates in chunks: one eigendecomposition call and one pass of the mixture moments
    # for a chunk (the largest intermediates are (G, c, F, B, K, n*Q))
    per_candidate = G * r[..., 0].numel() * n * Q * dt.itemsize
    step = max(1, min(C, int(SCORE_CHUNK_BYTES // max(per_candidate, 1))))
    for c0 in range(0, C, step):
        cs = grid[c0:c0 + step]
        keep = torch.tensor([1.0 - sh for _, sh in cs], dtype=dt, device=dev)  # 1 - s
        rg = torch.tensor([r_ for r_, _ in cs], dtype=dt, device=dev)
        kb, rb = keep.reshape(-1, *([1] * A_within.ndim)), rg.reshape(-1, *([1] * A_within.ndim))
        # the candidates' H Sigma(s, r) H^T, linear in (1 - s, r): (c, F, B, K, m, m)
        res = condition_noise_grid(A_within + kb * A_cross + rb * A_reg, X, r, unit_noise,
                                   mask, v)
        # X of Sigma(s, r) is (1 - s) X: the gain is linear in it, the reduction quadratic
        kg = keep.reshape(1, -1, *([1] * (res.gain.ndim - 2)))
        gain, reduction = kg * res.gain, kg.pow(2) * res.reduction      # (G, c, F, B, K, nQ)
        probs = mixture_probs(logw, res.log_likelihood)                  # (G, c, F, B, K)
        mean_k = mean_0.flatten(-2) + gain
        prior_k = var_within.flatten(-2) + rb[..., 0] * var_reg.flatten(-2)  # (c, F, B, K, nQ)
        var_k = prior_k - reduction
        # the mixture's moments (eq. 16, 19): the spread of the component means once, the
        # components' variances per correction c, weighted by p(k | y*)
        mean, spread = moment_match(probs, mean_k.unsqueeze(-2), zero)   # (G, c, F, B, 1, nQ)
        mean, spread = mean.squeeze(-2), spread.squeeze(-2)
        within_var = torch.stack([torch.einsum("...k,...kx->...x", probs,
                                               fix.conditional_var(prior_k, var_k))
                                  for fix in corrected])                 # (S, G, c, F, B, nQ)
        var = within_var + spread + recording.reshape(1, G, 1, 1, 1, -1)
        var = var.clamp_min(torch.finfo(dt).tiny)
        ll = -0.5 * ((target - mean).pow(2) / var + var.log() + LOG_2PI)
        tot = torch.where(ok, ll, zero).sum((-3, -2, -1))                 # (S, G, c)
        out[:, :, c0:c0 + len(cs)] = torch.where(torch.isfinite(tot), tot,
                                                 torch.full_like(tot, -math.inf)).cpu()
    return out


#: bound on the largest intermediate of one chunk of candidates in :func:`batched_scores`
SCORE_CHUNK_BYTES = 2**20


def candidate_covariances(structured, shrinkage: float, reg: float, weight_var, D: int,
                          N: int) -> torch.Tensor:
    """A candidate's covariances ``(1 - s) S + s blockdiag(S) + r diag(weight_var)``.

    Args:
        structured: ``(..., K, d, d)`` covariances (after a low-rank structure, if any).
        shrinkage: ``s``.
        reg: ``r``.
        weight_var: ``(d,)``.
        D: the number of DoFs.
        N: basis functions per DoF.

    Returns:
        ``(..., K, d, d)``.
    """
    return (structured * coupling_factor(shrinkage, D, N, structured.dtype, structured.device)
            + torch.diag_embed(reg * weight_var))


def noise_layout(layout: Layout, scale: float, residual_var: torch.Tensor,
                 conditional_scale: float = 1.0) -> Layout:
    """``layout`` with ``scale * residual_var`` as observation and recording noise and the
    correction ``conditional_scale`` of conditioned variances."""
    return Layout(layout.basis, layout.dof_names, layout.observed, scale * residual_var,
                  layout.velocity_noise, layout.duration, scale * residual_var,
                  conditional_scale)
