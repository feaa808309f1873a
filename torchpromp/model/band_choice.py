"""The fitted model's default band: its recording noise and variance scale chosen on the
folds' pooled covariances (the observation noise, the means and the recognition as the grid
chose them; :mod:`torchpromp.model.selection`)."""

from __future__ import annotations

import math

import torch

from .layout import Layout
from .selection_scoring import batched_scores, scored_outputs

__all__ = ["choose_band"]


def choose_band(unit: Layout, logw, means, pooled, weight_var, stacked: dict, best: tuple,
                band_grid, scale_grid, tolerance: float) -> tuple:
    """The recording noise and variance scale of the fitted model's default band, chosen
    on the folds' *pooled* covariances at the chosen ``(reg, s)`` and observation noise
    (the means and the recognition unchanged).

    The grid scores the components' own covariances (5-10 demos each in hundreds of
    dimensions: short bands), and its noise and ``c`` make up for them; the fitted model's
    pooled covariances are wide in those directions (a probe: 97-99 % inside the 95 %
    band). So the band may only narrow: the candidates are the grid's values up to those
    it chose. The band scored is the default one, the most probable component's
    (``mode="map"``, eq. 20); allowed wider, it grew to cover the demos whose task was
    not recognized (``handover_realistic``: 2x too wide early), which is what the mixture
    band (``mode="mixture"``) is for.
    The observation noise stays the grid's: chosen again with the band, it changed which
    task held-out demos were recognized as (docs/notes/quality.md).

    Args:
        unit: the layout with the unit noise (:func:`~.selection.noise_layout`).
        logw: ``(F, K)`` log weights of the folds' components.
        means: ``(F, K, d)``.
        pooled: ``(F, K, d, d)`` the folds' pooled covariances before shrinkage and ``reg``.
        weight_var: ``(d,)`` each weight's DoF variance.
        stacked: ``{prefix: (Zo, V, Zs, truth)}`` the folds' padded held-out queries
            (every prefix scores the same phases ``Zs``).
        best: the chosen key ``(reg, shrinkage, noise, n_factors, scale)``.
        band_grid: the candidate multiples of the residual variance (up to ``best[2]``).
        scale_grid: the candidate variance scales (up to ``best[4]``).
        tolerance: relative score difference counted as a tie.

    Returns:
        ``(band_noise, scale, {(band_noise, scale): score})``; ``(None, best scale, {})``
        when the scoring fails numerically.
    """
    try:
        outs = scored_outputs(unit, means, pooled, weight_var, next(iter(stacked.values()))[2])
        tot = sum(batched_scores(unit, logw, means, pooled, weight_var, [(best[0], best[1])],
                                 *stacked[a], [best[2]], scale_grid, outs,
                                 map_band=True, recording_grid=band_grid)
                  for a in stacked)[..., 0]                                       # (S, G)
    except torch.linalg.LinAlgError:
        return None, best[4], {}
    scores = {(float(v), float(c)): float(tot[i, g]) for i, c in enumerate(scale_grid)
              for g, v in enumerate(band_grid)}
    top = max(scores.values())
    if not math.isfinite(top):
        return None, best[4], scores
    # ties: the more noise, then the larger scale (the wider band)
    return (*max(k for k, val in scores.items()
                 if val >= top - tolerance * max(1.0, abs(top))), scores)
