"""Replaying demonstrations at another speed (Sect. 5.1: the human moves faster or slower
than in the demonstrations)."""

from __future__ import annotations

import numpy as np
import torch

from ..data.demonstrations import Demonstrations

__all__ = ["time_scale"]


def time_scale(demos: Demonstrations, factor: float, resample: bool = False) -> Demonstrations:
    """Play every demo ``factor`` times as fast (Sect. 5.1, Fig. 17).

    Times become ``t0 + (t - t0) / factor``: ``factor = 1.25`` is 25 % faster (duration
    / 1.25), ``0.75`` slower, ``1.5``, ``2`` ... The paper evaluates the rates 0.75, 1, 1.25
    and 1.5 (its footnote reads a *rate* of 1.25 as a human 25 % *slower* than the model,
    i.e. ``factor = 1 / rate`` here). The input is never modified.

    Args:
        demos: Demonstrations.
        factor: speed factor > 0.
        resample: if True, linearly resample each scaled demo at its original sampling
            period (so a faster demo has fewer samples); else keep the samples and scale
            the time stamps.

    Returns:
        new Demonstrations (same DoF names, observed DoFs, labels; ``targets`` copied).
    """
    if not isinstance(demos, Demonstrations):
        raise TypeError(f"time_scale: demos must be Demonstrations, got "
                        f"{type(demos).__name__}")
    if isinstance(factor, str):
        raise TypeError(f"time_scale: factor must be a number > 0, got {factor!r}")
    factor = float(factor)
    if not (factor > 0 and np.isfinite(factor)):
        raise ValueError(f"time_scale: factor must be a finite number > 0, got {factor}")
    trajs, tms = [], []
    for y, t in zip(demos.trajectories, demos.times):
        y = y.clone()
        ts = t[0] + (t - t[0]) / factor
        if resample:
            dt = float((t[-1] - t[0]) / (t.shape[0] - 1))
            n = max(2, int(np.floor(float(ts[-1] - ts[0]) / dt + 1e-9)) + 1)
            tn = ts[0] + dt * torch.arange(n, dtype=torch.float64)
            tn[-1] = min(float(tn[-1]), float(ts[-1]))
            yn = np.stack([np.interp(tn.numpy(), ts.numpy(), y[:, d].numpy())
                           for d in range(y.shape[1])], axis=1)
            y, ts = torch.as_tensor(yn), tn
        trajs.append(y)
        tms.append(ts)
    out = Demonstrations(trajs, tms, dof_names=demos.dof_names, observed=demos.observed,
                         labels=demos.labels, sources=demos.sources)
    if hasattr(demos, "targets"):
        out.targets = demos.targets.clone()
    return out
