"""E5 -- Sect. 5.1, Fig. 17: partial sparse observations and wrong speed."""

from __future__ import annotations

import numpy as np
import torch

from torchpromp import sim
from torchpromp.data.demonstrations import Demonstrations
from torchpromp.pipeline.crossval import component_labels, fit_subsets
from torchpromp.pipeline.experiments.common import N_OBS, kuka_lwr4, mean_std, output_dir, toolbox
from torchpromp.pipeline.plotting import plot_error_bars, pyplot, save_figure
from torchpromp.pipeline.prediction import observation_indices, predict_inferred
from torchpromp.robotics import cartesian_error

__all__ = ["e5_speed", "first_idx", "loocv_fits"]


def loocv_fits(seed: int, quick: bool, n_components: int, model_kwargs: dict):
    """The data and the leave-one-out fits of the speed protocol (E5, E10).

    Args:
        seed: toolbox data seed.
        quick: 4 + 4 + 4 demos and a small model instead of 15 + 20 + 13.
        n_components: K.
        model_kwargs: other :class:`~torchpromp.InteractionProMP` arguments.

    Returns:
        ``(demos, fits, lab_map)``: the M toolbox demos, the
        :func:`~torchpromp.pipeline.crossval.fit_subsets` result of the M folds, and
        ``(M, K)`` the task label of each fold's components.
    """
    if quick:
        demos = toolbox(seed, (4, 4, 4))
        model_kwargs = {"n_basis": 8, "n_init": 1, **model_kwargs}
    else:
        demos = toolbox(seed, (15, 20, 13))
    model_kwargs = {"random_state": 0, **model_kwargs}
    M = len(demos)
    fits = fit_subsets(demos, 1.0 - torch.eye(M, dtype=torch.float64), n_components,
                       model_kwargs)
    return demos, fits, component_labels(fits.log_resp, fits.masks, demos.labels).cpu()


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

    Args:
        out_dir: folder of the figures (created).
        quick: small data and model (seconds, for tests).
        seed: data seed and seed of the random observation samples.
        n_components: K of the mixture.
        speed_factors: the rates r (duration scale of the human motion).
        n_observations: random samples observed per test demo.
        observed_fraction: the observed initial fraction of the (re-timed) duration.
        **model_kwargs: other :class:`~torchpromp.InteractionProMP` arguments.

    Returns:
        ``speed_factors``, ``error_m``, ``error_std_m``, ``correct_task_prob``,
        ``correct_task_prob_std``, ``recognition_rate`` (lists per rate),
        ``end_traj_error_m`` (+ std, prob), ``end_point_error_m``, ``*_all_tasks`` variants,
        paper values. Figures: ``e5_observations.png`` (Fig. 17a), ``e5_error.png``
        (Fig. 17b), ``e5_recognition.png`` (Fig. 17c).
    """
    out = output_dir(out_dir)
    demos, fits, lab_map = loocv_fits(seed, quick, n_components, model_kwargs)
    M = len(demos)
    rates = [float(r) for r in speed_factors]
    robot = kuka_lwr4()
    conds = [f"rate {r:g}" for r in rates] + ["EndTraj", "EndPoint"]
    q_end, p_ok, hit, obs_example = _fold_predictions(demos, fits, lab_map, rates, conds, seed,
                                                      n_observations, observed_fraction)
    truth_end = robot(torch.stack([y[-1, demos.inferred] for y in demos.trajectories]))
    err = {c: cartesian_error(robot(torch.stack(q_end[c])), truth_end).numpy()   # eq. (23)
           for c in conds}
    plate = (demos.labels == 0).numpy()

    def summary(sel):
        e = {c: mean_std(err[c][sel]) for c in conds}
        p = {c: mean_std(np.asarray(p_ok[c])[sel]) for c in conds}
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
    res["figures"] = _e5_figures(res, p["EndTraj"][1], obs_example, rates, demos, out)
    return res


def _fold_predictions(demos, fits, lab_map, rates, conds, seed, n_observations,
                      observed_fraction):
    """E5's predictions of every fold: ``(q_end, p_ok, hit, obs_example)``, dicts over ``conds``
    of lists over folds (final joint angles, p(correct task), recognized) and the first plate
    demo's observations for Fig. 17a."""
    M = len(demos)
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
    return q_end, p_ok, hit, obs_example


def _e5_figures(res, end_traj_prob_std, obs_example, rates, demos, out) -> list:
    """E5's three figures (Fig. 17a-c); returns their file names."""
    labels = [f"{r:g}" for r in rates] + ["EndTraj"]
    fig = plot_error_bars(labels, res["error_m"] + [res["end_traj_error_m"]],
                          res["error_std_m"] + [res["end_traj_error_std_m"]],
                          xlabel="speed rate (duration scale)",
                          ylabel="final end-effector error [m]",
                          title="E5 (Fig. 17b): plate handovers, first 25 % observed")
    f2 = save_figure(fig, out / "e5_error.png")
    fig = plot_error_bars(labels, res["correct_task_prob"] + [res["end_traj_correct_task_prob"]],
                          res["correct_task_prob_std"] + [end_traj_prob_std],
                          xlabel="speed rate (duration scale)",
                          ylabel="p(correct task)", title="E5 (Fig. 17c): task recognition")
    f3 = save_figure(fig, out / "e5_recognition.png")
    f1 = save_figure(_e5_observation_figure(obs_example, rates, demos), out / "e5_observations.png")
    return [f1.name, f2.name, f3.name]


def first_idx(demo: Demonstrations, fraction: float) -> int:
    """Number of samples of a demo within the first ``fraction`` of its duration.

    Args:
        demo: :class:`Demonstrations` holding one demo.
        fraction: fraction of the duration in [0, 1].

    Returns:
        the count of samples with ``t - t0 <= fraction * (t_end - t0)``.
    """
    t = demo.times[0]
    return int(((t - t[0]) <= fraction * (t[-1] - t[0]) + 1e-12).sum())


def _e5_observation_figure(example, rates, demos):
    plt = pyplot()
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
