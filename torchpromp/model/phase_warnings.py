"""What a phase estimate says about its own input: the warnings of
:func:`~torchpromp.model.phase_estimation.estimate_phase`.

Each names what it saw and what to do: an estimate at the edge of its grid, a start after
every observation, most observations after the movement's end (time stamps in
milliseconds where the demos had seconds), and many densely sampled observations spanning a
sliver of the movement (time stamps in minutes). The online conditioner logs none of them
(they would repeat at every update).
"""

from __future__ import annotations

import logging

import torch

__all__ = ["MAX_SAMPLES_PER_DURATION", "MIN_SPAN", "MIN_SPAN_ROWS", "at_edge",
           "warn_about_estimate"]

# the warnings are estimate_phase's: logged under its name, where users configure it
logger = logging.getLogger("torchpromp.model.phase_estimation")

#: observations spanning less than this fraction of the demos' mean duration ...
MIN_SPAN = 0.05
#: ... sampled more densely than this many samples per mean duration (a 3 s movement at
#: 1.7 kHz; in minutes, 60 Hz already looks like 3.6 kHz) ...
MAX_SAMPLES_PER_DURATION = 5000
#: ... with at least this many observed rows get the units warning (in minutes, a whole
#: movement spans 1/60 of the demos' duration at their mean speed)
MIN_SPAN_ROWS = 5


def at_edge(value: float, grid: torch.Tensor) -> bool:
    """Whether ``value`` is at the first or last point of the sorted ``grid``.

    Args:
        value: the estimate.
        grid: ``(G,)`` the sorted candidates.
    """
    lo, hi = float(grid[0]), float(grid[-1])
    tol = 1e-9 * max(hi - lo, abs(hi), abs(lo), 1e-300)
    return value <= lo + tol or value >= hi - tol


def warn_about_estimate(est, times: torch.Tensor, values: torch.Tensor,
                        speed_factors: torch.Tensor, offsets: torch.Tensor, duration: float,
                        t_ref: float) -> None:
    """Log the warnings an estimate calls for.

    Args:
        est: the :class:`~torchpromp.core.phase.PhaseEstimate`, on the clock of ``times``.
        times: ``(n,)`` the observation times [s], relative to the first observed one.
        values: ``(n, P)`` the observations (NaN = missing).
        speed_factors: ``(A,)`` the coarse grid of alpha.
        offsets: ``(O,)`` the coarse grid of t0 (on the clock of ``times``).
        duration: the mean demo duration ``duration_`` [s].
        t_ref: the first observed time on the caller's clock [s] (for the messages).
    """
    edges = [f"{name} = {val:.4g}{unit} (grid {float(g[0]):.4g} .. {float(g[-1]):.4g}{unit})"
             for name, val, g, unit in (("alpha", est.alpha, speed_factors, ""),
                                        ("t0", est.t0, offsets, " s from the first observation"))
             if g.numel() > 1 and at_edge(val, g)]
    if edges:
        logger.warning("phase estimate at the edge of its grid: %s. The observations may "
                       "not determine the timing (early, nearly-at-rest samples are a known "
                       "case, see the README, 'Phase (speed) estimation'): widen "
                       "speed_factors/offsets or observe more of the movement",
                       ", ".join(edges))
    if est.t0 > float(times.max()):
        logger.warning("phase estimate: the estimated start (t0 %.4g s) is after every "
                       "observation, so all of them lie before the movement (phase 0) and "
                       "tell nothing of its timing: give offsets that include the start, or "
                       "observe the movement itself", est.t0 + t_ref)
    # most observations after the movement's end: time stamps in other units (ms) than
    # the demos' (early samples before the estimated start are common: at rest)
    late = int(((times - est.t0) / (est.alpha * duration) > 1 + 1e-9).sum())
    if 2 * late > times.numel():
        logger.warning("phase estimate: %d of %d observations fall after the end of the "
                       "movement (phase > 1, clipped) at the estimated timing (alpha %.4g, "
                       "t0 %.4g s; the demos last %.4g s on average): are the time stamps "
                       "in seconds, as the demonstrations' were?", late, times.numel(),
                       est.alpha, est.t0 + t_ref, duration)
    # many observations, densely sampled, within a sliver of the movement: time stamps in
    # minutes (or hours); a short window of a stream in seconds is not that dense
    seen = torch.sort(times[~torch.isnan(values).all(-1)]).values
    if seen.numel() >= MIN_SPAN_ROWS:
        span = float(seen[-1] - seen[0])
        step = float(torch.diff(seen).median())
        if span < MIN_SPAN * duration and step < duration / MAX_SAMPLES_PER_DURATION:
            logger.warning("phase estimate: %d observations span %.3g s, %.2g of the demos' "
                           "mean duration (%.4g s), one every %.3g s: are the time stamps "
                           "in seconds, as the demonstrations' were? (in minutes they "
                           "would look like this)", seen.numel(), span, span / duration,
                           duration, step)
