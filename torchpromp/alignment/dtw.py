"""Classic dynamic time warping (Sakoe and Chiba 1978) with step patterns, batched over demos.

DTW repeats and skips samples (Fig. 21a of the paper); the accumulated cost of all demos is
computed together by anti-diagonal wavefronts (vectorized numpy over the batch and the
diagonal).
"""

from __future__ import annotations

import numpy as np
import torch

from ..data.validation import check_number
from ..progress import progress_bar
from .warp import as_trajectory, check_magnitude, cost_dofs, dof_scale, prepare_trajectories

__all__ = ["DTW_KEYWORDS", "STEP_PATTERNS", "dtw_batch", "dtw_path", "dtw_warps", "fit_dtw",
           "path_to_warp"]

DTW_KEYWORDS = frozenset({"window", "step_pattern", "dofs", "normalize", "progress"})

# A step pattern is a list of moves; a move is (predecessor offset (di, dj), [(cell offset,
# weight), ...]): the local costs added along the move. i indexes the reference, j the demo.
# The names and weights are those of Giorgino's dtw package (Sakoe and Chiba's notation).
STEP_PATTERNS = {
    "symmetric1": [((-1, -1), [((0, 0), 1.0)]),
                   ((-1, 0), [((0, 0), 1.0)]),
                   ((0, -1), [((0, 0), 1.0)])],
    "symmetric2": [((-1, -1), [((0, 0), 2.0)]),
                   ((-1, 0), [((0, 0), 1.0)]),
                   ((0, -1), [((0, 0), 1.0)])],
    # Sakoe and Chiba's slope constraint P = 1: at most one horizontal/vertical step in a row
    "symmetricP1": [((-1, -2), [((0, -1), 2.0), ((0, 0), 1.0)]),
                    ((-1, -1), [((0, 0), 2.0)]),
                    ((-2, -1), [((-1, 0), 2.0), ((0, 0), 1.0)])],
    # exactly one demo sample per reference step; the demo may repeat or skip one sample
    "asymmetric": [((-1, 0), [((0, 0), 1.0)]),
                   ((-1, -1), [((0, 0), 1.0)]),
                   ((-1, -2), [((0, 0), 1.0)])],
}
_PAD = 2  # padding of the DP tables: predecessors up to 2 steps back


def _check_pattern(step_pattern: str):
    if step_pattern not in STEP_PATTERNS:
        raise ValueError(f"dtw: unknown step_pattern {step_pattern!r}; "
                         f"choose from {sorted(STEP_PATTERNS)}")
    return STEP_PATTERNS[step_pattern]


def dtw_batch(reference, demos, window=None, step_pattern: str = "symmetric1", scale=None,
              progress: bool = False) -> list[tuple[torch.Tensor, float]]:
    """:func:`dtw_path` of one reference against several (ragged) demos in one DP sweep.

    ``progress``: show a ``tqdm`` bar over the anti-diagonals of the sweep (see
    :mod:`torchpromp.progress`; off by default here, on in :func:`dtw_warps`).

    Returns:
        One ``(path, cost)`` per demo, as :func:`dtw_path` returns them.
    """
    moves = _check_pattern(step_pattern)
    if window is not None:
        window = check_number("dtw: window", window, 0.0)
    r = as_trajectory(reference, "dtw reference").numpy()
    ys = [as_trajectory(y, f"dtw demo {b}").numpy() for b, y in enumerate(demos)]
    if not ys:
        return []
    for b, y in enumerate(ys):
        if y.shape[1] != r.shape[1]:
            raise ValueError(f"dtw_path: reference has {r.shape[1]} DoFs, demo "
                             f"{'' if len(ys) == 1 else f'{b} '}has {y.shape[1]}")
    if scale is not None:
        s = np.asarray(scale, dtype=np.float64)
        s = np.full(r.shape[1], float(s)) if s.ndim == 0 else s
        if s.shape != (r.shape[1],) or not np.isfinite(s).all() or (s < 0).any():
            raise ValueError(f"dtw: scale must hold {r.shape[1]} finite non-negative per-DoF "
                             f"weights, got {np.asarray(scale).tolist()}")
        r, ys = r * s, [y * s for y in ys]
    check_magnitude(torch.from_numpy(r), "dtw reference")
    for b, y in enumerate(ys):
        check_magnitude(torch.from_numpy(y), f"dtw demo {b}")
    B, Tr = len(ys), r.shape[0]
    Tws = np.array([y.shape[0] for y in ys])
    Tmax = int(Tws.max())
    P = _PAD
    cp = np.full((B, Tr + P, Tmax + P), np.inf)                  # padded local costs
    for b, y in enumerate(ys):
        c = np.sqrt(((r[:, None, :] - y[None, :, :]) ** 2).sum(-1))  # (T_r, T_w) Euclidean
        if window is not None:
            Tw = y.shape[0]
            diag = np.arange(Tr)[:, None] * (Tw - 1) / max(Tr - 1, 1)
            c = np.where(np.abs(np.arange(Tw)[None, :] - diag) <= window + 1e-9, c, np.inf)
        cp[b, P:, P:P + y.shape[0]] = c
    acc = np.full((B, Tr + P, Tmax + P), np.inf)
    arg = np.full((B, Tr, Tmax), -1, dtype=np.int8)
    acc[:, P, P] = cp[:, P, P]
    bar = progress_bar(Tr + Tmax - 2, "align (dtw)", enabled=bool(progress), unit="diag")
    for s in range(1, Tr + Tmax - 1):
        i = np.arange(max(0, s - Tmax + 1), min(s, Tr - 1) + 1)
        j = s - i
        cand = np.empty((len(moves), B, len(i)))
        for m, ((di, dj), costs) in enumerate(moves):
            v = acc[:, P + i + di, P + j + dj].copy()
            for (ci, cj), w in costs:
                v += w * cp[:, P + i + ci, P + j + cj]
            cand[m] = v
        best = cand.argmin(axis=0)                                # (B, len(i))
        acc[:, P + i, P + j] = np.take_along_axis(cand, best[None], 0)[0]
        arg[:, i, j] = best
        bar.update()
    bar.close()
    out = []
    for b, Tw in enumerate(Tws.tolist()):
        total = acc[b, P + Tr - 1, P + Tw - 1]
        if not np.isfinite(total):
            raise ValueError(f"dtw: no warping path satisfies window={window} and "
                             f"step_pattern={step_pattern!r} for lengths {Tr} and {Tw}")
        path = [(Tr - 1, Tw - 1)]
        i, j = Tr - 1, Tw - 1
        while (i, j) != (0, 0):
            (di, dj), costs = moves[int(arg[b, i, j])]
            for (ci, cj), _ in reversed(costs):
                if (ci, cj) != (0, 0):
                    path.append((i + ci, j + cj))
            i, j = i + di, j + dj
            path.append((i, j))
        out.append((torch.tensor(path[::-1], dtype=torch.long), float(total)))
    return out


