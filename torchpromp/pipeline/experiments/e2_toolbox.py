"""E2 -- Sect. 4.3, Fig. 10-11: choosing the number of components of the toolbox mixture."""

from __future__ import annotations

import numpy as np

from torchpromp.model.interaction import InteractionProMP
from torchpromp.pipeline.crossval import loocv
from torchpromp.pipeline.experiments.common import N_OBS, kuka_lwr4, output_dir, toolbox
from torchpromp.pipeline.model_selection import smallest_within_tolerance
from torchpromp.pipeline.plotting import plot_error_bars, plot_prior, save_figure

__all__ = ["SELECTION_TOLERANCE", "e2_toolbox"]

#: Tolerance of the model-selection rule of E2: smallest K within 5 % of the best RMS.
SELECTION_TOLERANCE = 0.05


def e2_toolbox(out_dir="reports", quick: bool = False, seed: int = 0, n_components=None,
               **model_kwargs) -> dict:
    """Sect. 4.3, Fig. 10-11: choosing the number of components of the toolbox mixture.

    LOOCV over the 48 unlabeled toolbox demos (3 tasks) for K = 1..8: each fold's mixture
    predicts the left-out demo's robot joints from its whole human trajectory
    (``N_OBS`` samples). Selection rule (fixed in advance): the smallest K whose mean RMS
    is within 5 % of the best mean RMS (``selected_n_components``); the one-standard-
    deviation rule's choice is reported as ``selected_n_components_1std``. The recognition
    rate is the LOOCV rate of the selected K (components mapped to the majority label of
    their training demos).

    Args:
        out_dir: folder of the figures (created).
        quick: small data and model (seconds, for tests).
        seed: data seed.
        n_components: the K values (default 1..8; quick: 1..3).
        **model_kwargs: other :class:`~torchpromp.InteractionProMP` arguments.

    Returns:
        ``rms_by_n_components`` (joint RMS [rad], K = 1..8), ``rms_std_by_n_components``,
        ``cartesian_error_by_n_components`` (eq. 23 averaged over time [m]) and its std,
        ``selected_n_components``, ``recognition_rate``, ``correct_prob``, paper values.
        Figures: ``e2_loocv_rms.png`` (Fig. 11), ``e2_prior.png`` (Fig. 10).
    """
    out = output_dir(out_dir)
    if quick:
        demos = toolbox(seed, (4, 4, 4))
        ks = list(n_components or [1, 2, 3])
        model_kwargs = {"n_basis": 8, "n_init": 1, **model_kwargs}
    else:
        demos = toolbox(seed, (15, 20, 13))
        ks = list(n_components or range(1, 9))
    model_kwargs = {"random_state": 0, **model_kwargs}
    res = loocv(demos, ks, model_kwargs, robot=kuka_lwr4(), n_obs=N_OBS)
    sel = smallest_within_tolerance(ks, res["rms"])
    best = int(np.nanargmin(res["rms"]))
    sel_1std = next(int(k) for k, r in zip(ks, res["rms"])
                    if r <= res["rms"][best] + res["rms_std"][best])
    j = ks.index(sel)
    fig = plot_error_bars(ks, res["rms"], res["rms_std"], xlabel="number of components K",
                          ylabel="joint RMS error [rad]",
                          title="E2 (Fig. 11): toolbox LOOCV joint RMS")
    f1 = save_figure(fig, out / "e2_loocv_rms.png")
    full = InteractionProMP(n_components=sel, **model_kwargs).fit(demos)
    fig = plot_prior(full, demos=demos)
    fig.suptitle(f"E2 (Fig. 10): prior of the {sel}-component mixture on all "
                 f"{len(demos)} demos", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    f2 = save_figure(fig, out / "e2_prior.png")
    return {"n_components": ks, "rms_by_n_components": res["rms"],
            "rms_std_by_n_components": res["rms_std"],
            "cartesian_error_by_n_components": res["cartesian_error"],
            "cartesian_error_std_by_n_components": res["cartesian_error_std"],
            "recognition_by_n_components": res["recognition_accuracy"],
            "selected_n_components": sel, "selected_n_components_1std": sel_1std,
            "selection_rule": "smallest K with mean LOOCV joint RMS <= 1.05 x the best",
            "recognition_rate": res["recognition_accuracy"][j],
            "correct_prob": res["correct_prob"][j], "n_failed_folds": res["n_failed"],
            "n_demos": len(demos), "paper_selected_n_components": 3,
            "paper_recognition_rate": 1.0, "figures": [f1.name, f2.name]}
