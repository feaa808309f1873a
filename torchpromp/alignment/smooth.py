"""The paper's smooth time alignment (Appendix, eqs. 25-27).

A smooth, strictly increasing warp of every demo to the reference is fitted by gradient
descent (Adam) on the cumulative absolute difference to the reference (eq. 25); the warp
is a combination of Gaussian basis functions over the reference phase (eq. 27) plus a time
shift (eq. 26).
"""

from __future__ import annotations

import math

import torch

from ..core.basis import RBFBasis
from ..core.threads import threads_for
from ..data.validation import check_integer, check_number
from ..progress import progress_bar
from .warp import cost_dofs, dof_scale, interp_batch, prepare_trajectories

__all__ = ["SLACK_SCALE", "SMOOTH_KEYWORDS", "fit_smooth", "phase_warp", "smooth_warps",
           "warp_basis"]

SMOOTH_KEYWORDS = frozenset({"n_basis", "n_iter", "lr", "dofs", "normalize", "loss",
                             "init_shift", "progress"})
SLACK_SCALE = 0.05  # start/end slack = 0.05 |q|: an Adam step of lr moves the shift by 0.05 lr


def warp_basis(K: int, n_basis: int) -> torch.Tensor:
    """``(K, N)`` normalized Gaussian basis psi_k over the reference phase (eq. 27).

    Centres ``linspace(0, 1, N)``, standard deviation the centre spacing ``1 / (N - 1)``.
    """
    h = 1.0 / max(n_basis - 1, 1)
    basis = RBFBasis(n_basis, width=h * h)
    return basis(torch.linspace(0.0, 1.0, K, dtype=torch.float64))


def phase_warp(V: torch.Tensor, q: torch.Tensor, psi: torch.Tensor) -> torch.Tensor:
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
    slack = SLACK_SCALE * q.abs()                                        # (B, 2)
    total = slack[:, :1] + cum[:, -1:] + slack[:, 1:]
    return (slack[:, :1] + cum) / total                                  # eq. (26): v_0 + ...


def smooth_warps(trajectories, reference=0, n_basis: int = 12, n_iter: int = 500,
                 lr: float = 0.1, dofs=None, normalize: bool = True, loss: str = "l1",
                 init_shift: float = 1e-3, progress: bool = True) -> list[torch.Tensor]:
    """Fit the paper's smooth warps of all demos to the reference in one batched optimization.

    Minimizes J = sum_k |y_r(k) - y_w(t_w(k))| (eq. 25) over the warp parameters of every
    demo at once with Adam (cosine-decayed learning rate); ragged demos are padded, and
    since the batch loss is the sum of the per-demo losses each demo's optimization is
    independent of the others. The lowest-cost iterate of each demo is kept.

    Args:
        trajectories: M arrays ``(T_i, D)`` or a :class:`Demonstrations`.
        reference: index of the reference demo, a scalar int (negative indices allowed);
            its length is ``T_ref``.
        n_basis: N, the number of Gaussian basis functions of the warp (eq. 27).
        n_iter: gradient steps.
        lr: Adam learning rate (the peak of the cosine schedule, which decays to 0.01 lr).
        dofs: DoFs (indices or names) used in the cost; all DoFs are warped. Default: all.
        normalize: scale each DoF by 1/std of the reference in the cost.
        loss: ``"l1"`` (eq. 25, the paper) or ``"l2"`` (squared differences).
        init_shift: initial time shift v_0 (and end slack), as a fraction of the duration.
            The optimization starts from the identity warp t_w = t_r, as in the paper;
            very strong warps (local speed ratios beyond ~2x) may need more ``n_iter``.
        progress: show a ``tqdm`` bar over the gradient steps (rank 0 only; at once on a
            terminal, else after a few seconds; see :mod:`torchpromp.progress`). False, or
            ``torchpromp.progress.set_progress(False)``, turns it off.

    Returns:
        M float64 tensors ``(T_ref,)``: strictly increasing fractional indices into each demo,
        in ``[0, T_i - 1]``; the reference's own warp is ``arange(T_ref)``.
    """
    trajs, ref, names = prepare_trajectories(trajectories, reference)
    return fit_smooth(trajs, ref, names, n_basis=n_basis, n_iter=n_iter, lr=lr, dofs=dofs,
                      normalize=normalize, loss=loss, init_shift=init_shift,
                      progress=progress)


