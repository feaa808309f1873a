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
held-out demo is conditioned on its observed DoFs in each of the prefixes ``PREFIXES``
(the first 25, 50, 75 and 100 % of its samples, at the density of ``n_points`` samples
per demo: an interaction is observed in time order, so the choice must hold for an early
partial observation too) and its inferred DoFs are scored over the *whole* demo at up to
``n_points`` samples under the predictive Gaussian marginals (weight uncertainty plus
noise): the score is the mean log-density per entry.
When the coupling carries no signal, large ``shrinkage`` wins and the prior is recovered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from ..core.cache_keys import version
from ..core.mixture import coupling_factor, estimate_gaussian_parameters, pool_covariances
from .band_choice import choose_band
from .layout import Layout
from .selection_scoring import (
    batched_scores,
    held_out_prefix_queries,
    predictive_score,
    predictive_scores,
    scored_outputs,
    stack_folds,
)

#: candidate ``reg_covar`` fractions of each DoF's weight variance (decades)
REG_GRID = (1e-3, 1e-2, 1e-1, 1.0)
#: candidate cross-DoF shrinkages
SHRINKAGE_GRID = (0.0, 0.5, 0.9, 1.0)
#: candidate multiples of the demos' residual variance as observation noise (1-2-5 steps:
#: the predictive band's width is chosen to within a factor ~1.6 in std)
NOISE_GRID = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)
#: candidate corrections ``c`` of the conditioned variances, ``min(prior, c * posterior)``
#: (:meth:`~torchpromp.model.layout.Layout.conditional_var`; 1-2-5 steps, >= 1): a
#: covariance estimated from few demos is unbiased for the marginal variance, but what it
#: leaves unexplained after conditioning is biased low (the regression on the observed
#: DoFs is fitted to the same demos), by a factor the held-out score measures
SCALE_GRID = (1.0, 2.0, 5.0)
#: relative difference of scores below which two candidates tie
TIE_TOLERANCE = 1e-9
#: prefixes of a held-out demo that are observed (its whole trajectory is scored): the
#: observations of an interaction arrive in time order, so the choice must hold for an
#: early partial observation as well as for a complete one
PREFIXES = (0.25, 0.5, 0.75, 1.0)


@dataclass
class Selection:
    """The chosen regularization and the whole score table.

    Attributes:
        reg: chosen fraction of each DoF's weight variance.
        shrinkage: chosen cross-DoF shrinkage in [0, 1].
        noise: chosen multiple of the residual variance (observation noise of ``y*`` and
            recording noise).
        scores: ``{(reg, shrinkage, noise, n_factors, scale): mean held-out log-density
            per entry}`` (``n_factors`` None without low-rank ``structures``).
        n_factors: chosen rank of a low-rank covariance type (None: not low rank).
        variance_scale: chosen correction ``c`` of the conditioned variances
            (``SCALE_GRID``).
        timing_reg: ``reg`` of the timing model (None: the model's own), chosen with
            ``timing_noise`` at the chosen shrinkage by the held-out log-density of the
            *observed* entries alone (eq. 16, 18), among the ``reg`` up to the chosen one:
            the likelihood that phase estimation scores (:mod:`torchpromp.core.phase`) is
            a density of the observed DoFs, not the prediction of the inferred ones that
            ``reg`` is chosen for, and a larger ridge weakens its data term.
        timing_noise: the timing model's noise multiple (None: the model's own).
        density_scores: ``{(reg, noise): mean held-out log-density per observed entry}``
            at the chosen shrinkage (empty without a timing choice).
        temperature_scores: ``{tau: mean held-out log score of the true timing}`` of the
            likelihood temperature of phase estimation (set by the fit after the final EM,
            :mod:`~torchpromp.model.timing_calibration`; empty when not chosen).
        pooling: pseudo-demos of the pooled within-component covariance given to the
            fitted mixture (:func:`~torchpromp.core.mixture.pool_covariances`): the
            ``pooling`` asked for, or 0 where the components' own covariances scored
            better at the chosen values (None: not chosen).
        pooling_scores: ``{pooling: mean held-out log-density per entry}`` of the two.
        band_noise: the multiple of the residual variance in the fitted model's bands
            (``residual_var_``), chosen with ``variance_scale`` on the folds' pooled
            covariances where the pooled prior is kept (:func:`choose_band`); None: the
            observation noise's ``noise``.
        band_scores: ``{(band_noise, scale): held-out log-density}`` of that choice.
        grid_best: the key of ``scores`` the grid chose, ``(reg, shrinkage, noise,
            n_factors, scale)`` (``variance_scale`` differs where the band was chosen).
    """

    reg: float
    shrinkage: float
    noise: float
    scores: dict
    n_factors: int | None = None
    variance_scale: float = 1.0
    timing_reg: float | None = None
    timing_noise: float | None = None
    density_scores: dict = field(default_factory=dict)
    temperature_scores: dict = field(default_factory=dict)
    pooling: float | None = None
    pooling_scores: dict = field(default_factory=dict)
    band_noise: float | None = None
    band_scores: dict = field(default_factory=dict)
    grid_best: tuple | None = None


