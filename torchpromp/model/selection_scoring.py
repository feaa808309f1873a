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
from ..core.interpolation import interpolate
from ..core.linalg import LOG_2PI
from ..core.mixture import coupling_factor
from ..core.noise_grid import grid_gain, grid_reduction, noise_grid_factor, noise_scales
from ..core.observation_rows import (
    h_rows,
    h_times,
    h_vec,
    observed_blocks,
)
from ..core.trajectory import (
    mixture_moments,
    trajectory_mean,
    trajectory_var,
)
from .layout import Layout
from .posterior import condition_mixture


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


def predictive_scores(layout: Layout, log_weights, means, covs, Z, V, Zs,
                      truth) -> torch.Tensor:
    """Held-out predictive log-densities of the inferred DoFs, summed per held-out demo.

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
        ``(B,)``: each demo's sum over its present entries of ``log N(truth; mean, var)``;
        ``-inf`` for every demo when the conditioning is numerically impossible, and where
        a sum is not finite.
    """
    try:
        mean, var = held_out_prediction(layout, log_weights, means, covs, Z, V, Zs)
    except (torch.linalg.LinAlgError, ValueError):
        return torch.full(truth.shape[:1], -math.inf, dtype=truth.dtype, device=truth.device)
    r2 = (torch.nan_to_num(truth) - mean).pow(2) / var
    ll = -0.5 * (r2 + var.log() + LOG_2PI)
    out = torch.where(torch.isnan(truth), torch.zeros_like(ll), ll).sum((-1, -2))
    return out.nan_to_num(nan=-math.inf, posinf=-math.inf)


def predictive_score(layout: Layout, log_weights, means, covs, Z, V, Zs, truth) -> float:
    """Sum of held-out predictive log-densities of the inferred DoFs: the sum over the demos
    of :func:`predictive_scores` (the same arguments), or ``-inf`` when the conditioning is
    numerically impossible."""
    val = float(predictive_scores(layout, log_weights, means, covs, Z, V, Zs, truth).sum())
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


def mixture_log_density(probs, means, prior_var, cond_var, corrected, recording, target,
                        ok, per_demo: bool = False, map_band: bool = False) -> torch.Tensor:
    """Summed log-densities of held-out entries under the moment-matched predictive
    mixtures (eq. 19 plus recording noise), one per variance correction.

    Args:
        probs: ``(G, c, F, B, K)`` ``p(k | y*)``.
        means: ``(..., K, X)`` the conditioned components' means, broadcasting to
            ``(G, c, F, B, K, X)``.
        prior_var: ``(c, F, B', K, X)`` the components' prior marginal variances
            (``B'`` 1 for queries at common phases, else B).
        cond_var: ``(G, c, F, B', K, X)`` (or size-1 ``G``) their conditioned variances
            (eq. 19).
        corrected: the S layouts whose ``conditional_var`` applies each correction.
        recording: ``(G, 1, 1, 1, X)`` noise of a new recording (any G where the rest has 1).
        target: ``(F, B, X)`` held-out values (0 where not scored).
        ok: ``(F, B, X)`` bool, True where scored.
        per_demo: return each held-out demo's sum instead of the total.
        map_band: score the most probable component's prediction (eq. 20, the default
            ``mode="map"`` band) instead of the moment-matched mixture.

    Returns:
        ``(S, G, c)`` sums of log-densities (``-inf`` where not finite); ``(S, G, c, F, B)``
        with ``per_demo`` (0 for padding).
    """
    dt = probs.dtype
    if map_band:                             # the mixture of the MAP component alone
        probs = torch.nn.functional.one_hot(probs.argmax(-1), probs.shape[-1]).to(dt)
    mean, spread = mixture_moments(probs, means)                       # (G, c, F, B, X)
    var_k = torch.stack([fix.conditional_var(prior_var, cond_var) for fix in corrected])
    if var_k.shape[-3] == 1:                 # common phases: one (B, K) @ (K, X) per fold
        var_k = var_k.expand(-1, *probs.shape[:2], *var_k.shape[-4:]).squeeze(-3)
        var = torch.matmul(probs, var_k)                              # (S, G, c, F, B, X)
    else:
        var = torch.einsum("...k,...kx->...x", probs, var_k)
    # several recording noises with one noise: out of place (var grows a G dimension)
    var = var.add_(spread.add_(recording)) if recording.shape[0] <= spread.shape[0] else \
        var + (spread + recording)
    if not (bool((var_k >= 0).all()) and bool((recording >= torch.finfo(dt).tiny).all())):
        var = var.clamp_min_(torch.finfo(dt).tiny)       # else var >= recording already
    x = var.log().addcdiv_((target - mean).pow_(2), var)       # log var + r2 / var
    if per_demo:
        zero = torch.zeros((), dtype=dt, device=x.device)
        tot = -0.5 * torch.where(ok, x + LOG_2PI, zero).sum(-1)
        return torch.where(torch.isfinite(tot), tot, torch.full_like(tot, -math.inf))
    okw = ok.flatten().to(dt)
    tot = -0.5 * (torch.matmul(x.flatten(-3), okw) + okw.sum() * LOG_2PI)
    if not bool(torch.isfinite(tot).all()):          # a non-finite entry: unscored ones out
        zero = torch.zeros((), dtype=dt, device=x.device)
        tot = -0.5 * torch.where(ok, x + LOG_2PI, zero).sum((-3, -2, -1))
    return torch.where(torch.isfinite(tot), tot, torch.full_like(tot, -math.inf))