def fit_smooth(trajs, ref, names, n_basis=12, n_iter=500, lr=0.1, dofs=None, normalize=True,
               loss="l1", init_shift=1e-3, progress=True) -> list[torch.Tensor]:
    """:func:`smooth_warps` on already checked inputs (see :func:`prepare_trajectories`)."""
    if loss not in ("l1", "l2"):
        raise ValueError(f"align: unknown loss {loss!r}; use 'l1' or 'l2'")
    n_basis = check_integer("align: n_basis", n_basis, 1)
    n_iter = check_integer("align: n_iter", n_iter, 0)
    lr = check_number("align: lr", lr, 0.0, lower_open=True)
    init_shift = check_number("align: init_shift", init_shift, 0.0)
    yr = trajs[ref]
    K, D = yr.shape
    cols = cost_dofs(dofs, D, names)
    scale = dof_scale(yr, normalize)[cols]
    warps: list[torch.Tensor | None] = [None] * len(trajs)
    warps[ref] = torch.arange(K, dtype=torch.float64)
    others = [i for i in range(len(trajs)) if i != ref]
    if not others:
        return warps  # type: ignore[return-value]

    lengths = torch.tensor([trajs[i].shape[0] for i in others])
    Tmax = int(lengths.max())
    B = len(others)
    target = (yr[:, cols] * scale)[None]                                  # (1, K, P)
    demos = [trajs[i][:, cols] * scale for i in others]
    # pad ragged demos by repeating their last sample (never read: indices stay < T_i)
    Y = torch.stack([torch.cat([y, y[-1:].expand(Tmax - y.shape[0], y.shape[1])])
                     for y in demos])                                     # (B, Tmax, P)
    span = (lengths - 1).to(torch.float64)[:, None]
    psi = warp_basis(K, n_basis)
    # the paper's initialization: v_0 = 0 and t_w = t_r (the identity warp)
    V = torch.zeros((B, n_basis), dtype=torch.float64, requires_grad=True)
    q = torch.full((B, 2), init_shift / SLACK_SCALE, dtype=torch.float64, requires_grad=True)
    # Adam is elementwise: each demo's parameters see only their own gradient
    opt = torch.optim.Adam([V, q], lr=lr)
    best_cost = torch.full((B,), float("inf"), dtype=torch.float64)
    best_u = torch.zeros((B, K), dtype=torch.float64)
    bar = progress_bar(n_iter, "align (smooth)", enabled=bool(progress), unit="step")
    # thousands of tiny Adam steps: one intra-op thread below 2^20 entries per step
    with threads_for(0 if B * K * len(cols) < 1 << 20 else math.inf), bar:
        for it in range(n_iter + 1):
            u = phase_warp(V, q, psi)
            diff = interp_batch(Y, lengths, u * span) - target
            c = (diff.abs() if loss == "l1" else diff ** 2).mean(dim=(1, 2))  # (B,) eq. (25)
            with torch.no_grad():
                better = c < best_cost
                best_cost = torch.where(better, c, best_cost)
                best_u[better] = u[better]
            if it == n_iter:
                break
            opt.zero_grad(set_to_none=False)
            c.sum().backward()          # the gradient of the sum is each demo's own gradient
            opt.param_groups[0]["lr"] = lr * (
                0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * it / n_iter)))  # cosine decay
            opt.step()
            bar.update()
    idx = (best_u * span).clamp(min=torch.zeros(()), max=span)
    for b, i in enumerate(others):
        warps[i] = idx[b].detach().clone()
    return warps  # type: ignore[return-value]
