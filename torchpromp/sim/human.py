"""Human motion model for the synthetic scenarios: minimum-jerk movements and noise.

Human wrist (or wand, mouse) trajectories are minimum-jerk movements through via points
(Flash & Hogan 1985): between two rest points the path follows the 5th-order profile
``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` (zero velocity and acceleration at both ends);
through intermediate via points the minimum-jerk solution is a piecewise quintic whose
first four derivatives are continuous at the via points (the hand does not stop there).
A via point can also be marked as a *stop* (grasping an object), where the movement comes
to rest and restarts. :func:`min_jerk` solves both cases exactly (a small linear system
per movement) for any number of DoFs.

Person-to-person variability is added by perturbing the via points
(:func:`perturb`, ~1-3 cm), the total duration (:func:`sample_duration`, +-15%) and the
relative timing of the via points (:func:`jitter_knots`); measurement effects by
motion-capture noise (:func:`mocap_noise`, sigma ~ 2 mm) and by marker dropouts
(:func:`dropout_mask`: dropped samples are *removed* from the demo, which makes the
lengths ragged; NaN never appears).

All functions are NumPy float64; randomness comes from a ``numpy.random.Generator``.
"""

from __future__ import annotations

import itertools

import numpy as np

__all__ = [
    "as_generator",
    "dropout_mask",
    "jitter_knots",
    "min_jerk",
    "min_jerk_profile",
    "mocap_noise",
    "perturb",
    "sample_duration",
    "sample_times",
]


def as_generator(seed) -> np.random.Generator:
    """A ``numpy.random.Generator`` from an int seed, a Generator (returned as is) or None."""
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(seed)


def min_jerk_profile(tau):
    """The minimum-jerk point-to-point profile and its first two derivatives.

    Args:
        tau: array ``(...)`` of normalized times in [0, 1] (clipped).

    Returns:
        ``(s, ds, dds)`` each ``(...)``: ``s = 10 tau^3 - 15 tau^4 + 6 tau^5``, with
        ``s(0) = 0, s(1) = 1`` and zero velocity and acceleration at both ends.
    """
    tau = np.clip(np.asarray(tau, dtype=np.float64), 0.0, 1.0)
    s = tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)
    ds = 30.0 * tau ** 2 * (1.0 - tau) ** 2
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return s, ds, dds


def _poly_row(h: float, order: int) -> np.ndarray:
    """Row vector ``d^order/dh^order [1, h, h^2, ..., h^5]`` evaluated at ``h``."""
    row = np.zeros(6)
    for j in range(order, 6):
        c = 1.0
        for m in range(order):
            c *= j - m
        row[j] = c * h ** (j - order)
    return row


def _poly_rows(h: np.ndarray, order: int) -> np.ndarray:
    """``(n, 6)``: :func:`_poly_row` for every entry of ``h (n,)``."""
    j = np.arange(6)
    c = np.ones(6)
    for m in range(order):
        c = c * (j - m)
    expo = np.clip(j - order, 0, None)
    return c * h[:, None] ** expo


