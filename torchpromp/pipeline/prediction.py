"""Batched prediction of the inferred (robot) DoFs of demonstrations from their observed
(human) DoFs: many demos per :meth:`~torchpromp.InteractionProMP.condition` call, each with
its own observations (NaN-padded: NaN = missing is exact) and its own output phases."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchpromp.data.demonstrations import Demonstrations
from torchpromp.model.interaction import InteractionProMP
from torchpromp.pipeline.resources import MAX_BYTES

__all__ = ["InferredPrediction", "observation_indices", "per_demo", "predict_inferred"]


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
    """
    if isinstance(samples, str):
        if samples != "last":
            raise ValueError(f"samples must be 'last', indices or None, got {samples!r}")
        idx = torch.tensor([n_samples - 1])
    elif samples is not None:
        idx = torch.as_tensor(samples, dtype=torch.long).reshape(-1)
    else:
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
        noise: observation noise as in :meth:`InteractionProMP.condition`.
        squeeze: for a single demo, return ``mean`` ``(T, Q)``, ``probs`` ``(K,)``.
        max_bytes: memory budget of the largest intermediate of one conditioning call.

    Returns:
        :class:`InferredPrediction`: ``mean`` B ``(T_i, Q)``, ``probs`` ``(B, K)``,
        ``component`` ``(B,)``.
    """
    if mode not in ("map", "mixture"):
        raise ValueError(f"mode must be 'map' or 'mixture', got {mode!r}")
    if not isinstance(demos, Demonstrations):
        raise TypeError("predict_inferred: demos must be Demonstrations (use demos[i] for one)")
    if model.means_.numel() == 0:
        raise RuntimeError("predict_inferred: the model is not fitted yet: call fit(demos) "
                           "first")
    dt, dev = model.dtype, model.device
    B = len(demos)
    obs = list(model.observed)
    out = model.inferred or list(range(model.n_dofs))
    D, N, K = model.n_dofs, model.n_basis, model.n_components
    phases = demos.phases()
    att = per_demo(observed_phases, B)
    smp = per_demo(samples, B)
    zs, vs = [], []
    for i in range(B):
        y, z = demos.trajectories[i], phases[i]
        idx = observation_indices(y.shape[0], fraction, smp[i], n_obs)
        za = z if att[i] is None else torch.as_tensor(att[i], dtype=torch.float64).reshape(-1)
        zs.append(za[idx].clamp(0.0, 1.0))
        vs.append(y[idx][:, obs])
    preds: list = [None] * B
    probs = torch.empty(B, K, dtype=dt, device=dev)
    # one query's largest intermediate: H Sigma H^T via a gather, (K, m, m, N), plus (K, m, N, d)
    order = sorted(range(B), key=lambda i: zs[i].numel())
    start = 0
    while start < B:
        stop = start + 1
        while stop < B:
            m = zs[order[stop]].numel() * len(obs)     # the largest of the chunk (sorted)
            if (stop - start + 1) * K * m * (m * N + D * N) * 8 > max_bytes:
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
        post = model.condition(Z.to(dev), V.to(dev), dofs=obs, noise=noise)
        for i, mean in zip(chunk, _output_means(post, [phases[i] for i in chunk], out, mode)):
            preds[i] = mean.cpu()
        probs[torch.as_tensor(chunk, device=dev)] = post.probs
        start = stop
    comp = probs.argmax(-1)
    if B == 1 and squeeze:
        return InferredPrediction(preds[0], probs[0], comp[0], out)
    return InferredPrediction(preds, probs, comp, out)


def _output_means(post, phases_out: list, dofs: list, mode: str) -> list:
    """Posterior trajectory means (eq. 19) of a batch of b queries, each at its own phases.

    ``phases_out``: b ``(T_j,)``; ragged rows are padded with the valid phase 1.0 and the
    result sliced. Returns b ``(T_j, Q)``.
    """
    lens = [int(z.numel()) for z in phases_out]
    Zout = torch.ones(len(lens), max(lens), dtype=torch.float64)
    for j, z in enumerate(phases_out):
        Zout[j, :lens[j]] = z
    mean = post.trajectory(Zout, dofs=dofs, mode=mode).mean          # (b, T_max, Q)
    return [mean[j, :n] for j, n in enumerate(lens)]
