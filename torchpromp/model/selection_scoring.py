"""Scoring the candidates of the ``"auto"`` selection (:mod:`.selection`) on held-out demos.

The held-out demos' queries (:mod:`.held_out_queries`, read at common phases and padded to
one batch per prefix) are scored under every candidate at once (:func:`batched_scores`,
equal to the per-candidate :func:`predictive_score`).
"""

from __future__ import annotations

import dataclasses
import math

import torch

from ..core.conditioning import mixture_probs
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
    out = _entry_log_density(truth, mean, var).sum((-1, -2))
    return out.nan_to_num(nan=-math.inf, posinf=-math.inf)


def _entry_log_density(truth, mean, var) -> torch.Tensor:
    """``log N(truth; mean, var)`` per entry (broadcast), 0 where ``truth`` is NaN."""
    ll = -0.5 * ((torch.nan_to_num(truth) - mean).pow(2) / var + var.log() + LOG_2PI)
    return torch.where(torch.isnan(truth), torch.zeros_like(ll), ll)


def predictive_dof_scores(layout: Layout, log_weights, means, covs, Z, V, Zs, truth,
                          recording) -> torch.Tensor:
    """Held-out predictive log-densities of each inferred DoF under each candidate noise
    of a new recording: the per-candidate form of :func:`batched_scores`' last two axes.
    The arguments are those of :func:`predictive_scores` (``layout`` gives the observation
    noise; its ``residual_var`` is replaced by each candidate) and ``recording``, ``(U, Q)``
    the candidate recording noises of the inferred DoFs.

    Returns:
        ``(U, Q)`` sums over the demos and phases of ``log N(truth; mean, var)``;
        ``-inf`` where the conditioning is numerically impossible or a sum not finite.
    """
    silent = dataclasses.replace(layout, residual_var=torch.zeros_like(layout.residual_var))
    try:
        mean, var = held_out_prediction(silent, log_weights, means, covs, Z, V, Zs)
    except (torch.linalg.LinAlgError, ValueError):
        return torch.full(recording.shape, -math.inf, dtype=truth.dtype, device=truth.device)
    var = var[None] + recording[:, None, None, :]                       # (U, B, n_s, Q)
    out = _entry_log_density(truth, mean, var).sum((1, 2))
    return out.nan_to_num(nan=-math.inf, posinf=-math.inf)


def predictive_score(layout: Layout, log_weights, means, covs, Z, V, Zs, truth) -> float:
    """Sum of held-out predictive log-densities of the inferred DoFs: the sum over the demos
    of :func:`predictive_scores` (the same arguments), or ``-inf`` when the conditioning is
    numerically impossible."""
    val = float(predictive_scores(layout, log_weights, means, covs, Z, V, Zs, truth).sum())
    return val if math.isfinite(val) else -math.inf