def fold_ids(W: torch.Tensor, n_folds: int, generator: torch.Generator,
             scale: torch.Tensor | None = None) -> torch.Tensor:
    """``(M,)`` fold of each demo, independent of the order the demos come in and of the
    units of each DoF.

    The demos are ranked by a seeded random projection of their standardized weights
    ``(W - mean) / sqrt(scale)`` and dealt round-robin, so a permutation of the demos
    permutes the folds with them (the fit stays invariant to demo order), and a DoF given
    in other units (``scale`` is its weight variance, which scales with it) gives the same
    folds.

    Args:
        W: ``(M, d)`` the demos' weights.
        n_folds: number of folds.
        generator: seeded generator of the projection.
        scale: optional ``(d,)`` positive variance of each weight's DoF (None: 1).
    """
    M = W.shape[0]
    ids = torch.empty(M, dtype=torch.long)
    ids[demo_ranking(W, generator, scale)] = torch.arange(M) % n_folds
    return ids


def demo_ranking(W: torch.Tensor, generator: torch.Generator,
                 scale: torch.Tensor | None = None) -> torch.Tensor:
    """``(M,)`` the demos in the order of a seeded random projection of their standardized
    weights ``(W - mean) / sqrt(scale)`` (see :func:`fold_ids`): a permutation of the demos
    permutes it with them, and other units of a DoF do not change it.

    Args:
        W: ``(M, d)`` the demos' weights.
        generator: seeded generator of the projection.
        scale: optional ``(d,)`` positive variance of each weight's DoF (None: 1).
    """
    direction = torch.randn(W.shape[1], generator=generator, dtype=torch.float64)
    X = W.detach().cpu().double()
    X = X - X.mean(0)
    if scale is not None:
        X = X / scale.detach().cpu().double().clamp_min(torch.finfo(torch.float64).tiny).sqrt()
    return torch.argsort(X @ direction)


#: the held-out queries of recent selections (the same for every fit of one data set:
#: the folds depend on the demos only), ``key -> (demos' tensors and versions, queries)``
_QUERY_CACHE: dict = {}


