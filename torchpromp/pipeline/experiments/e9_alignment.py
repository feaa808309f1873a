"""E9 -- Appendix, Fig. 21: the paper's smooth time alignment vs dynamic time warping."""

from __future__ import annotations

import time

import numpy as np
import torch

from torchpromp import sim
from torchpromp.alignment import align
from torchpromp.pipeline.experiments.common import floats, output_dir
from torchpromp.pipeline.plotting import pyplot, save_figure
from torchpromp.sim.realistic import time_warp

__all__ = ["e9_alignment"]

METHODS = ("smooth", "dtw")


def _warped_demos(seed: int, n_demos: int, strength: float):
    """A letter "a" (reference) and ``n_demos`` copies replayed through random smooth time
    warps; returns the trajectories and, per copy, the true warp (fractional sample index
    of the copy that shows the reference's step k)."""
    ref = sim.letter_a(seed=seed, n_demos=1, noise=0.0).trajectories[0]
    T = ref.shape[0]
    u = np.linspace(0.0, 1.0, T)
    rng = np.random.default_rng(seed)
    trajs, truth = [ref], [torch.arange(T, dtype=torch.float64)]
    for _ in range(n_demos):
        wu = time_warp(rng, strength=strength)(u)            # copy sample j shows ref at wu[j]
        trajs.append(torch.tensor(np.stack([np.interp(wu, u, ref[:, d].numpy())
                                            for d in range(ref.shape[1])], 1)))
        truth.append(torch.tensor(np.interp(u, wu, u) * (T - 1)))
    return trajs, truth


def e9_alignment(out_dir="reports", quick: bool = False, seed: int = 0, n_demos: int = 8,
                 strength: float = 0.4, n_iter: int = 500) -> dict:
    """Appendix, Fig. 21: the paper's smooth alignment (eq. 25-27) vs DTW on warped demos.

    A noise-free letter "a" (``sim.letter_a(seed)``, both DoFs) is the reference; each of
    ``n_demos`` copies replays it through a random smooth monotone time warp
    (``torchpromp.sim.realistic.time_warp``, strength 0.4: local speed changes of about
    2x), so the true alignment is known. Every copy is aligned to the reference with
    ``tp.align(method="smooth")`` (the Appendix) and ``method="dtw"`` (classic DTW, no slope
    constraint, Fig. 21a). Reported per method, over the copies:

    * ``cost``: eq. (25) after alignment, the mean absolute difference to the reference;
    * ``warp_error_samples``: max |estimated - true warp| (samples), mean over copies;
    * ``max_warp_curvature``: max |second difference| of the warp (samples/step^2): 0
      for a smooth map, >= 1 at every stair of DTW (``true_max_warp_curvature``: that of
      the true warps);
    * ``repeated_fraction``: reference steps that reuse the previous step's sample
      (DTW's stalls; the paper's "parts of the warped trajectory were lost");
    * ``max_step_ratio``: largest step of an aligned copy over the reference's largest
      step (> 1: a jump, i.e. skipped samples);
    * ``seconds``: wall time of the alignment.

    Args:
        out_dir: folder of the figures (created).
        quick: fewer copies and iterations (seconds, for tests).
        seed: seed of the letter and of the warps.
        n_demos: warped copies.
        strength: warp strength of ``time_warp``.
        n_iter: gradient steps of the smooth alignment.

    Returns:
        ``methods`` and a dict per method with the fields above (means and per-copy lists).
        Figure: ``e9_alignment.png`` (Fig. 21).
    """
    out = output_dir(out_dir)
    if quick:
        n_demos, n_iter = min(n_demos, 3), min(n_iter, 150)
    trajs, truth = _warped_demos(seed, n_demos, strength)
    ref = trajs[0]
    ref_step = float(ref.diff(dim=0).norm(dim=1).max())
    res, outputs = {}, {}
    for method in METHODS:
        kw = {"n_iter": n_iter} if method == "smooth" else {}
        t0 = time.perf_counter()
        aligned, warps = align(trajs, reference=0, method=method, **kw)
        seconds = time.perf_counter() - t0
        outputs[method] = (aligned, warps)
        a, w, tr = aligned[1:], warps[1:], truth[1:]
        cost = [float((x - ref).abs().mean()) for x in a]
        werr = [float((x - t).abs().max()) for x, t in zip(w, tr)]
        curv = [float(x.diff().diff().abs().max()) for x in w]
        rep = [float((x.diff() == 0).to(torch.float64).mean()) for x in w]
        jump = [float(x.diff(dim=0).norm(dim=1).max()) / ref_step for x in a]
        res[method] = {"cost": float(np.mean(cost)), "cost_per_demo": cost,
                       "warp_error_samples": float(np.mean(werr)),
                       "warp_error_per_demo": werr,
                       "max_warp_curvature": float(np.max(curv)),
                       "repeated_fraction": float(np.mean(rep)),
                       "max_step_ratio": float(np.max(jump)), "seconds": seconds}
    fig = save_figure(_figure(trajs, truth, outputs), out / "e9_alignment.png")
    return {"methods": list(METHODS), **res, "n_demos": n_demos, "strength": strength,
            "n_iter": n_iter, "n_samples": int(ref.shape[0]),
            "true_max_warp_curvature": max(floats([t.diff().diff().abs().max()
                                                   for t in truth[1:]])),
            "paper": "DTW (no slope constraint) loses parts of the warped trajectory; the "
                     "smooth warp is continuous and preserves its shape (Fig. 21)",
            "figures": [fig.name]}


def _figure(trajs, truth, outputs):
    """Fig. 21: (a) DTW, (b) the smooth warp, on the copy DTW aligns worst; (c) the warps."""
    plt = pyplot()
    warps_dtw = outputs["dtw"][1]
    worst = 1 + int(np.argmax([float(w.diff().eq(0).sum()) for w in warps_dtw[1:]]))
    ref, y = trajs[0].numpy(), trajs[worst].numpy()
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.3))
    for ax, method, title in zip(axes[:2], METHODS[::-1], ["(a) DTW", "(b) smooth (Appendix)"]):
        al = outputs[method][0][worst].numpy()
        ax.plot(ref[:, 0], "k-", lw=2, alpha=0.4, label="reference")
        ax.plot(y[:, 0], "C0:", lw=1, label="warped demo")
        ax.plot(al[:, 0], "C3-", lw=1, label="aligned")
        ax.set_title(f"{title}: x", fontsize=9)
        ax.set_xlabel("reference step", fontsize=8)
    axes[0].legend(fontsize=7)
    ax = axes[2]
    ax.plot(truth[worst].numpy(), "k--", lw=1.5, label="true")
    for method, c in zip(METHODS, ["C3", "C0"]):
        ax.plot(outputs[method][1][worst].numpy(), c, lw=1, label=method)
    ax.set_title("(c) warp: demo sample per reference step", fontsize=9)
    ax.set_xlabel("reference step", fontsize=8)
    ax.legend(fontsize=7)
    fig.suptitle("E9 (Fig. 21): time alignment of a warped letter \"a\"", fontsize=9)
    fig.tight_layout()
    return fig
