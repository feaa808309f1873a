"""Time alignment of demonstrations (Appendix of the paper, eqs. 25–27) and classic DTW.

Every demo is aligned to a *reference* demo: for each of the ``K = T_ref`` reference steps
we find a (fractional) sample index into the demo, the *warp* ``w(k)``, and the aligned
demo is the original linearly interpolated at those indices, ``(T_ref, D)``.

``method="smooth"`` (the paper's method) fits a smooth, strictly increasing warp by
gradient descent on the cumulative absolute difference to the reference (eq. 25).
``method="dtw"`` is classic dynamic time warping (Sakoe and Chiba 1978), which repeats
and skips samples (Fig. 21a of the paper).

Alignment works on *sample indices* (like the paper, which resamples both trajectories to
K steps): demos are assumed uniformly sampled. Resample non-uniform demos first.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np
import torch

from ..data.demonstrations import Demonstrations, resolve_dofs

__all__ = ["align", "dtw_path", "dtw_warps", "smooth_warps", "warp_trajectory"]

_SMOOTH_KW = {"n_basis", "n_iter", "lr", "dofs", "normalize", "loss", "init_shift"}
_DTW_KW = {"window", "step_pattern", "dofs", "normalize"}
_SLACK_SCALE = 0.05  # start/end slack = 0.05 |q|: an Adam step of lr moves the shift by 0.05 lr


# ---------------------------------------------------------------------------- helpers
def _as_tensor(y, what: str) -> torch.Tensor:
    """A float64 CPU *copy* ``(T, D)`` of an array/tensor (the caller's data is never touched)."""
    if isinstance(y, torch.Tensor):
        t = y.detach().to(dtype=torch.float64, device="cpu").clone()
    else:
        t = torch.tensor(np.array(y, dtype=np.float64, copy=True))
    if t.ndim == 1:
        t = t[:, None]
    if t.ndim != 2:
        raise ValueError(f"{what}: expected shape (T, D), got {tuple(t.shape)}")
    if t.shape[0] < 2:
        raise ValueError(f"{what}: has {t.shape[0]} sample(s); at least 2 needed")
    if not torch.isfinite(t).all():
        raise ValueError(f"{what}: contains non-finite values")
    return t


def _prepare(trajectories, reference) -> tuple[list[torch.Tensor], int, list[str] | None]:
    if isinstance(trajectories, Demonstrations):
        trajs = [y.clone() for y in trajectories.trajectories]
        names = trajectories.dof_names
        where = trajectories._where
    else:
        if isinstance(trajectories, (np.ndarray, torch.Tensor)) and trajectories.ndim == 3:
            trajectories = list(trajectories)
        trajs = [_as_tensor(y, f"demo {i}") for i, y in enumerate(trajectories)]
        names = None

        def where(i):
            return f"demo {i}"
    M = len(trajs)
    if M == 0:
        raise ValueError("align: no demonstrations given")
    if isinstance(reference, bool) or not isinstance(reference, (int, np.integer)):
        raise TypeError("align: reference must be a demo index (int), got "
                        f"{type(reference).__name__}")
    if not -M <= int(reference) < M:
        raise ValueError(f"align: reference index {int(reference)} out of range for {M} demos")
    ref = int(reference) % M
    D = trajs[ref].shape[1]
    for i, y in enumerate(trajs):
        if y.shape[1] != D:
            raise ValueError(
                f"align: {where(i)} has {y.shape[1]} DoFs but the reference ({where(ref)}) has "
                f"{D}: all demonstrations must have the same DoFs")
    return trajs, ref, names


def _cost_dofs(dofs, D: int, names) -> list[int]:
    if dofs is None:
        return list(range(D))
    return resolve_dofs(dofs, names if names is not None else [f"dof{d}" for d in range(D)],
                        "align: dofs")


def _dof_scale(ref: torch.Tensor, normalize: bool) -> torch.Tensor:
    """``(D,)`` per-DoF weights 1/std of the reference, so DoFs in different units count alike."""
    if not normalize:
        return torch.ones(ref.shape[1], dtype=torch.float64)
    std = ref.std(dim=0)
    return torch.where(std > 1e-12, 1.0 / std.clamp_min(1e-12), torch.ones_like(std))


def warp_trajectory(trajectory, warp) -> torch.Tensor:
    """Evaluate a trajectory at fractional sample indices by linear interpolation.

    Args:
        trajectory: ``(T, D)`` array or tensor.
        warp: ``(K,)`` fractional indices in ``[0, T-1]`` (clamped).

    Returns:
        ``(K, D)`` float64 tensor, ``trajectory[warp]`` interpolated linearly.
    """
    y = _as_tensor(trajectory, "warp_trajectory")
    w = torch.as_tensor(warp, dtype=torch.float64).reshape(-1).clamp(0, y.shape[0] - 1)
    i0 = w.floor().long().clamp(0, y.shape[0] - 2)
    frac = (w - i0)[:, None]
    return y[i0] + frac * (y[i0 + 1] - y[i0])


# ---------------------------------------------------------------------------- smooth
@contextlib.contextmanager
def _few_threads(numel: int):
    """Run small-tensor loops on one intra-op thread (restored afterwards): for tensors of a
    few thousand entries, thread hand-offs cost far more than the work, badly so when the
    CPU is shared."""
    n = torch.get_num_threads()
    if numel >= 1 << 20 or n == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def _gaussian_basis(K: int, n_basis: int) -> torch.Tensor:
    """``(K, N)`` normalized Gaussian basis psi_k over the reference phase (eq. 27)."""
    s = torch.linspace(0.0, 1.0, K, dtype=torch.float64)
    c = torch.linspace(0.0, 1.0, n_basis, dtype=torch.float64)
    h = 1.0 / max(n_basis - 1, 1)
    psi = torch.exp(-0.5 * ((s[:, None] - c[None, :]) / h) ** 2)
    return psi / psi.sum(dim=1, keepdim=True)


def _phase_warp(V: torch.Tensor, q: torch.Tensor, psi: torch.Tensor) -> torch.Tensor:
    """Strictly increasing normalized warps ``u (B, K)`` in (0, 1) from ``V (B, N)``, ``q (B, 2)``.

    The paper's warping function g(k) = psi_k^T v_{1:N} (eq. 27) with the time shift v_0
    (eq. 26) is parameterised here as the log of the local *rate* of the unwarped time,
    ``rate_k = exp(psi_k^T v)`` > 0, integrated (trapezoid rule) and normalized to the
    demo's duration, with two non-negative slacks ``0.05 |q|``: the time shift v_0 at the
    start and the unused time at the end (|.| rather than exp, so a shift can grow from ~0
    and shrink back to 0 at the pace of Adam's steps). By construction u is continuous,
    smooth and strictly increasing, and stays inside the demo (the clamp of g to
    [0, T_i - 1]). V = 0 and small slacks give the identity warp t_w = t_r, the paper's
    initialization.
    """
    K = psi.shape[0]
    rate = torch.exp(V @ psi.T)                                          # (B, K), eq. (27)
    inc = 0.5 * (rate[:, 1:] + rate[:, :-1]) / (K - 1)                   # (B, K-1)
    cum = torch.cat([torch.zeros_like(rate[:, :1]), inc.cumsum(dim=1)], dim=1)
    slack = _SLACK_SCALE * q.abs()                                       # (B, 2)
    total = slack[:, :1] + cum[:, -1:] + slack[:, 1:]
    return (slack[:, :1] + cum) / total                                  # eq. (26): v_0 + ...


def _interp_batch(Y: torch.Tensor, lengths: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Differentiable linear interpolation of padded demos ``Y (B, Tmax, D)`` at ``idx (B, K)``."""
    idx = torch.minimum(idx.clamp_min(0.0), (lengths - 1).to(idx.dtype)[:, None])
    i0 = torch.minimum(idx.detach().floor().long(), (lengths - 2)[:, None]).clamp_min(0)
    frac = (idx - i0.to(idx.dtype))[..., None]
    D = Y.shape[2]
    y0 = torch.gather(Y, 1, i0[..., None].expand(-1, -1, D))
    y1 = torch.gather(Y, 1, (i0 + 1)[..., None].expand(-1, -1, D))
    return y0 + frac * (y1 - y0)


def _adam_step(params, grads, moments, t: int, lr: float, b1: float = 0.9, b2: float = 0.999,
               eps: float = 1e-8) -> None:
    """One in-place Adam update (Kingma and Ba 2015); elementwise, so batched demos stay
    independent. (A few lines here avoid the one-off import cost of ``torch.optim``.)"""
    with torch.no_grad():
        for p, g, (m, v) in zip(params, grads, moments):
            m.mul_(b1).add_(g, alpha=1 - b1)
            v.mul_(b2).addcmul_(g, g, value=1 - b2)
            denom = (v / (1 - b2 ** t)).sqrt_().add_(eps)
            p.addcdiv_(m, denom, value=-lr / (1 - b1 ** t))


def smooth_warps(trajectories, reference=0, n_basis: int = 12, n_iter: int = 500,
                 lr: float = 0.1, dofs=None, normalize: bool = True, loss: str = "l1",
                 init_shift: float = 1e-3) -> list[torch.Tensor]:
    """Fit the paper's smooth warps of all demos to the reference in one batched optimization.

    Minimizes J = sum_k |y_r(k) - y_w(t_w(k))| (eq. 25) over the warp parameters of every
    demo at once with Adam (cosine-decayed learning rate); ragged demos are padded, and
    since the batch loss is the sum of the per-demo losses each demo's optimization is
    independent of the others. The lowest-cost iterate of each demo is kept.

    Args:
        trajectories: M arrays ``(T_i, D)`` or a :class:`Demonstrations`.
        reference: index of the reference demo (negative indices allowed).
        n_basis: N, the number of Gaussian basis functions of the warp (eq. 27).
        n_iter: gradient steps.
        lr: Adam learning rate.
        dofs: DoFs (indices or names) used in the cost; all DoFs are warped. Default: all.
        normalize: scale each DoF by 1/std of the reference in the cost.
        loss: ``"l1"`` (eq. 25, the paper) or ``"l2"`` (squared differences).
        init_shift: initial time shift v_0 (and end slack), as a fraction of the duration.
            The optimization starts from the identity warp t_w = t_r, as in the paper;
            very strong warps (local speed ratios beyond ~2x) may need more ``n_iter``.

    Returns:
        M float64 tensors ``(T_ref,)``: strictly increasing fractional indices into each demo,
        in ``[0, T_i - 1]``; the reference's own warp is ``arange(T_ref)``.
    """
    trajs, ref, names = _prepare(trajectories, reference)
    return _fit_smooth(trajs, ref, names, n_basis=n_basis, n_iter=n_iter, lr=lr, dofs=dofs,
                       normalize=normalize, loss=loss, init_shift=init_shift)


def _fit_smooth(trajs, ref, names, n_basis=12, n_iter=500, lr=0.1, dofs=None, normalize=True,
                loss="l1", init_shift=1e-3) -> list[torch.Tensor]:
    if loss not in ("l1", "l2"):
        raise ValueError(f"align: unknown loss {loss!r}; use 'l1' or 'l2'")
    if n_basis < 1 or n_iter < 0:
        raise ValueError("align: n_basis must be >= 1 and n_iter >= 0")
    yr = trajs[ref]
    K, D = yr.shape
    cols = _cost_dofs(dofs, D, names)
    scale = _dof_scale(yr, normalize)[cols]
    warps: list[torch.Tensor | None] = [None] * len(trajs)
    warps[ref] = torch.arange(K, dtype=torch.float64)
    others = [i for i in range(len(trajs)) if i != ref]
    if not others:
        return warps  # type: ignore[return-value]

    lengths = torch.tensor([trajs[i].shape[0] for i in others])
    Tmax = int(lengths.max())
    B = len(others)
    target0 = yr[:, cols] * scale                                         # (K, P)
    demos0 = [trajs[i][:, cols] * scale for i in others]
    psi = _gaussian_basis(K, n_basis)
    # the paper's initialization: v_0 = 0 and t_w = t_r (the identity warp)
    V = torch.zeros((B, n_basis), dtype=torch.float64)
    q = torch.full((B, 2), init_shift / _SLACK_SCALE, dtype=torch.float64)
    V.requires_grad_(True)
    q.requires_grad_(True)
    params = [V, q]
    moments = [(torch.zeros_like(x), torch.zeros_like(x)) for x in params]
    span = (lengths - 1).to(torch.float64)[:, None]
    # pad ragged demos by repeating their last sample (never read: indices stay < T_i)
    Y = torch.stack([torch.cat([y, y[-1:].expand(Tmax - y.shape[0], y.shape[1])])
                     for y in demos0])                                   # (B, Tmax, P)
    target = target0[None]                                               # (1, K, P)
    best_cost = torch.full((B,), float("inf"), dtype=torch.float64)
    best_u = torch.zeros((B, K), dtype=torch.float64)
    with _few_threads(B * K * len(cols)):
        for it in range(n_iter + 1):
            u = _phase_warp(V, q, psi)
            diff = _interp_batch(Y, lengths, u * span) - target
            c = (diff.abs() if loss == "l1" else diff ** 2).mean(dim=(1, 2))  # (B,) eq. (25)
            with torch.no_grad():
                better = c < best_cost
                best_cost = torch.where(better, c, best_cost)
                best_u[better] = u[better]
            if it == n_iter:
                break
            # per-demo parameters: the gradient of the sum is each demo's own gradient
            grads = torch.autograd.grad(c.sum(), params)
            step_lr = lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * it / n_iter)))  # cosine
            _adam_step(params, grads, moments, it + 1, step_lr)
    idx = (best_u * span).clamp(min=torch.zeros(()), max=span)
    for b, i in enumerate(others):
        warps[i] = idx[b].detach().clone()
    return warps  # type: ignore[return-value]


# ---------------------------------------------------------------------------- DTW
# A step pattern is a list of moves; a move is (predecessor offset (di, dj), [(cell offset,
# weight), ...]): the local costs added along the move. i indexes the reference, j the demo.
_STEP_PATTERNS = {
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


def dtw_path(reference, demo, window=None, step_pattern: str = "symmetric1", scale=None):
    """Classic dynamic time warping between a reference and a demo (O(T_r T_w) DP).

    The accumulated cost is computed by anti-diagonal wavefronts (vectorized numpy).

    Args:
        reference: ``(T_r, D)`` array or tensor.
        demo: ``(T_w, D)`` array or tensor.
        window: Sakoe–Chiba band half-width in demo samples around the (length-scaled)
            diagonal, ``|j - i (T_w-1)/(T_r-1)| <= window``; None = no band.
        step_pattern: ``"symmetric1"`` (classic, no slope constraint), ``"symmetric2"``,
            ``"symmetricP1"`` (slope constraint P=1) or ``"asymmetric"``.
        scale: optional ``(D,)`` per-DoF weights of the Euclidean local cost.

    Returns:
        ``(path, cost)``: path ``(L, 2)`` long tensor of matched (reference, demo) indices from
        (0, 0) to (T_r-1, T_w-1), monotone in both columns; cost, the accumulated cost.
    """
    r = _as_tensor(reference, "dtw reference").numpy()
    y = _as_tensor(demo, "dtw demo").numpy()
    if r.shape[1] != y.shape[1]:
        raise ValueError(f"dtw_path: reference has {r.shape[1]} DoFs, demo has {y.shape[1]}")
    if step_pattern not in _STEP_PATTERNS:
        raise ValueError(f"dtw: unknown step_pattern {step_pattern!r}; "
                         f"choose from {sorted(_STEP_PATTERNS)}")
    if scale is not None:
        s = np.asarray(scale, dtype=np.float64)
        r, y = r * s, y * s
    Tr, Tw = r.shape[0], y.shape[0]
    c = np.sqrt(((r[:, None, :] - y[None, :, :]) ** 2).sum(-1))          # (T_r, T_w)
    if window is not None:
        if window < 0:
            raise ValueError(f"dtw: window must be >= 0, got {window}")
        diag = np.arange(Tr)[:, None] * (Tw - 1) / max(Tr - 1, 1)
        c = np.where(np.abs(np.arange(Tw)[None, :] - diag) <= window + 1e-9, c, np.inf)
    moves = _STEP_PATTERNS[step_pattern]
    P = 2  # padding for predecessors up to 2 steps back
    cp = np.full((Tr + P, Tw + P), np.inf)
    cp[P:, P:] = c
    acc = np.full((Tr + P, Tw + P), np.inf)
    arg = np.full((Tr, Tw), -1, dtype=np.int8)
    acc[P, P] = c[0, 0]
    for s in range(1, Tr + Tw - 1):
        i = np.arange(max(0, s - Tw + 1), min(s, Tr - 1) + 1)
        j = s - i
        cand = np.empty((len(moves), len(i)))
        for m, ((di, dj), costs) in enumerate(moves):
            v = acc[P + i + di, P + j + dj].copy()
            for (ci, cj), w in costs:
                v = v + w * cp[P + i + ci, P + j + cj]
            cand[m] = v
        best = cand.argmin(axis=0)
        acc[P + i, P + j] = cand[best, np.arange(len(i))]
        arg[i, j] = best
    total = acc[P + Tr - 1, P + Tw - 1]
    if not np.isfinite(total):
        raise ValueError(f"dtw: no warping path satisfies window={window} and "
                         f"step_pattern={step_pattern!r} for lengths {Tr} and {Tw}")
    path = [(Tr - 1, Tw - 1)]
    i, j = Tr - 1, Tw - 1
    while (i, j) != (0, 0):
        (di, dj), costs = moves[int(arg[i, j])]
        for (ci, cj), _ in reversed(costs):
            if (ci, cj) != (0, 0):
                path.append((i + ci, j + cj))
        i, j = i + di, j + dj
        path.append((i, j))
    return torch.tensor(path[::-1], dtype=torch.long), float(total)


def _path_to_warp(path: torch.Tensor, Tr: int) -> torch.Tensor:
    """For each reference step, the (rounded mean) demo index matched to it: ``(T_r,)``."""
    p = path.numpy()
    sums = np.bincount(p[:, 0], weights=p[:, 1], minlength=Tr)
    counts = np.bincount(p[:, 0], minlength=Tr)
    return torch.tensor(np.floor(sums / counts + 0.5), dtype=torch.float64)


def dtw_warps(trajectories, reference=0, window=None, step_pattern: str = "symmetric1",
              dofs=None, normalize: bool = True) -> list[torch.Tensor]:
    """DTW warps of every demo to the reference.

    Args:
        trajectories: M arrays ``(T_i, D)`` or a :class:`Demonstrations`.
        reference: index of the reference demo.
        window, step_pattern: see :func:`dtw_path`.
        dofs: DoFs used in the local cost (default: all); normalize: weight DoFs by 1/std.

    Returns:
        M float64 tensors ``(T_ref,)`` of integer-valued, non-decreasing demo indices (DTW
        repeats indices where one demo sample matches several reference steps).
    """
    trajs, ref, names = _prepare(trajectories, reference)
    return _fit_dtw(trajs, ref, names, window=window, step_pattern=step_pattern, dofs=dofs,
                    normalize=normalize)


def _fit_dtw(trajs, ref, names, window=None, step_pattern="symmetric1", dofs=None,
             normalize=True) -> list[torch.Tensor]:
    yr = trajs[ref]
    cols = _cost_dofs(dofs, yr.shape[1], names)
    scale = _dof_scale(yr, normalize)[cols]
    warps = []
    for i, y in enumerate(trajs):
        if i == ref:
            warps.append(torch.arange(yr.shape[0], dtype=torch.float64))
            continue
        path, _ = dtw_path(yr[:, cols], y[:, cols], window=window, step_pattern=step_pattern,
                           scale=scale)
        warps.append(_path_to_warp(path, yr.shape[0]))
    return warps


# ---------------------------------------------------------------------------- entry point
def align(trajectories, reference=0, method: str = "smooth", **kw):
    """Time-align demonstrations to a reference demo (Appendix of the paper).

    Args:
        trajectories: M arrays/tensors ``(T_i, D)`` (ragged) or a :class:`Demonstrations`.
        reference: index of the reference demo (its phase is the common clock).
        method: ``"smooth"`` — the paper's smooth monotone warp fitted by gradient descent
            (eqs. 25–27), keywords of :func:`smooth_warps` (``n_basis=12, n_iter=500,
            lr=0.1, dofs=None, normalize=True, loss="l1", init_shift=1e-3``); or ``"dtw"`` —
            dynamic time warping, keywords of :func:`dtw_warps` (``window=None,
            step_pattern="symmetric1", dofs=None, normalize=True``).

    Returns:
        ``(aligned, warps)``. ``warps``: M float64 tensors ``(T_ref,)``, for each reference step
        the fractional sample index into the original demo (strictly increasing for
        "smooth", non-decreasing with repeats for "dtw"). ``aligned``: the M demos
        interpolated at their warps, each ``(T_ref, D)``; for a :class:`Demonstrations` input,
        a new :class:`Demonstrations` whose demos all share the reference's time grid
        (``times[reference]``, same length and duration), with the same dof_names,
        observed, labels and sources. The caller's data is never modified.
    """
    if method == "smooth":
        allowed, fn = _SMOOTH_KW, _fit_smooth
    elif method == "dtw":
        allowed, fn = _DTW_KW, _fit_dtw
    else:
        raise ValueError(f"align: unknown method {method!r}; use 'smooth' or 'dtw'")
    unknown = sorted(set(kw) - allowed)
    if unknown:
        raise TypeError(f"align: unexpected keyword(s) {unknown} for method={method!r}; "
                        f"allowed: {sorted(allowed)}")
    trajs, ref, names = _prepare(trajectories, reference)
    warps = fn(trajs, ref, names, **kw)
    aligned = [warp_trajectory(y, w) for y, w in zip(trajs, warps)]
    if isinstance(trajectories, Demonstrations):
        t_ref = trajectories.times[ref]
        aligned = Demonstrations(
            aligned, [t_ref.clone() for _ in aligned], dof_names=trajectories.dof_names,
            observed=trajectories.observed, labels=trajectories.labels,
            sources=trajectories.sources)
    return aligned, warps