def fold_queries(layout: Layout, demos, held_out: list, n_points: int) -> tuple:
    """The held-out queries of every fold and prefix (:data:`PREFIXES`), padded per prefix.

    Built once per data set and fold assignment (a small cache checks that the demos'
    tensors are the same and unmodified), so the fits of several ``n_components`` on the
    same demos share them.

    Args:
        layout: the model's layout (observed and inferred DoFs, basis dtype).
        demos: the demonstrations.
        held_out: F lists of held-out demo indices.
        n_points: observed density and scored samples per demo.

    Returns:
        ``(queries, stacked, n_entries)``: ``{prefix: F tuples (Zo, V, Zs, truth)}``
        (:func:`~.selection_scoring.held_out_prefix_queries`), ``{prefix: (Zo (F, B, n_o),
        V (F, B, n_o, P), Zs (F, B, n_s), truth (F, B, n_s, Q))}``
        (:func:`~.selection_scoring.stack_folds`) and the number of scored entries.
    """
    tensors = tuple(demos.trajectories) + tuple(demos.times)
    stamp = tuple((id(t), version(t)) for t in tensors)
    key = (id(demos), tuple(map(tuple, held_out)), int(n_points), PREFIXES,
           tuple(layout.observed), tuple(layout.inferred), layout.basis.centers.dtype)
    hit = _QUERY_CACHE.get(key)
    if hit is not None and hit[1] == stamp:
        return hit[2]
    per_fold = [held_out_prefix_queries(layout, demos, idx, n_points, PREFIXES)
                for idx in held_out]
    queries = {a: [q[j] for q in per_fold] for j, a in enumerate(PREFIXES)}
    n_entries = sum(int((~torch.isnan(q[3])).sum()) for qs in queries.values() for q in qs)
    stacked = {a: stack_folds(qs) for a, qs in queries.items()}
    if len(_QUERY_CACHE) >= 8:
        _QUERY_CACHE.clear()
    # the tensors are held with the entry, so their ids are not reused while it is cached
    result = (queries, stacked, n_entries)
    _QUERY_CACHE[key] = (tensors, stamp, result)
    return result


