"""Regularization chosen from the data: ``reg_covar="auto"`` and ``obs_noise="auto"``.

With 5-20 demos per task in 100-500 weight dimensions, the cross-covariance between the
observed and inferred DoFs is mostly estimation noise, and conditioning amplifies it. The
amounts of regularization are therefore chosen per fit by the **held-out predictive
log-likelihood of the inferred DoFs given the observed ones** (k-fold over the demos):

* ``reg``: the fraction of each DoF's weight variance added to the covariance diagonals;
* ``shrinkage``: ``s`` in ``(1 - s) Sigma + s blockdiag(Sigma)``, how much of the
  estimated coupling *between* DoFs is trusted (``s = 1``: none, conditioning on the human
  leaves the robot at its prior; see :func:`~torchpromp.core.mixture.coupling_factor`);
* ``noise``: the multiple of the residual variance of the demos about their own ProMP fits
  used as observation noise of ``y*`` and as the noise of a new recording.

For a fold, the component statistics are recomputed without its demos from the
responsibilities of a provisional full-data EM fit (one masked M-step, eq. 13-15), so the
selection costs one conditioning per (fold, candidate), not one EM per candidate. Each
held-out demo is conditioned on its observed DoFs (at up to ``n_points`` samples) and its
inferred DoFs are scored at up to ``n_points`` samples under the predictive Gaussian
marginals (weight uncertainty plus noise): the score is the mean log-density per entry.
When the coupling carries no signal, large ``shrinkage`` wins and the prior is recovered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..core.linalg import LOG_2PI
from ..core.mixture import coupling_factor, estimate_gaussian_parameters
from .layout import Layout
from .posterior import condition_mixture

#: candidate ``reg_covar`` fractions of each DoF's weight variance (decades)
REG_GRID = (1e-3, 1e-2, 1e-1, 1.0)
#: candidate cross-DoF shrinkages
SHRINKAGE_GRID = (0.0, 0.5, 0.9, 1.0)
#: candidate multiples of the demos' residual variance as observation noise (1-2-5 steps:
#: the predictive band's width is chosen to within a factor ~1.6 in std)
NOISE_GRID = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)


@dataclass
class Selection:
    """The chosen regularization and the whole score table.

    Attributes:
        reg: chosen fraction of each DoF's weight variance.
        shrinkage: chosen cross-DoF shrinkage in [0, 1].
        noise: chosen multiple of the residual variance.
        scores: ``{(reg, shrinkage, noise): mean held-out log-density per entry}`` (with
            ``structures``: ``{(reg, shrinkage, noise, n_factors): ...}``).
        n_factors: chosen rank of a low-rank covariance type (None: not low rank).
    """

    reg: float
    shrinkage: float
    noise: float
    scores: dict
    n_factors: int | None = None


def fold_ids(W: torch.Tensor, n_folds: int, generator: torch.Generator) -> torch.Tensor:
    """``(M,)`` fold of each demo, independent of the order the demos come in.

    The demos are ranked by a seeded random projection of their weights ``W`` ``(M, d)``
    and dealt round-robin, so a permutation of the demos permutes the folds with them
    (the fit stays invariant to demo order).
    """
    M, d = W.shape
    direction = torch.randn(d, generator=generator, dtype=torch.float64)
    key = (W.detach().cpu().double() - W.detach().cpu().double().mean(0)) @ direction
    ids = torch.empty(M, dtype=torch.long)
    ids[torch.argsort(key)] = torch.arange(M) % n_folds
    return ids


def _queries(layout: Layout, demos, idx, n_points: int):
    """NaN-padded observations and truths of demos ``idx`` (evenly thinned)."""
    obs, inf = layout.observed, layout.inferred
    dt = layout.basis.centers.dtype
    phases = demos.phases()
    rows = []
    for i in idx:
        y, z = demos.trajectories[i], phases[i]
        pick = torch.linspace(0, y.shape[0] - 1, min(n_points, y.shape[0])).round().long()
        rows.append((z[pick].to(dt), y[pick].to(dt)))
    n = max(r[0].shape[0] for r in rows)
    B = len(rows)
    Z = torch.ones(B, n, dtype=dt)
    V = torch.full((B, n, len(obs)), math.nan, dtype=dt)
    truth = torch.full((B, n, len(inf)), math.nan, dtype=dt)
    for j, (z, y) in enumerate(rows):
        Z[j, :z.shape[0]] = z
        V[j, :z.shape[0]] = y[:, obs]
        truth[j, :z.shape[0]] = y[:, inf]
    return Z, V, truth


def predictive_score(layout: Layout, log_weights, means, covs, Z, V, truth) -> float:
    """Sum of held-out predictive log-densities of the inferred DoFs.

    Args:
        layout: the layout, with the noise to use in ``obs_noise`` / ``residual_var``.
        log_weights: ``(K,)``.
        means: ``(K, d)``.
        covs: ``(K, d, d)``.
        Z: ``(B, n)`` phases (padding rows hold valid phases).
        V: ``(B, n, P)`` observed values, NaN = padding.
        truth: ``(B, n, Q)`` inferred values, NaN = padding.

    Returns:
        the sum over present entries of ``log N(truth; mean, var)``, or ``-inf`` when the
        conditioning is numerically impossible.
    """
    try:
        post = condition_mixture(layout, log_weights, means, covs, torch.zeros_like(
            log_weights), Z, V)
        dist = post.trajectory(Z, dofs=layout.inferred, mode="mixture", predictive=True)
        var = dist.var.clamp_min(torch.finfo(means.dtype).tiny)
    except (torch.linalg.LinAlgError, ValueError):
        return -math.inf
    ok = ~torch.isnan(truth)
    r2 = (torch.nan_to_num(truth) - dist.mean).pow(2) / var
    ll = -0.5 * (r2 + var.log() + LOG_2PI)
    val = float(ll[ok].sum())
    return val if math.isfinite(val) else -math.inf


def select_regularization(layout: Layout, demos, W: torch.Tensor, resp: torch.Tensor,
                          weight_var: torch.Tensor, residual_var: torch.Tensor,
                          generator: torch.Generator, n_folds: int = 4, n_points: int = 15,
                          reg_grid=REG_GRID, shrinkage_grid=SHRINKAGE_GRID,
                          noise_grid=NOISE_GRID, fixed: dict | None = None,
                          structures: dict | None = None) -> Selection:
    """Choose ``reg``, ``shrinkage`` and ``noise`` by k-fold held-out predictive likelihood.

    Args:
        layout: the model's layout (its noises are replaced per candidate).
        demos: the M training demonstrations.
        W: ``(M, d)`` their weights.
        resp: ``(M, K)`` responsibilities of a provisional full-data fit.
        weight_var: ``(d,)`` each weight's DoF variance (``reg`` is a fraction of it).
        residual_var: ``(D,)`` residual variance of the demos about their fits.
        generator: seeded generator of the fold assignment.
        n_folds: folds (at most M).
        n_points: samples per held-out demo that are observed / scored.
        reg_grid: candidate ``reg`` fractions.
        shrinkage_grid: candidate cross-DoF shrinkages.
        noise_grid: candidate multiples of the residual variance.
        fixed: optional ``{"reg": v, "shrinkage": v, "noise": v}`` values not to select.
        structures: optional ``{n_factors: structure}`` low-rank structures of the
            covariances (:class:`~torchpromp.core.factor.LowRankStructure`, without
            coupling) applied to each fold's scatter before the cross-DoF shrinkage; the
            rank is chosen with the other values.

    Returns:
        :class:`Selection`.
    """
    fixed = fixed or {}
    grids = {"reg": [fixed["reg"]] if "reg" in fixed else list(reg_grid),
             "shrinkage": [fixed["shrinkage"]] if "shrinkage" in fixed else
             list(shrinkage_grid),
             "noise": [fixed["noise"]] if "noise" in fixed else list(noise_grid)}
    M, d = W.shape
    F = max(2, min(int(n_folds), M))
    ids = fold_ids(W, F, generator).to(W.device)
    masks = torch.stack([(ids != f).to(W.dtype) for f in range(F)])       # (F, M) train
    zero = torch.zeros(F, d, dtype=W.dtype, device=W.device)
    nk, means, scatter = estimate_gaussian_parameters(W[None].expand(F, M, d),
                                                      resp[None].expand(F, -1, -1), masks, zero)
    logw = torch.log(nk / nk.sum(-1, keepdim=True))
    queries = [_queries(layout, demos, (ids == f).nonzero().flatten().tolist(), n_points)
               for f in range(F)]
    n_entries = sum(int((~torch.isnan(q[2])).sum()) for q in queries)
    D, N = layout.n_dofs, layout.n_basis
    scores = {}
    for q, structure in (structures or {None: None}).items():
        structured = scatter if structure is None else structure(scatter)
        for s in grids["shrinkage"]:
            base = structured * coupling_factor(s, D, N, W.dtype, W.device)
            for r in grids["reg"]:
                covs = base + torch.diag_embed(r * weight_var)[None, None]
                for v in grids["noise"]:
                    lay = Layout(layout.basis, layout.dof_names, layout.observed,
                                 v * residual_var, layout.velocity_noise, layout.duration,
                                 v * residual_var)
                    total = sum(predictive_score(lay, logw[f], means[f], covs[f],
                                                 *queries[f]) for f in range(F))
                    key = (r, s, v) if structures is None else (r, s, v, q)
                    scores[key] = total / max(n_entries, 1)
    # ties: the more shrunk, then the more regularized, then the lower rank
    best = max(scores, key=lambda key: (scores[key], key[1], key[0],
                                        -key[3] if len(key) > 3 else 0))
    return Selection(best[0], best[1], best[2], scores,
                     best[3] if len(best) > 3 else None)