def block_index(pos: torch.Tensor) -> torch.Tensor:
    """``(P, m / P)`` entries of each of the P DoF blocks (``pos`` ``(m,)``, from
    :func:`~torchpromp.core.observation_rows.observed_blocks`), or ``(1, m)`` all entries
    when the blocks differ in size."""
    counts = torch.bincount(pos)
    if bool((counts == counts[0]).all()):
        return torch.argsort(pos, stable=True).reshape(counts.numel(), -1)
    return torch.arange(pos.numel(), device=pos.device)[None]


@dataclasses.dataclass
class ScoredOutputs:
    """What :func:`batched_scores` needs of the scored phases, the same for every prefix
    (:func:`scored_outputs`; ``F`` folds, ``K`` components, ``X = n_s * Q`` outputs).

    Attributes:
        Zs: ``(F, B, n_s)`` the scored phases these were computed for.
        phi_out: ``(1, 1, n_s, N)`` (common phases) or ``(F, B, n_s, N)`` their basis.
        within: ``(F, 1, K, d, d)`` the covariances without cross-DoF blocks.
        reg: ``(1, 1, 1, d, d)`` ``diag(weight_var)``.
        mean_0: ``(F, B', K, X)`` prior means of the outputs (eq. 10).
        var_within: ``(F, B', K, X)`` their prior variances under ``within``.
        var_reg: ``(1, B', 1, X)`` under ``reg`` (``B'`` 1 at common phases).
    """

    Zs: torch.Tensor
    phi_out: torch.Tensor
    within: torch.Tensor
    reg: torch.Tensor
    mean_0: torch.Tensor
    var_within: torch.Tensor
    var_reg: torch.Tensor


def scored_outputs(layout: Layout, means, scatters, weight_var, Zs) -> ScoredOutputs:
    """The prior moments of the scored outputs (eq. 10) for :func:`batched_scores`,
    computed once for all prefixes that score the same phases.

    Args:
        layout: the layout.
        means: ``(F, K, d)`` per-fold means.
        scatters: ``(F, K, d, d)`` per-fold covariances before shrinkage and ``reg``.
        weight_var: ``(d,)`` each weight's DoF variance.
        Zs: ``(F, B, n_s)`` phases of the scored entries.

    Returns:
        :class:`ScoredOutputs`.
    """
    dev, dt, D, N = scatters.device, scatters.dtype, layout.n_dofs, layout.n_basis
    inf, Zs = torch.as_tensor(layout.inferred, dtype=torch.long, device=dev), Zs.to(dev)
    common = bool((Zs == Zs[:1, :1]).all())
    phi_out = layout.basis(Zs[:1, :1] if common else Zs)                  # (F, B, n, N)
    within = scatters[:, None] * coupling_factor(1.0, D, N, dt, dev)      # (F, 1, K, d, d)
    reg = torch.diag_embed(weight_var.to(dt))[None, None, None]          # (1, 1, 1, d, d)
    return ScoredOutputs(
        Zs, phi_out, within, reg, trajectory_mean(means[:, None], phi_out, inf, D, N).flatten(-2),
        trajectory_var(within, None, phi_out, inf, D, N).flatten(-2),
        trajectory_var(reg, None, phi_out, inf, D, N).flatten(-2))