def select_regularization(layout: Layout, demos, W: torch.Tensor, resp: torch.Tensor,
                          weight_var: torch.Tensor, residual_var: torch.Tensor,
                          generator: torch.Generator, n_folds: int = 4, n_points: int = 15,
                          reg_grid=REG_GRID, shrinkage_grid=SHRINKAGE_GRID,
                          noise_grid=NOISE_GRID, fixed: dict | None = None,
                          structures: dict | None = None, scale_grid=SCALE_GRID,
                          pooling: float = 0.0) -> Selection:
    """Choose ``reg``, ``shrinkage``, ``noise`` and the variance scale by k-fold held-out
    predictive likelihood.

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
        noise_grid: candidate multiples ``v`` of the residual variance.
        fixed: optional ``{"reg": v, "shrinkage": v, "noise": v, "scale": c}`` values not
            to select.
        structures: optional ``{n_factors: structure}`` low-rank structures of the
            covariances (:class:`~torchpromp.core.factor.LowRankStructure`, without
            coupling) applied to each fold's scatter before the cross-DoF shrinkage; the
            rank is chosen with the other values.
        scale_grid: candidate variance scales ``c``.
        pooling: pseudo-demos of the pooled prior the fit gives its mixture after EM
            (0: none); at the chosen values, the folds' covariances with and without it
            are scored, and the better is ``Selection.pooling`` (:func:`choose_pooling`).

    Returns:
        :class:`Selection`.
    """
    fixed = fixed or {}
    grids = {"reg": [fixed["reg"]] if "reg" in fixed else list(reg_grid),
             "shrinkage": [fixed["shrinkage"]] if "shrinkage" in fixed else
             list(shrinkage_grid),
             "noise": [fixed["noise"]] if "noise" in fixed else list(noise_grid),
             "scale": [fixed["scale"]] if "scale" in fixed else list(scale_grid)}
    M, d = W.shape
    F = max(2, min(int(n_folds), M))
    ids = fold_ids(W, F, generator, weight_var).to(W.device)
    masks = torch.stack([(ids != f).to(W.dtype) for f in range(F)])       # (F, M) train
    zero = torch.zeros(F, d, dtype=W.dtype, device=W.device)
    nk, means, scatter = estimate_gaussian_parameters(W[None].expand(F, M, d),
                                                      resp[None].expand(F, -1, -1), masks, zero)
    logw = torch.log(nk / nk.sum(-1, keepdim=True))
    held_out = [(ids == f).nonzero().flatten().tolist() for f in range(F)]
    queries, stacked, n_entries = fold_queries(layout, demos, held_out, n_points)
    D, N = layout.n_dofs, layout.n_basis
    unit = noise_layout(layout, 1.0, residual_var)
    grid = [(r, s) for s in grids["shrinkage"] for r in grids["reg"]]
    scores, density = {}, None
    for q, structure in (structures or {None: None}).items():
        structured = scatter if structure is None else structure(scatter)
        # the timing model: full or "diag" covariances only (a low-rank fit's covariance
        # is not its candidate's plus a diagonal)
        density = torch.zeros(len(grids["noise"]), len(grid), dtype=W.dtype) \
            if structures is None else None
        try:
            # the scored phases (and so the outputs' prior moments) are those of every prefix
            outputs = scored_outputs(unit, means, structured, weight_var, stacked[PREFIXES[0]][2])
            totals = sum(batched_scores(unit, logw, means, structured, weight_var, grid,
                                        *stacked[a], grids["noise"], grids["scale"], outputs,
                                        density)
                         for a in PREFIXES)
        except torch.linalg.LinAlgError:         # one candidate at a time, -inf where none
            density = None
            totals = torch.empty(len(grids["scale"]), len(grids["noise"]), len(grid),
                                 dtype=W.dtype)
            for c, (r, s) in enumerate(grid):
                covs = candidate_covariances(structured, s, r, weight_var, D, N)
                for i, scale in enumerate(grids["scale"]):
                    for g, v in enumerate(grids["noise"]):
                        lay = noise_layout(layout, v, residual_var, scale)
                        totals[i, g, c] = sum(
                            predictive_score(lay, logw[f], means[f], covs[f],
                                             *queries[a][f])
                            for a in PREFIXES for f in range(F))
        for c, (r, s) in enumerate(grid):
            for i, scale in enumerate(grids["scale"]):
                for g, v in enumerate(grids["noise"]):
                    key = (r, s, v, q, scale)
                    scores[key] = float(totals[i, g, c]) / max(n_entries, 1)
    # ties (scores equal to rounding, e.g. ranks above the fold's demo count): the more
    # shrunk, then the more regularized, then the lower rank, then the smaller scale
    top = max(scores.values())
    tied = [k for k, val in scores.items() if val >= top - TIE_TOLERANCE * max(1.0, abs(top))]
    best = max(tied, key=lambda key: (key[1], key[0], -(key[3] or 0), -key[4]))
    sel = Selection(best[0], best[1], best[2], scores, best[3], best[4], grid_best=best)
    if pooling > 0 and structures is None and resp.shape[-1] > 1:
        sel.pooling, sel.pooling_scores = choose_pooling(
            unit, logw, means, scatter, nk, weight_var, (queries, stacked, n_entries),
            best, pooling)
        if sel.pooling > 0 and "noise" not in fixed and "scale" not in fixed:
            sel.band_noise, sel.variance_scale, sel.band_scores = choose_band(
                unit, logw, means, pool_covariances(scatter, nk, pooling), weight_var,
                stacked, best, [v for v in noise_grid if v <= best[2]],
                [c for c in grids["scale"] if c <= best[4]], TIE_TOLERANCE)
    if density is not None:
        n_obs = max(sum(int(torch.isfinite(stacked[a][1]).sum()) for a in PREFIXES), 1)
        sel.density_scores = {(r, v): float(density[g, c]) / n_obs
                              for c, (r, s) in enumerate(grid) if s == sel.shrinkage
                              for g, v in enumerate(grids["noise"])
                              if math.isfinite(float(density[g, c]))}
    # the timing model never has a larger ridge than the model: a larger one only widens
    # what any reading explains, and the log-determinant then decides (README)
    allowed = {k: val for k, val in sel.density_scores.items() if k[0] <= sel.reg}
    if allowed:                              # ties: the more regularized, the more noise
        top = max(allowed.values())
        sel.timing_reg, sel.timing_noise = max(
            (k for k, val in allowed.items() if val >= top - TIE_TOLERANCE * max(1.0, abs(top))))
    return sel