def dtw_path(reference, demo, window=None, step_pattern: str = "symmetric1", scale=None):
    """Classic dynamic time warping between a reference and a demo (O(T_r T_w) DP).

    Args:
        reference: ``(T_r, D)`` array or tensor.
        demo: ``(T_w, D)`` array or tensor.
        window: Sakoe–Chiba band half-width in demo samples around the (length-scaled)
            diagonal, ``|j - i (T_w-1)/(T_r-1)| <= window``; None = no band.
        step_pattern: ``"symmetric1"`` (classic, no slope constraint), ``"symmetric2"``,
            ``"symmetricP1"`` (slope constraint P=1) or ``"asymmetric"``.
        scale: optional ``(D,)`` finite non-negative per-DoF weights of the Euclidean local
            cost (a scalar weighs all DoFs alike).

    Returns:
        ``(path, cost)``: path ``(L, 2)`` long tensor of matched (reference, demo) indices from
        (0, 0) to (T_r-1, T_w-1), monotone in both columns; cost, the accumulated cost.

    Raises:
        ValueError: NaN/inf, fewer than 2 samples, mismatched DoFs, a malformed ``scale``,
            values whose square overflows, or no path within ``window``.
    """
    return dtw_batch(reference, [demo], window=window, step_pattern=step_pattern,
                     scale=scale)[0]


def path_to_warp(path: torch.Tensor, Tr: int) -> torch.Tensor:
    """For each reference step, the (rounded mean) demo index matched to it: ``(T_r,)``."""
    p = path.numpy()
    sums = np.bincount(p[:, 0], weights=p[:, 1], minlength=Tr)
    counts = np.bincount(p[:, 0], minlength=Tr)
    return torch.tensor(np.floor(sums / counts + 0.5), dtype=torch.float64)


def dtw_warps(trajectories, reference=0, window=None, step_pattern: str = "symmetric1",
              dofs=None, normalize: bool = True, progress: bool = True) -> list[torch.Tensor]:
    """DTW warps of every demo to the reference.

    Args:
        trajectories: M arrays ``(T_i, D)`` or a :class:`Demonstrations`.
        reference: index of the reference demo, a scalar int (negative indices allowed);
            its length is ``T_ref``.
        window: Sakoe–Chiba band half-width in demo samples, or None (no band); see
            :func:`dtw_path`.
        step_pattern: the DTW step pattern (``"symmetric1"``, the default, ...); see
            :func:`dtw_path`.
        dofs: DoFs (indices or names) used in the local cost; default all.
        normalize: weight each DoF by 1/std of the reference in the cost.
        progress: show a ``tqdm`` bar over the DP sweep (rank 0 only; at once on a
            terminal, else after a few seconds; see :mod:`torchpromp.progress`).

    Returns:
        M float64 tensors ``(T_ref,)`` of integer-valued, non-decreasing demo indices (DTW
        repeats indices where one demo sample matches several reference steps).
    """
    trajs, ref, names = prepare_trajectories(trajectories, reference)
    return fit_dtw(trajs, ref, names, window=window, step_pattern=step_pattern, dofs=dofs,
                   normalize=normalize, progress=progress)


def fit_dtw(trajs, ref, names, window=None, step_pattern="symmetric1", dofs=None,
            normalize=True, progress=True) -> list[torch.Tensor]:
    """:func:`dtw_warps` on already checked inputs (see :func:`prepare_trajectories`)."""
    _check_pattern(step_pattern)
    yr = trajs[ref]
    Tr = yr.shape[0]
    cols = cost_dofs(dofs, yr.shape[1], names)
    scale = dof_scale(yr, normalize)[cols]
    others = [i for i in range(len(trajs)) if i != ref]
    results = dtw_batch(yr[:, cols], [trajs[i][:, cols] for i in others], window=window,
                        step_pattern=step_pattern, scale=scale, progress=progress)
    warps = [torch.arange(Tr, dtype=torch.float64) for _ in trajs]
    for i, (path, _) in zip(others, results):
        warps[i] = path_to_warp(path, Tr)
    return warps