def mixture_log_density(probs, means, prior_var, cond_var, corrected, recording, target,
                        ok, n_dofs: int = 1) -> torch.Tensor:
    """Summed log-densities of held-out entries under the moment-matched predictive
    mixtures (eq. 19 plus recording noise), one per variance correction, candidate noise
    of a new recording and inferred DoF.

    Args:
        probs: ``(G, c, F, B, K)`` ``p(k | y*)``.
        means: ``(..., K, X)`` the conditioned components' means, broadcasting to
            ``(G, c, F, B, K, X)``.
        prior_var: ``(c, F, B', K, X)`` the components' prior marginal variances
            (``B'`` 1 for queries at common phases, else B).
        cond_var: ``(G, c, F, B', K, X)`` (or size-1 ``G``) their conditioned variances
            (eq. 19).
        corrected: the S layouts whose ``conditional_var`` applies each correction.
        recording: ``(U, X)`` the U candidate noises of a new recording.
        target: ``(F, B, X)`` held-out values (0 where not scored).
        ok: ``(F, B, X)`` bool, True where scored.
        n_dofs: Q, the inferred DoFs (the entries ``X = n_s * Q`` are phase-major).

    Returns:
        ``(S, G, c, U, Q)`` sums over the entries of each DoF (``-inf`` where not finite).
    """
    dt = probs.dtype
    mean, spread = mixture_moments(probs, means)                       # (G, c, F, B, X)
    var_k = torch.stack([fix.conditional_var(prior_var, cond_var) for fix in corrected])
    if var_k.shape[-3] == 1:                 # common phases: one (B, K) @ (K, X) per fold
        var_k = var_k.expand(-1, *probs.shape[:2], *var_k.shape[-4:]).squeeze(-3)
        var = torch.matmul(probs, var_k)                              # (S, G, c, F, B, X)
    else:
        var = torch.einsum("...k,...kx->...x", probs, var_k)
    var = var.add_(spread)
    sq = (target - mean).pow_(2)
    floor = not (bool((var_k >= 0).all()) and bool((recording >= torch.finfo(dt).tiny).all()))
    if n_dofs == 0:                                  # nothing inferred, nothing scored
        return var.new_zeros(*var.shape[:-3], recording.shape[0], 0)
    okw = ok.to(dt).reshape(-1, n_dofs)                                  # (F * B * n_s, Q)
    zero = torch.zeros((), dtype=dt, device=var.device)
    out = []
    for noise in recording:                          # one candidate noise at a time
        v = var + noise
        if floor:
            v = v.clamp_min_(torch.finfo(dt).tiny)       # else v >= the noise already
        x = v.log().addcdiv_(sq, v)                               # log var + r2 / var
        lead = x.shape[:-3]
        tot = -0.5 * (torch.einsum("...eq,eq->...q", x.reshape(*lead, -1, n_dofs), okw)
                      + okw.sum(0) * LOG_2PI)
        if not bool(torch.isfinite(tot).all()):      # a non-finite entry: unscored ones out
            tot = -0.5 * torch.where(ok, x + LOG_2PI, zero).reshape(
                *lead, -1, n_dofs).sum(-2)
        out.append(tot)
    tot = torch.stack(out, -2)                                           # (S, G, c, U, Q)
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
    dev, dt = scatters.device, scatters.dtype
    D, N = layout.n_dofs, layout.n_basis
    inf = torch.as_tensor(layout.inferred, dtype=torch.long, device=dev)
    Zs = Zs.to(dev)
    common = bool((Zs == Zs[:1, :1]).all())
    phi_out = layout.basis(Zs[:1, :1] if common else Zs)                  # (F, B, n, N)
    within = scatters[:, None] * coupling_factor(1.0, D, N, dt, dev)      # (F, 1, K, d, d)
    reg = torch.diag_embed(weight_var.to(dt))[None, None, None]          # (1, 1, 1, d, d)
    return ScoredOutputs(
        Zs, phi_out, within, reg,
        trajectory_mean(means[:, None], phi_out, inf, D, N).flatten(-2),
        trajectory_var(within, None, phi_out, inf, D, N).flatten(-2),
        trajectory_var(reg, None, phi_out, inf, D, N).flatten(-2))


def batched_scores(layout: Layout, log_weights, means, scatters, weight_var, grid, Z, V,
                   Zs, truth, noise_grid, scale_grid=(1.0,),
                   outputs: ScoredOutputs | None = None,
                   density: torch.Tensor | None = None,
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
    contraction with ``p(k | y*)`` (:func:`mixture_log_density`). The noise of a new
    recording enters only the scored marginals, so every multiple of it is scored per
    inferred DoF for the cost of an elementwise pass. The sums over the DoFs at recording
    multiple ``v`` equal the loop of :func:`predictive_score` at noise ``v``.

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
            that score the same phases ``Zs``); computed here when None or for other
            phases.
        density: optional ``(G, C)`` tensor to which the held-out log-density of the
            *observed* entries, ``sum log sum_k w_k p(y* | k)`` (eq. 16, 18), of every
            (noise, candidate) is added (the timing model of
            :func:`~.selection.select_regularization`).
        recording_grid: the U multiples of the unit noise of a new recording of the
            inferred DoFs (the predictive marginals' noise); None: ``noise_grid``.

    Returns:
        ``(S, G, C, U, Q)`` sums of held-out log-densities of each inferred DoF
        (``-inf`` where not finite).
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
    u = v if recording_grid is None else noise_scales(recording_grid, scatters)
    recording = (u[:, None] * layout.residual_var[inf]).repeat(1, n)      # (U, n*Q)
    logw = log_weights[:, None]                                            # (F, 1, K)
    target = torch.nan_to_num(truth.to(dev)).flatten(-2)                   # (F, B, n*Q)
    ok = ~torch.isnan(truth.to(dev)).flatten(-2)
    corrected = [dataclasses.replace(layout, conditional_scale=float(c)) for c in scale_grid]
    out = torch.empty(S, G, C, u.numel(), Q, dtype=dt)
    K = r.shape[-2]
    # candidates in chunks (the largest intermediates are (G, c, F, B, K, n*Q),
    # (S, G, c, F, B, n*Q) and, with many observed entries m, the candidates' H Sigma H^T
    # and its eigenvectors, (c, F, B', K, m, m): 1.1 GB at m = 450, K = 3 unchunked)
    per_candidate = max(G * r[..., 0, 0].numel() * max(K, S) * n * Q,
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
                                            recording, target, ok, Q).cpu()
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
                                            ok, Q).cpu()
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
