"""The paper's experiments (Maeda et al. 2017, Sects. 4.2-4.5 and 5.1) on the simulated
KUKA LWR 4+ scenarios of :mod:`torchpromp.sim`.

Each experiment ``eN_name(out_dir, quick=False, **kw) -> dict`` returns JSON-serializable
results and writes its PNG figure(s) into ``out_dir``; ``quick=True`` shrinks the data and
the model for tests (seconds). :func:`run_experiment` dispatches by name ("E1".."E5" or
"e2_toolbox"), :func:`run_all` runs E1-E5 and writes ``paper.md`` / ``paper.json``.

Common protocol (fixed before looking at any result, never tuned to the paper's numbers):

* data seed 0 for training sets (test sets of E1: seed 1), model ``random_state=0``;
* model defaults of :class:`~torchpromp.InteractionProMP` (20 basis functions per DoF,
  ``reg_covar=1e-4`` and ``obs_noise=1e-3`` relative to each DoF's variance, ``n_init=5``
  k-means++ restarts for mixtures);
* "conditioning on the human trajectory" uses at most ``N_OBS = 50`` evenly spaced samples
  of it (for speed: conditioning costs grow with the square of the number of observed
  entries; 50 x 3 entries per demo over 20 basis functions per DoF);
* end-effector positions are the LWR 4+ flange from ``tp.kinematics.load_robot("kuka_lwr4")``;
  errors are Euclidean distances (eq. 23) in metres; joint errors in radians.
"""

from __future__ import annotations

import json
import math
import time
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from torchpromp import sim
from torchpromp.baselines import NearestNeighbor
from torchpromp.data.demonstrations import Demonstrations
from torchpromp.pipeline.evaluation import (
    component_labels,
    fit_subsets,
    loocv,
    num_threads,
    observation_indices,
    predict_inferred,
)
from torchpromp.model.interaction import InteractionProMP
from torchpromp.pipeline.plotting import plot_error_bars, plot_posterior, plot_prior, save_figure

__all__ = [
    "EXPERIMENTS",
    "N_OBS",
    "e1_reaching",
    "e2_toolbox",
    "e3_nearest_neighbor",
    "e4_pole",
    "e5_speed",
    "run_all",
    "run_experiment",
]

#: Most samples of a human trajectory conditioned on ("the full trajectory").
N_OBS = 50
#: Tolerance of the model-selection rule of E2: smallest K within 5 % of the best RMS.
SELECTION_TOLERANCE = 0.05


# =========================================================================== helpers
@lru_cache(maxsize=8)
def _toolbox(seed: int, n_demos: tuple) -> Demonstrations:
    return sim.toolbox(seed=seed, n_demos=n_demos)


@lru_cache(maxsize=2)
def _robot():
    from torchpromp.robotics.kinematics import load_robot

    return load_robot("kuka_lwr4")


def _out(out_dir) -> Path:
    p = Path(out_dir)
    p.mkdir(parents=True, exist_ok=True)
    return p


def _floats(x) -> list:
    return [float(v) for v in torch.as_tensor(x).reshape(-1).tolist()]


def _mean_std(x) -> tuple[float, float]:
    x = np.asarray(x, dtype=np.float64)
    x = x[~np.isnan(x)]
    return (float(x.mean()), float(x.std())) if x.size else (math.nan, math.nan)


def _fk(q) -> torch.Tensor:
    return _robot()(torch.as_tensor(q, dtype=torch.float64))