def batched_scores(layout: Layout, log_weights, means, scatters, weight_var, grid, Z, V,
                   Zs, truth, noise_grid, scale_grid=(1.0,),
                   outputs: ScoredOutputs | None = None,
                   density: torch.Tensor | None = None,
                   per_demo: bool = False, map_band: bool = False,
                   recording_grid=None) -> torch.Tensor:
    """:func:`predictive_score` of every candidate, all folds and held-out demos at once.

    A candidate covariance is ``Sigma(s, r) = (1 - s) S_k + s blockdiag(S_k) + r
    diag(weight_var)`` (:func:`~torchpromp.core.mixture.coupling_factor`), *linear* in
    ``(1 - s, r)``: the products with the observation rows ``H`` are formed once per fold
    and structure and combined per candidate, and every noise multiple comes from one
    eigendecomposition per candidate (:func:`~torchpromp.core.noise_grid.
    noise_grid_factor`; eq. 5, 18). A candidate with ``s = 1`` couples no DoFs: the
    inferred DoFs keep their prior (no gain, no reduction) and ``H Sigma H^T`` is block
    diagonal over the observed DoFs, so only the log-likelihoods of ``p(k | y*)`` are
    computed, from one small eigendecomposition per observed DoF. A correction ``c`` of the
    conditioned variances (``min(prior, c posterior)``) changes no mean and no recognition,
    so it costs no further factorization. Candidates are processed in chunks of at most
    ``SCORE_CHUNK_BYTES`` per intermediate; the variances of the conditioned components
    are the same for queries at common phases, so their mixture (eq. 19) is one
    contraction with ``p(k | y*)`` (:func:`mixture_log_density`). The result equals the
    loop of :func:`predictive_score`.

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
        outputs: optional :func:`scored_outputs` of these arguments (shared by prefixes
            that score the same phases ``Zs``); computed here when None or other phases.
        density: optional ``(G, C)`` tensor to which the held-out log-density of the
            *observed* entries, ``sum log sum_k w_k p(y* | k)`` (eq. 16, 18), of every
            (noise, candidate) is added (the timing model of the selection).
        per_demo: each held-out demo's sum instead of the total.
        map_band: score the most probable component's band (eq. 20) instead of the
            moment-matched mixture (:func:`mixture_log_density`).
        recording_grid: multiples of ``residual_var``, the noise of a new recording, one per
            noise (or G of them with one noise; ``G`` is then their number); default: v.

    Returns:
        ``(S, G, C)`` sums of held-out log-densities (``-inf`` where not finite);
        ``(S, G, C, F, B)`` with ``per_demo`` (0 for padding).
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
    if outputs is None or not torch.equal(outputs.Zs.to(dev), Zs):
        outputs = scored_outputs(layout, means, scatters, weight_var, Zs)
    phi_out, within, reg = outputs.phi_out, outputs.within, outputs.reg
    mean_0, var_within, var_reg = outputs.mean_0, outputs.var_within, outputs.var_reg
    n = phi_out.shape[-2]
    cov = scatters[:, None]                                                # (F, 1, K, d, d)

    def hsh(c):                                          # H c H^T: (F, B, K', m, m)
        return torch.einsum("...kif,...jf->...kij",
                            h_times(phi, c, obs.dof_idx, D, N, blocks), rows)

    A_within, A_reg = hsh(within), hsh(reg)
    A_cross = hsh(cov) - A_within
    X = h_times(phi, cov, obs.dof_idx, D, N, inf)                         # (F, B, K, m, QN)
    X = torch.einsum("...kmqn,...tn->...kmtq", X.reshape(*X.shape[:-1], Q, N),
                     phi_out).flatten(-2)                                  # (F, B, K, m, nQ)
    r = torch.where(obs.mask[..., None, :], obs.y[..., None, :]
                    - h_vec(phi, means[:, None], obs.dof_idx, D, N),
                    torch.zeros((), dtype=dt, device=dev))                 # (F, B, K, m)
    unit_noise = obs.noise.diagonal(dim1=-2, dim2=-1)[..., None, :]
    mask = obs.mask[..., None, :].expand(r.shape)
    v = noise_scales(noise_grid, scatters)
    G, S, C = v.numel(), len(scale_grid), len(grid)
    rec = v if recording_grid is None else noise_scales(recording_grid, scatters)
    if rec.numel() != G and G != 1:
        raise ValueError(f"{rec.numel()} recording noises for {G} noises")
    recording = (rec[:, None] * layout.residual_var[inf]).repeat(1, n)[:, None, None, None]
    logw = log_weights[:, None]                                            # (F, 1, K)
    target = torch.nan_to_num(truth.to(dev)).flatten(-2)                   # (F, B, n*Q)
    ok = ~torch.isnan(truth.to(dev)).flatten(-2)
    corrected = [dataclasses.replace(layout, conditional_scale=float(c)) for c in scale_grid]
    out = torch.empty(S, rec.numel(), C, *(target.shape[:2] if per_demo else ()), dtype=dt)
    K = r.shape[-2]
    # candidates in chunks (the largest intermediates are (G, c, F, B, K, n*Q),
    # (S, G, c, F, B, n*Q) and, with many observed entries m, the candidates' H Sigma H^T
    # and its eigenvectors, (c, F, B', K, m, m): 1.1 GB at m = 450, K = 3 unchunked)
    per_candidate = max(rec.numel() * r[..., 0, 0].numel() * max(K, S) * n * Q,
                        A_within.numel()) * dt.itemsize
    step = max(1, int(SCORE_CHUNK_BYTES // max(per_candidate, 1)))
    coupled = [c for c, (_, s) in enumerate(grid) if 1.0 - s != 0.0]
    uncoupled = [c for c, (_, s) in enumerate(grid) if 1.0 - s == 0.0]

    def to_tensor(cs, i):
        return torch.tensor([grid[c][i] for c in cs], dtype=dt, device=dev)

    for c0 in range(0, len(coupled), step):
        cs = coupled[c0:c0 + step]
        keep, rg = 1.0 - to_tensor(cs, 1), to_tensor(cs, 0)                # (c,)
        kb, rb = (x.reshape(-1, *([1] * A_within.ndim)) for x in (keep, rg))
        # the candidates' H Sigma(s, r) H^T, linear in (1 - s, r): (c, F, B, K, m, m)
        fac = noise_grid_factor(A_within + kb * A_cross + rb * A_reg, unit_noise, mask)
        rt, inv = fac.rotate(r), fac.inverse(v)                      # (c, ..), (G, c, ..)
        # X of Sigma(s, r) is (1 - s) X
        Xt = fac.rotate_columns(X) * kb                                # (c, F, B, K, m, nQ)
        ll = fac.log_likelihood(rt, v, inv)                             # (G, c, F, B, K)
        add_density(density, cs, ll, logw)
        probs = mixture_probs(logw, ll)
        # the gains with the components before the queries (the batched matmul's own
        # layout, (c, F, K, G, B, nQ) in memory): no copy of the largest intermediate
        mean_k = grid_gain(inv.transpose(-2, -3), rt.transpose(-2, -3), Xt.transpose(-3, -4))
        mean_k = mean_k.add_(mean_0.transpose(-2, -3)).transpose(-2, -3)  # (G, c, F, B, K, nQ)
        prior_k = var_within + rb[..., 0] * var_reg                     # (c, F, B, K, nQ)
        out[:, :, cs] = mixture_log_density(probs, mean_k, prior_k,
                                            prior_k - grid_reduction(inv, Xt), corrected,
                                            recording, target, ok, per_demo, map_band).cpu()
    if uncoupled:
        # s = 1: H Sigma H^T block diagonal over the observed DoFs, the prior kept
        idx = block_index(pos)
        A_w, A_r = (a[..., idx[:, :, None], idx[:, None, :]] for a in (A_within, A_reg))
        r_b, mask_b = r[..., idx], mask[..., idx]                      # (F, B, K, P, m / P)
        noise_b = unit_noise[..., idx]
    for c0 in range(0, len(uncoupled), step):
        cs = uncoupled[c0:c0 + step]
        rg = to_tensor(cs, 0)
        rb = rg.reshape(-1, *([1] * A_w.ndim))
        fac = noise_grid_factor(A_w + rb * A_r, noise_b, mask_b)
        rt, inv = fac.rotate(r_b), fac.inverse(v)
        ll = fac.log_likelihood(rt, v, inv).sum(-1)                     # (G, c, F, B, K)
        add_density(density, cs, ll, logw)
        prior_k = var_within + rg.reshape(-1, 1, 1, 1, 1) * var_reg     # (c, F, B, K, nQ)
        out[:, :, cs] = mixture_log_density(mixture_probs(logw, ll), mean_0, prior_k,
                                            prior_k[None], corrected, recording, target,
                                            ok, per_demo, map_band).cpu()
    return out


def add_density(density, cs, ll, logw) -> None:
    """Add the held-out log-density of the observed entries to ``density[:, cs]``.

    Args:
        density: ``(G, C)`` running sums, or None (nothing to do).
        cs: the c candidate columns of this chunk.
        ll: ``(G, c, F, B, K)`` ``log p(y* | k)`` of every query (eq. 18).
        logw: ``(F, 1, K)`` log mixture weights of the folds.
    """
    if density is not None:
        density[:, cs] += torch.logsumexp(ll + logw, -1).sum((-2, -1)).cpu()


#: bound on the largest intermediate of one chunk of candidates in :func:`batched_scores`
SCORE_CHUNK_BYTES = 2**22