def _quintic_spline_coeffs(knots: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Coefficients ``(K-1, 6, D)`` of the minimum-jerk spline through ``points (K, D)``.

    Segment k uses the local variable ``h = t - knots[k]``. Rest (zero velocity and
    acceleration) at both ends, C4 continuity at the interior knots (the minimum-jerk
    via-point solution).
    """
    K = knots.shape[0]
    S = K - 1
    n = 6 * S
    A = np.zeros((n, n))
    b = np.zeros((n, points.shape[1]))
    r = 0
    # start at rest
    for order in range(3):
        A[r, 0:6] = _poly_row(0.0, order)
        b[r] = points[0] if order == 0 else 0.0
        r += 1
    for k in range(S):
        h = knots[k + 1] - knots[k]
        # left end of the segment passes through point k
        if k > 0:
            A[r, 6 * k:6 * k + 6] = _poly_row(0.0, 0)
            b[r] = points[k]
            r += 1
        # right end passes through point k+1
        A[r, 6 * k:6 * k + 6] = _poly_row(h, 0)
        b[r] = points[k + 1]
        r += 1
        if k < S - 1:  # continuity of derivatives 1..4 with the next segment
            for order in range(1, 5):
                A[r, 6 * k:6 * k + 6] = _poly_row(h, order)
                A[r, 6 * (k + 1):6 * (k + 1) + 6] = -_poly_row(0.0, order)
                r += 1
    h = knots[-1] - knots[-2]
    for order in (1, 2):  # end at rest
        A[r, 6 * (S - 1):6 * S] = _poly_row(h, order)
        r += 1
    assert r == n
    return np.linalg.solve(A, b).reshape(S, 6, -1)


def min_jerk(points, knots, t, stops=None, derivative: int = 0) -> np.ndarray:
    """Minimum-jerk movement through via points, sampled at times ``t``.

    Args:
        points: ``(K, D)`` via points (K >= 2); the first and last are rest points.
        knots: ``(K,)`` strictly increasing times [s] at which the points are reached.
        t: ``(T,)`` sample times [s]; times outside ``[knots[0], knots[-1]]`` hold the end
            points.
        stops: optional indices of interior via points where the movement comes to rest
            (zero velocity and acceleration, e.g. to grasp an object). Two consecutive
            equal points that are both stops give a dwell (the hand holds still).
        derivative: 0 (position), 1 (velocity) or 2 (acceleration).

    Returns:
        ``(T, D)`` float64. With K = 2 this is exactly
        ``p0 + (p1 - p0) * min_jerk_profile((t - t0) / (t1 - t0))``.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim == 1:
        points = points[:, None]
    knots = np.asarray(knots, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    K = points.shape[0]
    if K < 2 or knots.shape != (K,):
        raise ValueError(f"min_jerk: need K >= 2 points and K knots, got {points.shape}, "
                         f"{knots.shape}")
    if np.any(np.diff(knots) <= 0):
        raise ValueError("min_jerk: knots must be strictly increasing")
    cuts = sorted({int(s) % K for s in (stops or [])} - {0, K - 1})
    bounds = [0, *cuts, K - 1]
    out = np.empty((t.shape[0], points.shape[1]))
    for a, b in itertools.pairwise(bounds):
        kn, pts = knots[a:b + 1], points[a:b + 1]
        last = b == K - 1
        first = a == 0
        sel = (t >= kn[0]) & ((t <= kn[-1]) if last else (t < kn[-1]))
        if first:
            sel |= t < kn[0]
        if last:
            sel |= t > kn[-1]
        if not sel.any():
            continue
        ts = np.clip(t[sel], kn[0], kn[-1])
        if np.allclose(pts, pts[0]):  # a dwell
            out[sel] = pts[0] if derivative == 0 else 0.0
            continue
        coef = _quintic_spline_coeffs(kn, pts)
        seg = np.clip(np.searchsorted(kn, ts, side="right") - 1, 0, len(kn) - 2)
        h = ts - kn[seg]
        powers = _poly_rows(h, derivative)  # (n, 6)
        out[sel] = np.einsum("nj,njd->nd", powers, coef[seg])
        if derivative > 0:
            out[sel & ((t < kn[0]) | (t > kn[-1]))] = 0.0
    return out


def sample_times(duration: float, rate: float = 50.0) -> np.ndarray:
    """Sample times ``0, 1/rate, ...`` up to and including ``duration`` (rounded) [s]."""
    n = round(duration * rate) + 1
    return np.arange(n, dtype=np.float64) / rate


def perturb(rng: np.random.Generator, points, sigma=0.015, clip: float = 3.0) -> np.ndarray:
    """Via points plus isotropic Gaussian perturbations ``N(0, sigma^2)``, clipped at
    ``clip * sigma`` per coordinate (default sigma 1.5 cm: typically 1-3 cm per point).

    Args:
        points: ``(K, D)``.
        sigma: a float, or ``(K,)`` per point (0 keeps a point fixed).
    """
    points = np.asarray(points, dtype=np.float64)
    sig = np.asarray(sigma, dtype=np.float64)
    if sig.ndim == 1:
        sig = sig[:, None]
    noise = np.clip(rng.standard_normal(points.shape), -clip, clip)
    return points + sig * noise


def sample_duration(rng: np.random.Generator, nominal: float, spread: float = 0.15) -> float:
    """A movement duration uniform in ``nominal * [1 - spread, 1 + spread]`` [s]."""
    return float(nominal * (1.0 + rng.uniform(-spread, spread)))


def jitter_knots(rng: np.random.Generator, fractions, duration: float,
                 spread: float = 0.1) -> np.ndarray:
    """Knot times [s] from nominal phase fractions ``(K,)`` (0 first, 1 last).

    Each segment's share of the duration is scaled by ``1 + U(-spread, spread)`` and the
    result renormalized, so the start and end stay at 0 and ``duration``.
    """
    f = np.asarray(fractions, dtype=np.float64)
    seg = np.diff(f) * (1.0 + rng.uniform(-spread, spread, size=f.shape[0] - 1))
    return duration * np.concatenate([[0.0], np.cumsum(seg) / seg.sum()])


def mocap_noise(rng: np.random.Generator, y, sigma: float = 0.002) -> np.ndarray:
    """``y`` plus white Gaussian motion-capture noise of std ``sigma`` (default 2 mm)."""
    y = np.asarray(y, dtype=np.float64)
    return y + sigma * rng.standard_normal(y.shape)


def dropout_mask(rng: np.random.Generator, n: int, p: float) -> np.ndarray:
    """Boolean ``(n,)`` mask of the samples that are kept, for marker dropouts.

    Each sample is lost independently with probability ``p``, except the first and the
    last one, which are always kept (the phase ``z = (t - t0) / (t_end - t0)`` of a demo
    stays defined by its true start and end; at least two samples remain).
    """
    if not 0.0 <= p < 1.0:
        raise ValueError(f"dropout probability must be in [0, 1), got {p}")
    keep = np.ones(n, dtype=bool)
    if p > 0.0 and n > 2:
        keep[1:-1] = rng.random(n - 2) >= p
    return keep
