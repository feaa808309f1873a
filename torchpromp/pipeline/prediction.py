"""Batched prediction of the inferred (robot) DoFs of demonstrations from their observed
(human) DoFs: many demos per :meth:`~torchpromp.InteractionProMP.condition` call, each with
its own observations (NaN-padded: NaN = missing is exact) and its own output phases."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchpromp.core.compression import predicted_var_bound
from torchpromp.core.conditioning import condition_observed, cov_block, mixture_probs
from torchpromp.core.observations import compressed_observations
from torchpromp.core.posterior_update import component_mean_rows, posterior_mean_rows
from torchpromp.core.trajectory import basis_product
from torchpromp.data.demonstrations import Demonstrations
from torchpromp.data.validation import check_integer
from torchpromp.model.interaction import InteractionProMP
from torchpromp.pipeline.resources import MAX_BYTES

__all__ = ["InferredPrediction", "observation_indices", "per_demo", "predict_inferred",
           "predict_inferred_each"]


@dataclass
class InferredPrediction:
    """Output of :func:`predict_inferred` (for B demos; no leading B for a single demo).

    Attributes:
        mean: list of B ``(T_i, Q)`` predicted inferred-DoF trajectories (a tensor for one demo).
        probs: ``(B, K)`` ``p(k | y*)`` (eq. 16).
        component: ``(B,)`` most probable component C (eq. 20).
        dofs: the Q predicted DoF indices.
    """

    mean: list
    probs: torch.Tensor
    component: torch.Tensor
    dofs: list


def observation_indices(n_samples: int, fraction: float = 1.0, samples=None,
                        n_obs: int | None = None) -> torch.Tensor:
    """Sample indices a demo is conditioned on.

    Args:
        n_samples: T, the demo's length.
        fraction: observe the first ``max(1, round(fraction * T))`` samples.
        samples: instead, ``"last"`` (the final sample only) or explicit indices.
        n_obs: thin to at most ``n_obs`` evenly spaced samples (first and last kept).

    Returns:
        ``(n,)`` long indices, increasing.

    Raises:
        ValueError: ``fraction`` outside (0, 1], an index of ``samples`` outside the demo,
            or ``n_obs`` < 1 (a ``TypeError`` when not an integer).
    """
    if n_obs is not None:
        check_integer("n_obs", n_obs, 1)
    if isinstance(samples, str):
        if samples != "last":
            raise ValueError(f"samples must be 'last', indices or None, got {samples!r}")
        idx = torch.tensor([n_samples - 1])
    elif samples is not None:
        idx = torch.as_tensor(samples, dtype=torch.long).reshape(-1)
        bad = (idx >= n_samples) | (idx < -n_samples)
        if bool(bad.any()):
            raise ValueError(f"samples: index {int(idx[bad][0])} is outside a demo of "
                             f"{n_samples} samples")
    else:
        if isinstance(fraction, str):
            raise TypeError(f"fraction must be a number in (0, 1], got {fraction!r}")
        if not 0 < float(fraction) <= 1:
            raise ValueError(f"fraction must be in (0, 1], got {fraction}")
        idx = torch.arange(max(1, round(float(fraction) * n_samples)))
    if n_obs is not None and idx.numel() > int(n_obs):
        pick = torch.linspace(0, idx.numel() - 1, int(n_obs), dtype=torch.float64).round().long()
        idx = idx[pick]
    return idx


def per_demo(x, n: int) -> list:
    """Broadcast a per-demo argument to a list of ``n`` entries.

    Args:
        x: None or a string (the same for every demo), or a sequence of ``n`` entries.
        n: the number of demos.

    Returns:
        a list of length ``n``.
    """
    if x is None or isinstance(x, str):
        return [x] * n
    x = list(x)
    if len(x) != n:
        raise ValueError(f"expected {n} per-demo entries, got {len(x)}")
    return x


def predict_inferred(model: InteractionProMP, demos, fraction: float = 1.0,
                     observed_phases=None, samples=None, n_obs: int | None = None,
                     mode: str = "map", noise=None, squeeze: bool = True,
                     max_bytes: int = MAX_BYTES) -> InferredPrediction:
    """Predict the inferred (robot) DoFs of demos from their observed (human) DoFs.

    Each demo is conditioned (eq. 5, 16) on its observed DoFs at the chosen samples
    (default: its first ``fraction`` of samples) and the robot DoFs are predicted, as the
    posterior trajectory mean of eq. (19), at *its own phases*. Demos are batched into few
    :meth:`~InteractionProMP.condition` calls: observations are NaN-padded to a common
    length (NaN = missing, exact), chunked to ``max_bytes``.

    Args:
        model: fitted :class:`InteractionProMP`.
        demos: :class:`Demonstrations` (B demos) or one demo given as
            ``Demonstrations`` of length 1 -- the output then has no batch dim.
        fraction: observed fraction of each demo's samples (see :func:`observation_indices`).
        observed_phases: optional B arrays ``(T_i,)``: the phase *attributed* to each sample
            of the observations (default the demo's own phases), e.g. a wrong time
            alignment (Sect. 5.1); values outside [0, 1] are clipped.
        samples: ``"last"`` or B index arrays (see :func:`observation_indices`).
        n_obs: condition on at most ``n_obs`` evenly spaced samples per demo.
        mode: ``"map"`` (component C, eq. 20, the paper) or ``"mixture"`` (mean of the
            mixture of the conditioned components).
        noise: observation noise variance: None (the model's ``obs_noise_``), a scalar, ``(P,)``
            per DoF, ``(P, P)`` per time step or ``(n*P, n*P)`` (time-major) for the whole
            sequence (as in :meth:`~torchpromp.InteractionProMP.condition`).
        squeeze: for a single demo, return ``mean`` ``(T, Q)``, ``probs`` ``(K,)``.
        max_bytes: memory budget of the largest intermediate of one conditioning call.

    Returns:
        :class:`InferredPrediction`: ``mean`` B ``(T_i, Q)``, ``probs`` ``(B, K)``,
        ``component`` ``(B,)``.
    """
    _check_arguments(model, demos, mode)
    B = len(demos)

    out = model.inferred or list(range(model.n_dofs))

    def predict_chunk(chunk, Z, V, phases_out):
        post = model.condition(Z, V, dofs=list(model.observed), noise=noise)
        return _output_means(post, phases_out, out, mode), post.probs

    preds, probs = _predict(model, demos, predict_chunk, fraction, observed_phases, samples,
                            n_obs, max_bytes)
    comp = probs.argmax(-1)
    if B == 1 and squeeze:
        return InferredPrediction(preds[0], probs[0], comp[0], out)
    return InferredPrediction(preds, probs, comp, out)


def predict_inferred_each(models: list, demos, fraction: float = 1.0, samples=None,
                          n_obs: int | None = None, mode: str = "map",
                          max_bytes: int = MAX_BYTES) -> InferredPrediction:
    """:func:`predict_inferred` of demo ``i`` by its own model ``models[i]``, batched.

    The B models (e.g. the folds of a cross-validation) differ in their priors: their
    weights ``(B, K)``, means ``(B, K, D*N)``, covariances ``(B, K, D*N, D*N)`` and
    observation noises ``(B, D)`` are stacked and every demo is conditioned on its own
    prior (eq. 5, 9, 16-18) in few batched calls; the posterior trajectory means (eq. 19,
    the component C of eq. 20 with ``mode="map"``) and ``p(k | y*)`` (eq. 16) equal
    ``predict_inferred(models[i], demos[i], ...)`` up to rounding (tested to 1e-10).
    Models that do not share K, the DoFs and the basis are predicted one by one.

    Args:
        models: B fitted :class:`InteractionProMP` models.
        demos: B :class:`Demonstrations`.
        fraction: observed fraction of each demo's samples (see :func:`observation_indices`).
        samples: ``"last"`` or B index arrays (see :func:`observation_indices`).
        n_obs: condition on at most ``n_obs`` evenly spaced samples per demo.
        mode: ``"map"`` or ``"mixture"`` (as :func:`predict_inferred`).
        max_bytes: memory budget of the largest intermediate of one conditioning call.

    Returns:
        :class:`InferredPrediction`: ``mean`` B ``(T_i, Q)``, ``probs`` ``(B, K)``,
        ``component`` ``(B,)`` (no squeezing, also for B = 1).
    """
    if not isinstance(demos, Demonstrations):
        raise TypeError("predict_inferred_each: demos must be Demonstrations")
    models = list(models)
    B = len(demos)
    if len(models) != B:
        raise ValueError(f"predict_inferred_each: {len(models)} models for {B} demos")
    for mdl in models:
        _check_arguments(mdl, demos, mode)
    if B == 0:
        raise ValueError("predict_inferred_each: no demos")
    first = models[0]
    out = first.inferred or list(range(first.n_dofs))
    smp = per_demo(samples, B)
    if not all(_compatible(first, mdl) for mdl in models[1:]):
        each = [predict_inferred(mdl, demos[i], fraction, samples=smp[i:i + 1], n_obs=n_obs,
                                 mode=mode, max_bytes=max_bytes)
                for i, mdl in enumerate(models)]
        probs = torch.stack([p.probs for p in each])
        return InferredPrediction([p.mean for p in each], probs, probs.argmax(-1), out)
    layout = first.layout()
    obs = list(first.observed)
    dev = first.device
    D, N, Q = first.n_dofs, first.n_basis, len(out)
    o_idx = torch.as_tensor(sorted(obs), dtype=torch.long, device=dev)    # blocks O
    r_idx = torch.as_tensor(out, dtype=torch.long, device=dev)            # output DoFs R
    noise = torch.stack([mdl.obs_noise_[obs] for mdl in models])            # (B, P)

    def predict_chunk(chunk, Z, V, phases_out):
        pick = [models[i] for i in chunk]
        logw = torch.log(torch.stack([mdl.weights_ for mdl in pick]))     # (b, K)
        # the prior blocks conditioning reads (eq. 5, 18), stacked: (b, K, C*N[, C*N])
        mean_o, cov_oo = stack_rows(pick, o_idx), stack_blocks(pick, o_idx, o_idx)
        # long sequences as N pseudo-observations per DoF (exact; eq. 5, 18)
        ob = compressed_observations(layout.basis, Z, V, noise[chunk], obs,
                                     predicted_var_bound(layout.basis, cov_oo),
                                     ~torch.isnan(V))
        if ob is None:
            # each query's own noise, diag(noise_i) per time step: (b, n*P, n*P)
            R = torch.diag_embed(noise[chunk].repeat(1, Z.shape[-1]))
            _, ob = layout.observations(Z, V, obs, R)
        cond = condition_observed(mean_o, cov_oo, ob.phi, ob.dof_idx, ob.y, ob.mask,
                                  ob.noise, N)
        ll = cond.log_likelihood
        if ob.log_constant is not None:
            ll = ll + ob.log_constant.unsqueeze(-1)
        probs = mixture_probs(logw, ll)                                     # (b, K), eq. 16
        mean_r, cov_ro = stack_rows(pick, r_idx), stack_blocks(pick, r_idx, cond.blocks)
        if mode == "map":                                 # component C (eq. 19-20)
            w = component_mean_rows(mean_r, cov_ro, cond, probs.argmax(-1))
        else:                                             # the mean is linear in the weights
            w = (probs.unsqueeze(-1) * posterior_mean_rows(mean_r, cov_ro, cond)).sum(-2)
        Zout, lens = pad_phases(phases_out)
        _, phi_out, _ = layout.output_basis(Zout, out)
        mean = basis_product(phi_out, w.reshape(-1, Q, N))                   # (b, T, Q)
        return [mean[j, :n] for j, n in enumerate(lens)], probs

    def stack_rows(pick, rows):                                   # (b, K, R*N)
        return torch.stack([_dof_rows(mdl.means_, rows, D, N) for mdl in pick])

    def stack_blocks(pick, rows, cols):                           # (b, K, R*N, C*N)
        return torch.stack([_dof_block(mdl.covariances_, rows, cols, D, N) for mdl in pick])

    def query_bytes(m):          # innovation blocks (K, m, m) and H Sigma[:, O] (K, m, C*N)
        return first.n_components * m * (m + N * len(obs)) * 8

    preds, probs = _predict(first, demos, predict_chunk, fraction, None, smp, n_obs,
                            min(int(max_bytes), FOLD_CHUNK_BYTES), query_bytes)
    return InferredPrediction(preds, probs, probs.argmax(-1), out)


#: bytes of the innovation blocks of the queries :func:`predict_inferred_each` conditions
#: together: each query has its own prior, so a batch saves only Python overhead, and
#: small batches keep the blocks in cache
FOLD_CHUNK_BYTES = 4 * 2**20


def _contiguous(idx: torch.Tensor):
    """``(start, length)`` when ``idx`` is ``start, start + 1, ...``, else None."""
    v = idx.tolist()
    return (v[0], len(v)) if v and v == list(range(v[0], v[0] + len(v))) else None


def _dof_rows(mean: torch.Tensor, rows: torch.Tensor, D: int, N: int) -> torch.Tensor:
    """``mean[..., rows blocks]`` ``(..., K, R*N)`` of ``(..., K, D*N)``; a slice when the
    DoFs are contiguous."""
    span = _contiguous(rows)
    if span is not None:
        return mean[..., span[0] * N:(span[0] + span[1]) * N]
    return mean.reshape(*mean.shape[:-1], D, N).index_select(-2, rows).flatten(-2)


def _dof_block(cov: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor, D: int,
               N: int) -> torch.Tensor:
    """:func:`~torchpromp.core.conditioning.cov_block` ``(..., K, R*N, C*N)``, by slicing
    when both DoF sets are contiguous (the same entries)."""
    r, c = _contiguous(rows), _contiguous(cols)
    if r is None or c is None:
        return cov_block(cov, rows, cols, D, N)
    return cov[..., r[0] * N:(r[0] + r[1]) * N, c[0] * N:(c[0] + c[1]) * N]


def _check_arguments(model: InteractionProMP, demos, mode: str) -> None:
    if mode not in ("map", "mixture"):
        raise ValueError(f"mode must be 'map' or 'mixture', got {mode!r}")
    if not isinstance(demos, Demonstrations):
        raise TypeError("predict_inferred: demos must be Demonstrations (use demos[i] for one)")
    if model.means_.numel() == 0:
        raise RuntimeError("predict_inferred: the model is not fitted yet: call fit(demos) "
                           "first")
    names, known = list(demos.dof_names), list(model.dof_names)
    if demos.n_dofs != model.n_dofs:
        raise ValueError(f"predict_inferred: the demos have {demos.n_dofs} DoFs {names}, the "
                         f"model {model.n_dofs} {known}")
    if names != known and sorted(names) == sorted(known):
        raise ValueError(f"predict_inferred: the demos have the model's DoFs in another order "
                         f"(dof_names {names}, the model's {known}): reorder the columns")


def _compatible(a: InteractionProMP, b: InteractionProMP) -> bool:
    """Whether two fitted models condition and predict with the same layout (K, DoFs,
    basis), so that their priors can be stacked."""
    ba, bb = a.basis_module, b.basis_module
    return (a.n_components == b.n_components and a.means_.shape == b.means_.shape
            and list(a.dof_names) == list(b.dof_names) and list(a.observed) == list(b.observed)
            and list(a.inferred or []) == list(b.inferred or [])
            and a.dtype == b.dtype and a.device == b.device
            and ba.n_basis == bb.n_basis and ba.width == bb.width
            and ba.normalize == bb.normalize and torch.equal(ba.centers, bb.centers))


def _predict(model: InteractionProMP, demos, predict_chunk, fraction, observed_phases,
             samples, n_obs, max_bytes: int, query_bytes=None):
    """The observations and chunking shared by :func:`predict_inferred` and
    :func:`predict_inferred_each`.

    ``predict_chunk(chunk, Z (b, n), V (b, n, P), phases_out)`` predicts the demos
    ``chunk`` from NaN-padded observations at their b output phases ``(T_j,)``, returning
    ``(b (T_j, Q) means, probs (b, K))``; ``model`` gives the layout (DoFs, K, N).
    A chunk's queries take at most ``max_bytes``, at ``query_bytes(m)`` bytes for a query
    of m entries (default: the largest intermediate of :meth:`~InteractionProMP.
    condition`). Returns ``(B (T_i, Q) means, probs (B, K))``.
    """
    dt, dev = model.dtype, model.device
    B = len(demos)
    obs = list(model.observed)
    D, N, K = model.n_dofs, model.n_basis, model.n_components
    phases = demos.phases()
    att = per_demo(observed_phases, B)
    smp = per_demo(samples, B)
    zs, vs = [], []
    for i in range(B):
        y, z = demos.trajectories[i], phases[i]
        try:
            idx = observation_indices(y.shape[0], fraction, smp[i], n_obs)
        except ValueError as err:
            if smp[i] is None or isinstance(smp[i], str):
                raise
            raise ValueError(f"demo {i}: {err}") from None
        za = z if att[i] is None else torch.as_tensor(att[i], dtype=torch.float64).reshape(-1)
        if za.numel() != y.shape[0] or not bool(torch.isfinite(za).all()):
            raise ValueError(f"observed_phases[{i}]: expected {y.shape[0]} finite phases (one "
                             f"per sample of demo {i}), got {za.numel()}"
                             + ("" if za.numel() != y.shape[0] else " with NaN or inf"))
        zs.append(za[idx].clamp(0.0, 1.0))
        vs.append(y[idx][:, obs])
    preds: list = [None] * B
    probs = torch.empty(B, K, dtype=dt, device=dev)
    if query_bytes is None:
        # one query's largest intermediate: H Sigma H^T via a gather, (K, m, m, N), plus
        # (K, m, N, d)
        def query_bytes(m):
            return K * m * (m * N + D * N) * 8
    order = sorted(range(B), key=lambda i: zs[i].numel())
    start = 0
    while start < B:
        stop = start + 1
        while stop < B:
            m = zs[order[stop]].numel() * len(obs)     # the largest of the chunk (sorted)
            if (stop - start + 1) * query_bytes(m) > max_bytes:
                break
            stop += 1
        chunk = order[start:stop]
        n_max = max(zs[i].numel() for i in chunk)
        Z = torch.zeros(len(chunk), n_max, dtype=dt)
        V = torch.full((len(chunk), n_max, len(obs)), math.nan, dtype=dt)
        for j, i in enumerate(chunk):
            n = zs[i].numel()
            Z[j, :n] = zs[i]
            V[j, :n] = vs[i]
        means, p = predict_chunk(chunk, Z.to(dev), V.to(dev), [phases[i] for i in chunk])
        for i, mean in zip(chunk, means):
            preds[i] = mean.cpu()
        probs[torch.as_tensor(chunk, device=dev)] = p
        start = stop
    return preds, probs


def pad_phases(phases_out: list) -> tuple:
    """Output phases of b queries as one ``(b, T_max)`` batch.

    Args:
        phases_out: b ``(T_j,)`` phases.

    Returns:
        ``(Z (b, T_max), lens)``: ragged rows padded with the valid phase 1.0 (slice the
        results to ``lens[j]``).
    """
    lens = [int(z.numel()) for z in phases_out]
    Zout = torch.ones(len(lens), max(lens), dtype=torch.float64)
    for j, z in enumerate(phases_out):
        Zout[j, :lens[j]] = z
    return Zout, lens


def _output_means(post, phases_out: list, dofs: list, mode: str) -> list:
    """Posterior trajectory means (eq. 19) of a batch of b queries, each at its own phases
    ``phases_out`` b ``(T_j,)`` (:func:`pad_phases`). Returns b ``(T_j, Q)``."""
    Zout, lens = pad_phases(phases_out)
    mean = post.trajectory(Zout, dofs=dofs, mode=mode).mean          # (b, T_max, Q)
    return [mean[j, :n] for j, n in enumerate(lens)]
