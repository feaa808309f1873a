"""E4 -- Sect. 4.5, Fig. 15-16: a multi-modal (left / right of a pole) interaction."""

from __future__ import annotations

import numpy as np

from torchpromp import sim
from torchpromp.pipeline.crossval import loocv
from torchpromp.pipeline.experiments.common import N_OBS, fk, kuka_lwr4, mean_std, output_dir
from torchpromp.pipeline.plotting import plot_error_bars, pyplot, save_figure

__all__ = ["e4_pole"]


def e4_pole(out_dir="reports", quick: bool = False, seed: int = 0, n_components=None,
            **model_kwargs) -> dict:
    """Sect. 4.5, Fig. 15-16: a multi-modal (left / right of a pole) interaction.

    LOOCV over the 28 pole demos for K = 1..10 mixture components, predicting the robot
    joints from the whole human (wand) trajectory (``N_OBS`` samples). As in Fig. 15-16
    (errors "around 4 cm") the error is measured in Cartesian space: the RMS over time of
    the distance between the predicted and the true flange trajectories
    (``rms_by_n_components`` [m]); the joint RMS [rad] is reported as well.

    Args:
        out_dir: folder of the figures (created).
        quick: small data and model (seconds, for tests).
        seed: data seed.
        n_components: the K values (default 1..10; quick: 1, 2).
        **model_kwargs: other :class:`~torchpromp.InteractionProMP` arguments.

    Returns:
        ``rms_by_n_components`` (K = 1..10), ``rms_std_by_n_components``,
        ``joint_rms_by_n_components`` (+ std), ``side_accuracy_by_n_components``
        (left/right recognized; at K = 1 the single component takes the majority side of
        the 27 training demos, i.e. always the other side than the left-out one),
        the same split into positions demonstrated on one side only and on both sides
        (``*_side_only_*``, ``*_ambiguous_*``: there the human motion does not tell the
        side), paper notes. Figures: ``e4_loocv_rms.png`` (Fig. 16),
        ``e4_predictions.png`` (Fig. 15, top view of K = 1 and K = 8 predictions).
    """
    out = output_dir(out_dir)
    if quick:
        demos = sim.pole(seed=seed, n_side_only=3, n_both=2)
        ks = list(n_components or [1, 2])
        model_kwargs = {"n_basis": 8, "n_init": 1, **model_kwargs}
        show = ks
    else:
        demos = sim.pole(seed=seed)
        ks = list(n_components or range(1, 11))
        show = [1, 8] if {1, 8} <= set(ks) else [ks[0], ks[-1]]
    model_kwargs = {"random_state": 0, **model_kwargs}
    res, preds = loocv(demos, ks, model_kwargs, robot=kuka_lwr4(), n_obs=N_OBS,
                       return_predictions=True)
    fig = plot_error_bars(ks, res["cartesian_rms"], res["cartesian_rms_std"],
                          xlabel="number of components K", ylabel="Cartesian RMS error [m]",
                          title="E4 (Fig. 16): pole LOOCV RMS")
    f1 = save_figure(fig, out / "e4_loocv_rms.png")
    f2 = save_figure(_e4_figure(demos, {k: preds[k] for k in show}), out / "e4_predictions.png")
    # positions demonstrated on both sides (|y| < 5 cm in sim.pole) vs one side only
    amb = (demos.targets[:, 1].abs() < 0.07).numpy()

    def split(key, sel):
        return [mean_std(np.asarray(v)[sel])[0] for v in res[key + "_per_fold"]]

    return {"n_components": ks, "rms_by_n_components": res["cartesian_rms"],
            "rms_side_only_by_n_components": split("cartesian_rms", ~amb),
            "rms_ambiguous_by_n_components": split("cartesian_rms", amb),
            "side_accuracy_side_only_by_n_components": split("recognition_accuracy", ~amb),
            "side_accuracy_ambiguous_by_n_components": split("recognition_accuracy", amb),
            "n_ambiguous": int(amb.sum()),
            "rms_std_by_n_components": res["cartesian_rms_std"],
            "joint_rms_by_n_components": res["rms"],
            "joint_rms_std_by_n_components": res["rms_std"],
            "side_accuracy_by_n_components": res["recognition_accuracy"],
            "n_failed_folds": res["n_failed"], "n_demos": len(demos),
            "metric": "RMS over time of the flange distance (predicted vs true), LOOCV",
            "paper": "sharp decrease up to 6 components, no improvement beyond 7, ~0.04 m",
            "paper_plateau_rms_m": 0.04, "figures": [f1.name, f2.name]}


def _e4_figure(demos, preds_by_k):
    plt = pyplot()
    geo = sim.pole_geometry()
    fig, axes = plt.subplots(1, len(preds_by_k), figsize=(4.2 * len(preds_by_k), 3.6),
                             squeeze=False)
    truths = [fk(y[:, demos.inferred]).numpy() for y in demos.trajectories]
    for ax, (k, preds) in zip(axes[0], preds_by_k.items()):
        for i, t in enumerate(truths):
            ax.plot(t[:, 1], t[:, 0], color="k", lw=0.8, label="ground truth" if i == 0 else None)
        for i, p in enumerate(preds):
            if p is None:
                continue
            x = fk(p).numpy()
            ax.plot(x[:, 1], x[:, 0], color="C3", lw=0.8, alpha=0.8,
                    label="LOOCV prediction" if i == 0 else None)
        ax.add_patch(plt.Circle(geo["center"][::-1], geo["radius"], color="C0", alpha=0.6))
        ax.set_title(f"K = {k}", fontsize=9)
        ax.set_xlabel("y [m]")
        ax.set_ylabel("x [m]")
        ax.set_aspect("equal")
    axes[0][0].legend(fontsize=7)
    fig.suptitle("E4 (Fig. 15): flange trajectories, top view", fontsize=9)
    fig.tight_layout()
    return fig
