"""The live case of an evaluation: the timing estimated from time stamps (``"live"``).

``evaluate_model``'s reconstruction conditions each demo at its own phases, ``(t - t_start)
/ its whole duration``: the offline case, where the recording's duration is known. Live it
is not known yet. :func:`live_quality` gives the first fraction of each demo's observed
samples with their time stamps only to :func:`~torchpromp.condition_with_phase` (speed
factor and start time estimated, eq. 18 on a grid with the speed prior), reads the
inferred DoFs at the demo's own time stamps through the estimated timing, and compares
with the offline prediction from the same samples.
"""

from __future__ import annotations

import logging
import math

import torch

from torchpromp.core.phase import candidate_phases
from torchpromp.model.interaction import InteractionProMP
from torchpromp.model.phase_estimation import condition_with_phase
from torchpromp.pipeline.metrics import rms
from torchpromp.pipeline.prediction import observation_indices
from torchpromp.pipeline.quality import z_values
from torchpromp.progress import progress_bar

__all__ = ["LIVE_SAMPLES", "live_quality"]

logger = logging.getLogger(__name__)

#: observed samples per demo given to the live estimate (evenly spaced over the fraction;
#: the timing's cost grows with them)
LIVE_SAMPLES = 15


class _EdgeCounter(logging.Filter):
    """Counts, and keeps off the console, phase estimation's per-demo "at the edge of its
    grid" warnings (the result reports their number instead)."""

    def __init__(self):
        super().__init__()
        self.count = 0

    def filter(self, record: logging.LogRecord) -> bool:
        if "edge of its grid" in record.getMessage():
            self.count += 1
            return False
        return True


#: the half-width of the central 95 % band [standard deviations]
_Z95 = float(z_values((0.95,))[0])


def _score(mean, std, truth):
    """``(RMS, fraction of the truth inside the 95 % band)`` of one demo's prediction."""
    inside = ((mean - truth).abs() <= _Z95 * std).double().mean()
    return float(rms(mean, truth)), inside


def live_quality(model: InteractionProMP, demos, fractions, n_obs: int = LIVE_SAMPLES,
                 progress: bool = True) -> dict:
    """Per observed fraction: the live prediction (timing estimated) against the offline one.

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP` with inferred DoFs.
        demos: the M evaluation demos, with time stamps.
        fractions: observed fractions, each in (0, 1].
        n_obs: at most this many evenly spaced samples of each demo's observed part.
        progress: show a progress bar (one step per demo and fraction).

    Returns:
        ``{str(fraction): {"live_rms", "offline_rms", "live_vs_offline",
        "live_coverage_95", "offline_coverage_95", "alpha_median", "alpha_error_median",
        "at_grid_edge", "n_obs"}}``: the mean over demos of each demo's RMS of the inferred
        DoFs (their units), the fraction of true values inside the predictive 95 % band,
        the median estimated speed factor, the median relative error of that factor against
        the recording's own (its duration over ``duration_``), and how many estimates lay at
        the edge of their grid (logged once per fraction, not per demo).
    """
    inf, obs = model.inferred, model.observed
    out = {}
    bar = progress_bar(len(fractions) * len(demos), "live evaluation", enabled=progress,
                       unit="demo")
    source = logging.getLogger("torchpromp.model.phase_estimation")
    for f in fractions:
        live, off, alphas, errors = [], [], [], []
        edges = _EdgeCounter()
        source.addFilter(edges)
        try:
            for t, y, z in zip(demos.times, demos.trajectories, demos.phases()):
                idx = observation_indices(y.shape[0], float(f), None, n_obs)
                truth = y[:, inf]
                post = condition_with_phase(model, t[idx], y[idx][:, obs])
                est = post.phase_estimate
                zo = candidate_phases(t, t.new_tensor([est.alpha]), t.new_tensor([est.t0]),
                                      est.duration)[0, 0]          # the demo's own stamps
                tr = post.trajectory(zo, inf)
                live.append(_score(tr.mean, tr.std, truth))
                at_own = model.condition(z[idx], y[idx][:, obs]).trajectory(z, inf)
                off.append(_score(at_own.mean, at_own.std, truth))
                alphas.append(est.alpha)
                # the speed factor the recording had: its duration over the demos' mean
                truth_alpha = float(t[-1] - t[0]) / est.duration
                errors.append(abs(est.alpha / truth_alpha - 1.0))
                bar.update(1)
        finally:
            source.removeFilter(edges)
        if edges.count:
            logger.warning(
                "live evaluation, first %g: %d of %d timing estimates at the edge of their "
                "grid (the observed samples did not determine the speed or start)", f,
                edges.count, len(demos))
        lr = sum(r for r, _ in live) / len(live)
        orr = sum(r for r, _ in off) / len(off)
        out[str(float(f))] = {
            "live_rms": lr, "offline_rms": orr,
            "live_vs_offline": lr / orr if orr > 0 else math.nan,
            "live_coverage_95": float(torch.stack([c for _, c in live]).mean()),
            "offline_coverage_95": float(torch.stack([c for _, c in off]).mean()),
            "alpha_median": float(torch.tensor(alphas, dtype=torch.float64).median()),
            "alpha_error_median": float(torch.tensor(errors, dtype=torch.float64).median()),
            "at_grid_edge": edges.count,
            "n_obs": int(n_obs)}
    bar.close()
    return out