def choose_pooling(unit: Layout, logw, means, scatter, nk, weight_var, folds: tuple,
                   best: tuple, pooling: float) -> tuple:
    """The pooled prior, or none: which predicts the held-out demos better at the chosen
    values. With 5-10 demos per task the pooled within-component covariance (``pooling``
    pseudo-demos, regularized discriminant analysis) keeps small components recognizable
    and borrows the other tasks' coupling where a task's own is noise; with more demos per
    task whose responses differ, it blends their couplings (a user probe, 15 demos per task
    of 6 tasks: robot error 3-9x that of the components' own covariances). The pooled prior
    stays unless the components' own covariances score better by more than one standard
    error of the paired per-demo difference (the one-standard-error rule, Breiman et al.
    1984: the own covariances are the less regularized model, and from 5-10 demos per task
    their held-out edge is often noise). Both are scored as the grid is
    (:func:`~.selection_scoring.batched_scores`, per held-out demo): pooling is linear in
    the covariances, so the pooled candidate is the candidate of the pooled scatter.

    Args:
        unit: the layout with the unit noise (:func:`noise_layout`).
        logw: ``(F, K)`` log weights of the folds' components.
        means: ``(F, K, d)``.
        scatter: ``(F, K, d, d)`` the folds' covariances before shrinkage and ``reg``.
        nk: ``(F, K)`` their effective demo counts.
        weight_var: ``(d,)`` each weight's DoF variance.
        folds: :func:`fold_queries`' ``(queries, stacked, n_entries)``: the held-out
            queries per fold, padded, and the number of scored entries (the scores are per
            entry).
        best: the chosen key ``(reg, shrinkage, noise, n_factors, scale)``.
        pooling: the pooled prior's weight in pseudo-demos (> 0).

    Returns:
        ``(pooling or 0.0, {0.0: score, pooling: score})``, the scores per entry.
    """
    queries, stacked, n_entries = folds
    B = stacked[PREFIXES[0]][3].shape[1]
    valid = torch.tensor([[b < q[3].shape[0] for b in range(B)] for q in queries[PREFIXES[0]]])
    D, N = unit.n_dofs, unit.n_basis
    per_demo = {}
    for key, sc in ((0.0, scatter), (float(pooling), pool_covariances(scatter, nk, pooling))):
        try:
            outputs = scored_outputs(unit, means, sc, weight_var, stacked[PREFIXES[0]][2])
            per_demo[key] = sum(batched_scores(
                unit, logw, means, sc, weight_var, [(best[0], best[1])], *stacked[a],
                [best[2]], [best[4]], outputs, per_demo=True)[0, 0, 0] for a in PREFIXES)[valid]
        except torch.linalg.LinAlgError:                 # one fold at a time
            covs = candidate_covariances(sc, best[1], best[0], weight_var, D, N)
            lay = noise_layout(unit, best[2], unit.residual_var, best[4])
            per_demo[key] = torch.cat([sum(predictive_scores(lay, logw[f], means[f], covs[f],
                                                             *queries[a][f]) for a in PREFIXES)
                                       for f in range(covs.shape[0])])
    own, pool = per_demo[0.0], per_demo[float(pooling)]
    scores = {k: float(v.sum()) / max(n_entries, 1) for k, v in per_demo.items()}
    diff = own - pool
    if not bool(torch.isfinite(diff).all()):
        return (0.0 if bool(torch.isfinite(own).all()) else float(pooling)), scores
    se = float(diff.std(correction=1)) * math.sqrt(diff.numel()) if diff.numel() > 1 else 0.0
    return (0.0 if float(diff.sum()) > se else float(pooling)), scores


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