# =========================================================================== E1
def e1_reaching(out_dir="reports", quick: bool = False, seed: int = 0, test_seed: int = 1,
                n_basis: int = 20, **model_kwargs) -> dict:
    """Sect. 4.2, Fig. 6-7: accuracy of a single Interaction ProMP in a reaching task.

    A single Interaction ProMP (K = 1) is trained on the 9 reaching demos
    (``sim.reaching(seed, "train")``); for each of the 11 test positions a new human reach
    (``sim.reaching(test_seed, "test")``) is observed *at its final sample* (the paper
    conditions on the final wrist measurements, Fig. 7), the robot joints are predicted,
    and the flange position at the end of the predicted trajectory (forward kinematics) is
    compared with the target. As in Fig. 6b the error is measured on the plane of the table
    (x-y); the 3-D distance is reported too.

    Returns:
        ``max_error_m``, ``mean_error_m``, ``errors_m`` (per test target, table plane),
        ``errors_3d_m``, ``max_error_3d_m``, ``paper_max_error_m`` (0.03), ``targets``.
        Figures: ``e1_posterior.png`` (Fig. 7), ``e1_errors.png`` (Fig. 6b).
    """
    out = _out(out_dir)
    train = sim.reaching(seed=seed, split="train")
    test = sim.reaching(seed=test_seed, split="test")
    if quick:
        n_basis = min(n_basis, 10)
        test = _with_targets(test, list(range(4)))
    model = InteractionProMP(n_components=1, n_basis=n_basis, n_init=1,
                             **model_kwargs).fit(train)
    pred = predict_inferred(model, test, samples="last", squeeze=False)
    q_end = torch.stack([p[-1] for p in pred.mean])
    x_end = _fk(q_end)
    targets = test.targets.to(torch.float64)
    err_xy = torch.linalg.vector_norm((x_end - targets)[:, :2], dim=-1)
    err_3d = torch.linalg.vector_norm(x_end - targets, dim=-1)
    # figure like Fig. 7: the human's DoFs and the first four joints
    i = 0
    y, z = test.trajectories[i], test.phases()[i]
    idx = observation_indices(y.shape[0], samples="last")
    post = model.condition(z[idx], y[idx][:, model.observed])
    dofs = list(model.observed) + model.inferred[:4]
    fig = plot_posterior(model, post, dofs=dofs, truth=(z, y[:, dofs]),
                         observed=(z[idx], y[idx][:, model.observed],
                                   [model.dof_names[d] for d in model.observed]))
    fig.suptitle(f"E1 (Fig. 7): test reach {i}, conditioned on the final wrist position",
                 fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    f1 = save_figure(fig, out / "e1_posterior.png")
    f2 = save_figure(_e1_error_figure(sim.reaching_targets("train"), targets, err_xy),
                     out / "e1_errors.png")
    return {"max_error_m": float(err_xy.max()), "mean_error_m": float(err_xy.mean()),
            "errors_m": _floats(err_xy), "errors_3d_m": _floats(err_3d),
            "max_error_3d_m": float(err_3d.max()), "paper_max_error_m": 0.03,
            "targets": targets.tolist(), "n_train": len(train), "n_test": len(test),
            "error_plane": "table plane (x-y), flange at the end of the predicted trajectory",
            "figures": [f1.name, f2.name]}


def _with_targets(demos, idx):
    sub = demos[idx]
    if hasattr(demos, "targets"):
        sub.targets = demos.targets[idx]
    return sub


def _e1_error_figure(train_targets, test_targets, err):
    from torchpromp.pipeline.plotting import _plt

    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.2, 3.6))
    tr = np.asarray(train_targets)
    te = test_targets.numpy()
    ax.scatter(tr[:, 1], tr[:, 0], marker="x", c="k", label="training positions")
    sc = ax.scatter(te[:, 1], te[:, 0], c=100 * err.numpy(), cmap="viridis", s=60,
                    label="test positions")
    for (yy, xx), e in zip(te[:, 1::-1], err.numpy()):
        ax.annotate(f"{100 * e:.1f}", (yy, xx), fontsize=7, xytext=(4, 4),
                    textcoords="offset points")
    fig.colorbar(sc, ax=ax, label="error on the table plane [cm]")
    ax.set_xlabel("y [m]")
    ax.set_ylabel("x [m]")
    ax.set_aspect("equal")
    ax.set_title("E1 (Fig. 6b): reaching error at the test positions", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return fig


# =========================================================================== E2
def select_n_components(ks, rms_mean, tolerance: float = SELECTION_TOLERANCE) -> int:
    """Smallest K whose mean LOOCV RMS is within ``tolerance`` (5 %) of the best one."""
    best = np.nanmin(rms_mean)
    for k, r in zip(ks, rms_mean):
        if r <= (1.0 + tolerance) * best:
            return int(k)
    return int(ks[int(np.nanargmin(rms_mean))])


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

    Returns:
        ``rms_by_n_components`` (joint RMS [rad], K = 1..8), ``rms_std_by_n_components``,
        ``cartesian_error_by_n_components`` (eq. 23 averaged over time [m]) and its std,
        ``selected_n_components``, ``recognition_rate``, ``correct_prob``, paper values.
        Figures: ``e2_loocv_rms.png`` (Fig. 11), ``e2_prior.png`` (Fig. 10).
    """
    out = _out(out_dir)
    if quick:
        demos = _toolbox(seed, (4, 4, 4))
        ks = list(n_components or [1, 2, 3])
        model_kwargs = {"n_basis": 8, "n_init": 1, **model_kwargs}
    else:
        demos = _toolbox(seed, (15, 20, 13))
        ks = list(n_components or range(1, 9))
    model_kwargs = {"random_state": 0, **model_kwargs}
    res = loocv(demos, ks, model_kwargs, robot=_robot(), n_obs=N_OBS)
    sel = select_n_components(ks, res["rms"])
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


# =========================================================================== E3
def e3_nearest_neighbor(out_dir="reports", quick: bool = False, seed: int = 0,
                        n_repeats: int = 4, sizes=None, **model_kwargs) -> dict:
    """Sect. 4.4, Fig. 13c: Interaction ProMP vs a nearest-neighbour database.

    Data: the 15 plate-handover demos of the toolbox set (label 0), as in the paper ("the
    same training data ... limited to the plate handover component"). For each left-out
    test demo and each of ``n_repeats`` random removal orders of the other 14, the training
    set shrinks from 14 to 2 demos by removing one random demo at a time (nested subsets,
    the paper's procedure). A single Interaction ProMP (K = 1) and the
    :class:`~torchpromp.baselines.NearestNeighbor` lookup table are queried with the final
    human wrist position; the error is the distance between the predicted and the true
    final flange positions (handover accuracy). Mean and std over the 15 x n_repeats tests.

    Returns:
        ``n_demos``, ``promp_error_m``, ``promp_error_std_m``, ``nn_error_m``,
        ``nn_error_std_m`` (lists over ``n_demos``), paper values at 10 demos.
        Figure: ``e3_nn_vs_promp.png``.
    """
    out = _out(out_dir)
    demos_all = _toolbox(seed, (4, 4, 4) if quick else (15, 20, 13))
    plates = demos_all[(demos_all.labels == 0).nonzero().reshape(-1).tolist()]
    M = len(plates)
    if quick:
        n_repeats = 1
        model_kwargs = {"n_basis": 8, **model_kwargs}
    sizes = list(sizes or range(2, M))
    model_kwargs = {"random_state": 0, "n_init": 1, **model_kwargs}
    rng = np.random.default_rng(seed)
    orders = [(i, [int(v) for v in rng.permutation([j for j in range(M) if j != i])])
              for i in range(M) for _ in range(n_repeats)]
    robot = _robot()
    truth_end = _fk(torch.stack([y[-1, plates.inferred] for y in plates.trajectories]))
    pe, ne = [], []
    for n in sizes:
        masks = torch.zeros(len(orders), M, dtype=torch.float64)
        for b, (_, perm) in enumerate(orders):
            masks[b, perm[:n]] = 1.0
        fits = fit_subsets(plates, masks, 1, model_kwargs)
        qp, qn = [], []
        for b, (i, perm) in enumerate(orders):
            test = plates[i]
            z_last = test.phases()[0][-1:]
            h_last = test.trajectories[0][-1:, test.observed]
            if fits.models[b] is None:
                qp.append(torch.full((len(plates.inferred),), math.nan, dtype=torch.float64))
            else:
                qp.append(predict_inferred(fits.models[b], test, samples="last").mean[-1])
            nn = NearestNeighbor().fit(plates[perm[:n]])
            qn.append(nn.predict(z_last, h_last, torch.ones(1, dtype=torch.float64))[-1])
        tests = [i for i, _ in orders]
        ep = torch.linalg.vector_norm(robot(torch.stack(qp)) - truth_end[tests], dim=-1)
        en = torch.linalg.vector_norm(robot(torch.stack(qn)) - truth_end[tests], dim=-1)
        pe.append(_mean_std(ep.numpy()))
        ne.append(_mean_std(en.numpy()))
    res = {"n_demos": sizes, "promp_error_m": [m for m, _ in pe],
           "promp_error_std_m": [s for _, s in pe], "nn_error_m": [m for m, _ in ne],
           "nn_error_std_m": [s for _, s in ne], "n_tests_per_size": len(orders),
           "data": "toolbox plate handovers (label 0), query = final human wrist position",
           "paper_promp_error_m_at_10": 0.05, "paper_nn_error_m_at_10": 0.10}
    fig = plot_error_bars(sizes, [res["promp_error_m"], res["nn_error_m"]],
                          [res["promp_error_std_m"], res["nn_error_std_m"]],
                          labels=["Interaction ProMP", "nearest neighbour"],
                          xlabel="number of training demos",
                          ylabel="final hand position error [m]",
                          title="E3 (Fig. 13c): plate handover, ProMP vs database")
    res["figures"] = [save_figure(fig, out / "e3_nn_vs_promp.png").name]
    return res


# =========================================================================== E4
def e4_pole(out_dir="reports", quick: bool = False, seed: int = 0, n_components=None,
            **model_kwargs) -> dict:
    """Sect. 4.5, Fig. 15-16: a multi-modal (left / right of a pole) interaction.

    LOOCV over the 28 pole demos for K = 1..10 mixture components, predicting the robot
    joints from the whole human (wand) trajectory (``N_OBS`` samples). As in Fig. 15-16
    (errors "around 4 cm") the error is measured in Cartesian space: the RMS over time of
    the distance between the predicted and the true flange trajectories
    (``rms_by_n_components`` [m]); the joint RMS [rad] is reported as well.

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
    out = _out(out_dir)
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
    res, preds = loocv(demos, ks, model_kwargs, robot=_robot(), n_obs=N_OBS,
                       return_predictions=True)
    fig = plot_error_bars(ks, res["cartesian_rms"], res["cartesian_rms_std"],
                          xlabel="number of components K", ylabel="Cartesian RMS error [m]",
                          title="E4 (Fig. 16): pole LOOCV RMS")
    f1 = save_figure(fig, out / "e4_loocv_rms.png")
    f2 = save_figure(_e4_figure(demos, {k: preds[k] for k in show}), out / "e4_predictions.png")
    # positions demonstrated on both sides (|y| < 5 cm in sim.pole) vs one side only
    amb = (demos.targets[:, 1].abs() < 0.07).numpy()

    def split(key, sel):
        return [_mean_std(np.asarray(v)[sel])[0] for v in res[key + "_per_fold"]]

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
    from torchpromp.pipeline.plotting import _plt

    plt = _plt()
    geo = sim.pole_geometry()
    fig, axes = plt.subplots(1, len(preds_by_k), figsize=(4.2 * len(preds_by_k), 3.6),
                             squeeze=False)
    truths = [_fk(y[:, demos.inferred]).numpy() for y in demos.trajectories]
    for ax, (k, preds) in zip(axes[0], preds_by_k.items()):
        for i, t in enumerate(truths):
            ax.plot(t[:, 1], t[:, 0], color="k", lw=0.8, label="ground truth" if i == 0 else None)
        for i, p in enumerate(preds):
            if p is None:
                continue
            x = _fk(p).numpy()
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


# =========================================================================== E5
def e5_speed(out_dir="reports", quick: bool = False, seed: int = 0, n_components: int = 3,
             speed_factors=(0.75, 1.0, 1.25, 1.5), n_observations: int = 10,
             observed_fraction: float = 0.25, **model_kwargs) -> dict:
    """Sect. 5.1, Fig. 17: partial sparse observations and wrong speed.

    LOOCV of the 3-component toolbox mixture (48 folds, one batched EM). Each left-out
    demo is re-timed with ``sim.time_scale(demo, 1 / rate)`` for the paper's rates
    ``speed_factors`` (0.75, 1, 1.25, 1.5): rate r makes the human's motion last r times
    the nominal duration (paper footnote 1: 1.25 = 25 % slower). ``n_observations`` = 10
    samples are drawn at random (seeded per test demo, the same samples for every rate)
    among the first 25 % of the re-timed human trajectory, and attributed, as the model
    assumes the nominal duration, the phase ``(t - t0) / nominal`` clipped to [0, 1] with
    the demo's original duration as nominal (so rate 1 is correctly aligned). The error is
    the distance between the predicted and the true flange positions *at the end* of the
    robot trajectory (eq. 23, Fig. 17b); the correct-task probability is
    ``sum_k p(k|y*) [label(k) = plate]`` (Fig. 17c). As in the paper, results are averaged
    over the plate-handover demos; all-task averages are reported as well.

    ``end_traj_error_m`` conditions on the whole human trajectory ("at the end" of it,
    ``N_OBS`` samples); ``end_point_error_m`` on its final sample only.

    Returns:
        ``speed_factors``, ``error_m``, ``error_std_m``, ``correct_task_prob``,
        ``correct_task_prob_std``, ``recognition_rate`` (lists per rate),
        ``end_traj_error_m`` (+ std, prob), ``end_point_error_m``, ``*_all_tasks`` variants,
        paper values. Figures: ``e5_observations.png`` (Fig. 17a), ``e5_error.png``
        (Fig. 17b), ``e5_recognition.png`` (Fig. 17c).
    """
    out = _out(out_dir)
    if quick:
        demos = _toolbox(seed, (4, 4, 4))
        model_kwargs = {"n_basis": 8, "n_init": 1, **model_kwargs}
    else:
        demos = _toolbox(seed, (15, 20, 13))
    model_kwargs = {"random_state": 0, **model_kwargs}
    M = len(demos)
    rates = [float(r) for r in speed_factors]
    fits = fit_subsets(demos, 1.0 - torch.eye(M, dtype=torch.float64), n_components,
                       model_kwargs)
    lab_map = component_labels(fits.log_resp, fits.masks, demos.labels).cpu()
    robot = _robot()
    conds = [f"rate {r:g}" for r in rates] + ["EndTraj", "EndPoint"]
    q_end = {c: [] for c in conds}
    p_ok = {c: [] for c in conds}
    hit = {c: [] for c in conds}
    obs_example = None
    for i in range(M):
        model = fits.models[i]
        test = demos[i]
        T = test.trajectories[0].shape[0]
        nominal = float(test.durations[0])
        rng = np.random.default_rng([seed, i])
        # the first 25 % of the samples is rate-independent (time_scale keeps the samples
        # and rescales their times): the same random samples for every rate
        n_first = first_idx(test, observed_fraction)
        pick = torch.as_tensor(np.sort(rng.choice(n_first, size=min(n_observations, n_first),
                                                  replace=False)))
        queries, qphases = [], []
        for r in rates:
            scaled = sim.time_scale(test, 1.0 / r)
            t = scaled.times[0]
            queries.append(scaled)
            qphases.append(((t - t[0]) / nominal).clamp(0.0, 1.0))
        qsamples = [pick] * len(rates)
        batch = Demonstrations([q.trajectories[0] for q in queries] + [test.trajectories[0]] * 2,
                               [q.times[0] for q in queries] + [test.times[0]] * 2,
                               dof_names=test.dof_names, observed=test.observed)
        full_idx = observation_indices(T, 1.0, None, N_OBS)
        pred = predict_inferred(model, batch,
                                observed_phases=qphases + [None, None],
                                samples=qsamples + [full_idx, "last"], squeeze=False)
        true = int(demos.labels[i])
        for c, qm, pr in zip(conds, pred.mean, pred.probs.cpu()):
            q_end[c].append(qm[-1])
            p_ok[c].append(float(pr[lab_map[i] == true].sum()))
            hit[c].append(float(lab_map[i][int(pr.argmax())] == true))
        if obs_example is None and true == 0:
            obs_example = (i, model, [(qphases[k][pick], queries[k].trajectories[0][pick])
                                      for k in range(len(rates))])
    truth_end = robot(torch.stack([y[-1, demos.inferred] for y in demos.trajectories]))
    err = {c: torch.linalg.vector_norm(robot(torch.stack(q_end[c])) - truth_end, dim=-1).numpy()
           for c in conds}
    plate = (demos.labels == 0).numpy()

    def summary(sel):
        e = {c: _mean_std(err[c][sel]) for c in conds}
        p = {c: _mean_std(np.asarray(p_ok[c])[sel]) for c in conds}
        h = {c: float(np.mean(np.asarray(hit[c])[sel])) for c in conds}
        return e, p, h

    e, p, h = summary(plate)
    ea, pa, _ha = summary(np.ones(M, dtype=bool))
    rc = conds[:len(rates)]
    res = {"speed_factors": rates, "error_m": [e[c][0] for c in rc],
           "error_std_m": [e[c][1] for c in rc],
           "correct_task_prob": [p[c][0] for c in rc],
           "correct_task_prob_std": [p[c][1] for c in rc],
           "recognition_rate": [h[c] for c in rc],
           "end_traj_error_m": e["EndTraj"][0], "end_traj_error_std_m": e["EndTraj"][1],
           "end_traj_correct_task_prob": p["EndTraj"][0],
           "end_point_error_m": e["EndPoint"][0], "end_point_error_std_m": e["EndPoint"][1],
           "end_point_correct_task_prob": p["EndPoint"][0],
           "error_m_all_tasks": [ea[c][0] for c in rc],
           "correct_task_prob_all_tasks": [pa[c][0] for c in rc],
           "end_traj_error_m_all_tasks": ea["EndTraj"][0],
           "n_components": n_components, "n_test_demos": int(plate.sum()),
           "n_observations": n_observations, "observed_fraction": observed_fraction,
           "error_at": "end of the robot trajectory (final flange position)",
           "paper_end_traj_error_m": 0.0437, "paper_error_m_at_rate_1": 0.0739,
           "paper_max_error_m_25pct": 0.13, "paper_correct_task_prob_25pct": 0.6}
    labels = [f"{r:g}" for r in rates] + ["EndTraj"]
    fig = plot_error_bars(labels, res["error_m"] + [res["end_traj_error_m"]],
                          res["error_std_m"] + [res["end_traj_error_std_m"]],
                          xlabel="speed rate (duration scale)",
                          ylabel="final end-effector error [m]",
                          title="E5 (Fig. 17b): plate handovers, first 25 % observed")
    f2 = save_figure(fig, out / "e5_error.png")
    fig = plot_error_bars(labels, res["correct_task_prob"] + [res["end_traj_correct_task_prob"]],
                          res["correct_task_prob_std"] + [p["EndTraj"][1]],
                          xlabel="speed rate (duration scale)",
                          ylabel="p(correct task)", title="E5 (Fig. 17c): task recognition")
    f3 = save_figure(fig, out / "e5_recognition.png")
    f1 = save_figure(_e5_observation_figure(obs_example, rates, demos), out / "e5_observations.png")
    res["figures"] = [f1.name, f2.name, f3.name]
    return res


def first_idx(demo: Demonstrations, fraction: float) -> int:
    """Number of samples of ``demo`` (one demo) within the first ``fraction`` of its time."""
    t = demo.times[0]
    return int(((t - t[0]) <= fraction * (t[-1] - t[0]) + 1e-12).sum())


def _e5_observation_figure(example, rates, demos):
    from torchpromp.pipeline.plotting import _plt

    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(10, 3), squeeze=False)
    if example is None:
        return fig
    i, model, obs = example
    z = torch.linspace(0, 1, 100, dtype=torch.float64)
    prior = model.trajectory(z, model.observed)
    y, zt = demos.trajectories[i], demos.phases()[i]
    k = 0
    for q, ax in enumerate(axes[0]):
        m, s = prior.mean[:, :, q], prior.std[:, :, q]
        for k in range(m.shape[0]):
            ax.fill_between(z.numpy(), (m[k] - 2 * s[k]).numpy(), (m[k] + 2 * s[k]).numpy(),
                            alpha=0.15, color=f"C{k}")
        ax.plot(zt.numpy(), y[:, model.observed[q]].numpy(), "k--", lw=0.8, label="test demo")
        for (ph, v), r, mk in zip(obs, rates, "o^sv"):
            ax.plot(ph.numpy(), v[:, model.observed[q]].numpy(), mk, ms=4,
                    label=f"observed, rate {r:g}")
        ax.set_title(model.dof_names[model.observed[q]], fontsize=9)
        ax.set_xlabel("phase z (as assumed by the model)", fontsize=8)
    axes[0][0].legend(fontsize=6)
    fig.suptitle("E5 (Fig. 17a): 10 observations in the first 25 % at different speeds "
                 "(patches: priors of the components)", fontsize=9)
    fig.tight_layout()
    return fig


# =========================================================================== runners
EXPERIMENTS = {"E1": e1_reaching, "E2": e2_toolbox, "E3": e3_nearest_neighbor,
               "E4": e4_pole, "E5": e5_speed}

_META = {
    "E1": ("Sect. 4.2, Fig. 6b/7", "accuracy of the inferred robot reach (single ProMP)",
           "max error 3 cm (table plane)"),
    "E2": ("Sect. 4.3, Fig. 10/11", "LOOCV joint RMS vs number of components; recognition",
           "plateau from K = 3, K = 3 selected, 100 % recognition"),
    "E3": ("Sect. 4.4, Fig. 13c", "ProMP vs nearest-neighbour database vs training-set size",
           "~5 cm (ProMP) vs ~10 cm (NN) at 10 demos; equal up to 4 demos"),
    "E4": ("Sect. 4.5, Fig. 15/16", "single Gaussian vs mixture for a multi-modal task",
           "sharp drop up to 6 components, plateau beyond 7 at ~4 cm"),
    "E5": ("Sect. 5.1, Fig. 17", "partial (first 25 %) sparse observations, speed changes",
           "EndTraj 4.37 cm; rate 1: 7.39 cm; up to 13 cm and 60 % recognition at +-25 %"),
}


def _name(name: str) -> str:
    key = str(name).strip().upper()
    if key in EXPERIMENTS:
        return key
    for k, f in EXPERIMENTS.items():
        if key == f.__name__.upper() or key.split("_")[0] == k:
            return k
    raise ValueError(f"unknown experiment {name!r}; choose from "
                     f"{list(EXPERIMENTS)} or {[f.__name__ for f in EXPERIMENTS.values()]}")


def run_experiment(name: str, out_dir="reports", quick: bool = False, **kw) -> dict:
    """Run one experiment by name ("E1".."E5", case-insensitive, or e.g. "e2_toolbox").

    Returns its result dict with ``seconds`` (wall time) added.
    """
    key = _name(name)
    t0 = time.perf_counter()
    res = EXPERIMENTS[key](out_dir, quick=quick, **kw)
    res["seconds"] = time.perf_counter() - t0
    return res


def _ours(key: str, r: dict) -> str:
    cm = (lambda v: f"{100 * v:.2f} cm")
    if key == "E1":
        return (f"max {cm(r['max_error_m'])}, mean {cm(r['mean_error_m'])} (table plane); "
                f"3-D max {cm(r['max_error_3d_m'])}")
    if key == "E2":
        rm = ", ".join(f"{v:.3f}" for v in r["rms_by_n_components"])
        return (f"RMS [rad] K={r['n_components'][0]}..{r['n_components'][-1]}: {rm}; selected "
                f"K = {r['selected_n_components']} (1-std rule: "
                f"{r['selected_n_components_1std']}); recognition "
                f"{100 * r['recognition_rate']:.1f} %")
    if key == "E3":
        n = r["n_demos"]
        j = n.index(10) if 10 in n else len(n) - 1
        j4 = n.index(4) if 4 in n else 0
        return (f"at {n[j]} demos: ProMP {cm(r['promp_error_m'][j])} +- "
                f"{cm(r['promp_error_std_m'][j])}, NN {cm(r['nn_error_m'][j])} +- "
                f"{cm(r['nn_error_std_m'][j])}; at {n[j4]} demos: ProMP "
                f"{cm(r['promp_error_m'][j4])}, NN {cm(r['nn_error_m'][j4])}")
    if key == "E4":
        rng = f"K={r['n_components'][0]}..{r['n_components'][-1]}"
        rm = ", ".join(f"{100 * v:.1f}" for v in r["rms_by_n_components"])
        so = ", ".join(f"{100 * v:.1f}" for v in r["rms_side_only_by_n_components"])
        am = ", ".join(f"{100 * v:.1f}" for v in r["rms_ambiguous_by_n_components"])
        return (f"Cartesian RMS [cm] {rng}, all {r['n_demos']} folds: {rm}; the "
                f"{r['n_demos'] - r['n_ambiguous']} one-side positions: {so}; the "
                f"{r['n_ambiguous']} two-side positions: {am}")
    if key == "E5":
        es = ", ".join(f"{s:g}: {cm(e)} / p={p:.2f}" for s, e, p in
                       zip(r["speed_factors"], r["error_m"], r["correct_task_prob"]))
        return (f"EndTraj {cm(r['end_traj_error_m'])} (final point only: "
                f"{cm(r['end_point_error_m'])}); rate: error / p(correct): {es}")
    return ""


def _paper_json(results: dict) -> dict:
    keep = {
        "E1": ["max_error_m", "mean_error_m", "errors_m", "max_error_3d_m", "paper_max_error_m"],
        "E2": ["n_components", "rms_by_n_components", "rms_std_by_n_components",
               "selected_n_components", "selected_n_components_1std", "recognition_rate",
               "correct_prob", "cartesian_error_by_n_components"],
        "E3": ["n_demos", "promp_error_m", "promp_error_std_m", "nn_error_m", "nn_error_std_m"],
        "E4": ["n_components", "rms_by_n_components", "rms_std_by_n_components",
               "joint_rms_by_n_components", "side_accuracy_by_n_components",
               "rms_side_only_by_n_components", "rms_ambiguous_by_n_components"],
        "E5": ["speed_factors", "error_m", "error_std_m", "correct_task_prob",
               "recognition_rate", "end_traj_error_m", "end_point_error_m",
               "error_m_all_tasks", "correct_task_prob_all_tasks"],
    }
    out = {}
    for k, r in results.items():
        out[k] = {f: r[f] for f in keep.get(k, []) if f in r}
        out[k]["details"] = {f: v for f, v in r.items() if f not in out[k]}
    return out


def run_all(out_dir="reports", quick: bool = False, threads: int | None = 1,
            experiments=("E1", "E2", "E3", "E4", "E5")) -> dict:
    """Run E1-E5 and write ``paper.md`` and ``paper.json`` (and every figure) to ``out_dir``.

    Args:
        threads: ``torch.set_num_threads`` during the run (restored after); 1 is fastest
            for these many small ops on a small machine. None leaves it.

    Returns:
        ``{"E1": {...}, ..., "total_seconds": float}``.
    """
    out = _out(out_dir)
    t0 = time.perf_counter()
    results = {}
    with num_threads(threads):
        for name in experiments:
            key = _name(name)
            results[key] = run_experiment(key, out, quick=quick)
    total = time.perf_counter() - t0
    paper = _paper_json(results)
    paper["total_seconds"] = total
    paper["quick"] = bool(quick)
    (out / "paper.json").write_text(json.dumps(paper, indent=2))
    (out / "paper.md").write_text(_paper_markdown(results, total, quick))
    results["total_seconds"] = total
    return results


def _paper_markdown(results: dict, total: float, quick: bool) -> str:
    lines = ["# Paper experiments (simulated KUKA LWR 4+ scenarios)", "",
             ("Maeda et al., Autonomous Robots 2017. Our numbers come from the synthetic "
             "scenarios of `torchpromp.sim` (not the paper's recordings): compare trends, "
             "not digits. Generated by `torchpromp.experiments.run_all`"
             f"{' (quick mode)' if quick else ''} in {total:.0f} s."), "",
             "| id | paper | question | paper's result | ours | our figure |",
             "|---|---|---|---|---|---|"]
    for key, r in results.items():
        sect, q, paper = _META[key]
        figs = " ".join(f"![{key}]({f})" for f in r.get("figures", []))
        lines.append(f"| {key} | {sect} | {q} | {paper} | {_ours(key, r)} | {figs} |")
    lines += ["", ("Protocols: see the docstrings of `torchpromp.experiments` (seeds fixed; "
              "model defaults; whole-trajectory conditioning on at most "
              f"{N_OBS} evenly spaced human samples)."), ""]
    return "\n".join(lines)
