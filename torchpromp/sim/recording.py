"""What makes a recording realistic (:mod:`.realistic`): train/test generators, smooth
monotone time warps, irregular clocks, partial coupling of two agents' latents, sensor
noise and dropped samples."""

from __future__ import annotations

import numpy as np

from ..data.validation import check_integer, check_number
from .checks import check_samples

__all__ = ["check_options", "couple_latents", "demo_clock", "drop_samples", "finish_recording",
           "knots", "n_demos", "random_rotation", "split_generators", "time_warp"]

_SPLITS = {"train": 1, "test": 2}


def split_generators(seed, split: str):
    """``(task_rng, demo_rng)``: task parameters from ``seed`` only, demos from both.

    ``seed`` is None, a ``numpy.random.Generator`` or an integer >= 0 (a bool, a string or
    a float with a fraction is a ``TypeError``: it is never rounded)."""
    if not isinstance(split, str) or split not in _SPLITS:
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    if isinstance(seed, np.random.Generator):
        base = int(seed.integers(0, 2 ** 63))
    elif seed is None:
        base = int(np.random.SeedSequence().entropy % (2 ** 63))
    else:
        base = check_integer("seed", seed, 0)
    task = np.random.default_rng(np.random.SeedSequence([base, 0]))
    demo = np.random.default_rng(np.random.SeedSequence([base, _SPLITS[split]]))
    return task, demo


def check_options(demos_per_task, coupling, noise, drop, duration, rate, timing):
    """Check the options every realistic scenario shares; return ``(low, high)``.

    Every value is checked for its type and range (NaN and inf are refused) and the
    message names the argument.
    """
    if isinstance(demos_per_task, (str, bytes)) or not hasattr(demos_per_task, "__len__") \
            or len(demos_per_task) != 2:
        raise TypeError(f"demos_per_task must be a pair (low, high) of integers, "
                        f"got {demos_per_task!r}")
    lo, hi = (check_integer("demos_per_task", v) for v in demos_per_task)
    if not 1 <= lo <= hi:
        raise ValueError(f"demos_per_task must be (low, high) with 1 <= low <= high, "
                         f"got {demos_per_task}")
    check_number("coupling", coupling, 0.0, 1.0)
    check_number("noise", noise, 0.0)
    check_number("drop", drop, 0.0, 1.0, upper_open=True)
    check_number("duration", duration, 0.0, lower_open=True)
    check_number("rate", rate, 0.0, lower_open=True)
    check_number("timing", timing, 0.0, 1.0, upper_open=True)
    check_samples("scenario", float(duration) * (1.0 + float(timing)), rate)
    return lo, hi


def sigmoid(x):
    """The logistic function ``1 / (1 + exp(-x))``, computed as ``(1 + tanh(x / 2)) / 2``.

    Args:
        x: array ``(...)`` or number.

    Returns:
        array of ``x``'s shape, in (0, 1).
    """
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def time_warp(rng: np.random.Generator, strength: float = 0.25, n_steps: int = 3):
    """A random smooth, monotone time warp of the unit interval.

    ``w(u) = (u + g * sum_k a_k S_k(u)) / (1 + g * sum_k a_k)`` with ``g = 4 * strength``,
    ``a_k ~ U(0, 1)`` and ``S_k`` a sigmoid step centred at ``c_k ~ U(0.15, 0.85)`` with
    width ``U(0.06, 0.2)``, rescaled to ``S_k(0) = 0, S_k(1) = 1``. Every term increases,
    so ``w`` is strictly increasing, infinitely smooth, with ``w(0) = 0`` and ``w(1) = 1``;
    ``strength = 0`` gives the identity.

    Args:
        rng: the random generator.
        strength: warp strength (>= 0); the scenarios pass their ``timing``.
        n_steps: number of sigmoid steps.

    Returns:
        A function mapping an array ``(T,)`` of phases in [0, 1] to ``(T,)`` warped phases.
    """
    g = 4.0 * float(strength)
    a = rng.uniform(0.0, 1.0, n_steps)
    c = rng.uniform(0.15, 0.85, n_steps)
    s = rng.uniform(0.06, 0.2, n_steps)
    s0, s1 = sigmoid(-c / s), sigmoid((1.0 - c) / s)

    def w(u):
        u = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
        steps = (sigmoid((u[:, None] - c) / s) - s0) / (s1 - s0)
        out = (u + g * steps @ a) / (1.0 + g * a.sum())
        return np.clip(out, 0.0, 1.0)

    return w


def random_rotation(rng: np.random.Generator, n: int = 3) -> np.ndarray:
    """A random ``(n, n)`` orthogonal matrix (QR of a Gaussian matrix, signs fixed)."""
    q, r = np.linalg.qr(rng.standard_normal((n, n)))
    return q * np.sign(np.diag(r))


def couple_latents(rng, u_a, coupling, R=None):
    """The inferred agent's standard-normal latent: ``sqrt(c) u_a R^T + sqrt(1-c) e``."""
    mapped = u_a if R is None else u_a @ R.T
    e = rng.standard_normal(u_a.shape)
    return np.sqrt(coupling) * mapped + np.sqrt(1.0 - coupling) * e


def demo_clock(rng, duration, rate, timing):
    """Duration uniform in ``duration * [1 - timing, 1 + timing]`` and its sample times.

    Returns ``(t (T,), phase (T,))``: ``T = round(d * rate) + 1`` equally spaced times
    from 0 to exactly ``d`` and ``phase = t / d``.
    """
    d = duration * (1.0 + rng.uniform(-timing, timing))
    n = max(round(d * rate) + 1, 3)
    t = np.linspace(0.0, d, n)
    return t, t / d


def drop_samples(rng, n: int, drop: float) -> np.ndarray:
    """Sorted indices of the kept samples: ``round(drop * n)`` interior ones removed."""
    k = min(round(drop * n), n - 2)
    keep = np.ones(n, dtype=bool)
    if k > 0:
        keep[1 + rng.choice(n - 2, size=k, replace=False)] = False
    return np.flatnonzero(keep)


def finish_recording(rng, t, y, noise, drop):
    """Sensor noise, then dropped samples; ``(t_kept, y_kept)``."""
    if noise > 0.0:
        y = y + noise * rng.standard_normal(y.shape)
    keep = drop_samples(rng, t.shape[0], drop)
    return t[keep], y[keep]


def n_demos(rng, n_tasks, lo, hi):
    """The number of demos of each task, uniform over the integers ``lo .. hi``.

    Args:
        rng: the ``numpy.random.Generator``.
        n_tasks: the number of tasks.
        lo: the fewest demos per task.
        hi: the most demos per task (inclusive).

    Returns:
        ``(n_tasks,)`` integer array.
    """
    return rng.integers(lo, hi + 1, size=n_tasks)


def knots(rng, K):
    """Nominal phase fractions ``(K,)`` of K via points: 0, evenly spaced interior
    fractions jittered by +-0.08, 1 (strictly increasing for K <= 5)."""
    f = np.linspace(0.0, 1.0, K)
    f[1:-1] += rng.uniform(-0.08, 0.08, K - 2)
    return f
