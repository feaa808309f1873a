"""E10 -- beyond Sect. 5.1, Fig. 17: E5's speed changes with phase (speed) estimation."""

from __future__ import annotations

import tempfile

import numpy as np
import torch

from torchpromp import sim
from torchpromp.core.phase import SPEED_PRIOR_FLOOR
from torchpromp.model.phase_estimation import condition_with_phase, estimate_phase
from torchpromp.pipeline.experiments.common import kuka_lwr4, mean_std, output_dir
from torchpromp.pipeline.experiments.e5_speed import e5_speed, first_idx, loocv_fits
from torchpromp.pipeline.plotting import plot_error_bars, save_figure
from torchpromp.robotics import cartesian_error

__all__ = ["ambiguity", "e10_phase"]

#: E10's targets: error at rates 0.75 and 1.25 within this factor of the rate-1 error ...
ERROR_RATIO_TARGET = 1.5
#: ... and recognition (p(correct task)) at least this
RECOGNITION_TARGET = 0.9


def e10_phase(out_dir="reports", quick: bool = False, seed: int = 0, n_components: int = 3,
              speed_factors=(0.75, 1.0, 1.25, 1.5), n_observations: int = 10,
              observed_fraction: float = 0.25, estimate_offset: bool = True,
              speed_prior_std="auto", speed_prior_floor: float = SPEED_PRIOR_FLOOR,
              **model_kwargs) -> dict:
    """E5 (Fig. 17) repeated with phase estimation: speed factor and start time unknown.

    E5's protocol (:func:`~torchpromp.pipeline.experiments.e5_speed.e5_speed`: the same
    LOOCV mixture, re-timed left-out demos, the same ``n_observations`` random samples in
    the first ``observed_fraction`` of the re-timed human trajectory, errors of the final
    flange position, correct-task probability over the plate handovers), except that the
    phases are not attributed with the nominal duration and a known start: the speed factor
    ``alpha`` and the start time ``t0`` are estimated from the samples' time stamps
    (:func:`~torchpromp.model.phase_estimation.estimate_phase`, default grids: alpha in
    [0.5, 2], t0 within ``[-0.5, 0.5] * duration_`` of the first sample, refined; the
    speed prior learned from the fold's training durations with a 5 % broad floor;
    ``p(k | y*)`` marginalized over the timing), and the model is conditioned at
    ``clip((t - t0) / (alpha * duration_), 0, 1)`` of the most probable component's
    timing (:func:`~torchpromp.model.phase_estimation.condition_with_phase`). E5 itself is
    run on the same data for the side-by-side numbers (``e5_*`` fields).

    Args:
        out_dir: folder of the figures (created).
        quick: small data and model (seconds, for tests).
        seed: data seed and seed of the random observation samples (as E5).
        n_components: K of the mixture.
        speed_factors: the rates r (duration scale of the human motion).
        n_observations: random samples observed per test demo.
        observed_fraction: the observed initial fraction of the (re-timed) duration.
        estimate_offset: estimate the start time (default); False: known, as in E5.
        speed_prior_std: the speed prior's spread: ``"auto"`` (the std of the fold's log
            training durations), None (flat, the estimator before the learned prior) or a
            number.
        speed_prior_floor: the weight of the prior's broad part.
        **model_kwargs: other :class:`~torchpromp.InteractionProMP` arguments.

    Returns:
        E5's fields ``speed_factors``, ``error_m``, ``error_std_m``, ``correct_task_prob``,
        ``correct_task_prob_std``, ``recognition_rate`` (per rate, plate handovers),
        ``*_all_tasks``; the estimates ``alpha_rel_error`` (mean ``|alpha / true - 1|``,
        true = ``r * duration_i / duration_``), ``alpha_bias`` (signed mean), ``t0_abs_error_s``,
        ``alpha_std``; the speed/task ambiguity (plate handovers, :func:`ambiguity`):
        ``true_timing_correct_task_prob`` (recognition at the true timing),
        ``flat_prior_correct_task_prob`` (the data's evidence alone) and
        ``flat_prior_rival_alpha_ratio`` (median speed of the best wrong-task explanation
        over the true speed); E5's
        numbers without estimation ``e5_error_m``, ``e5_correct_task_prob``,
        ``e5_recognition_rate``; ``error_ratio_to_rate_1`` and ``target_met``. Figures
        ``e10_error.png``, ``e10_recognition.png``.
    """
    out = output_dir(out_dir)
    demos, fits, lab_map = loocv_fits(seed, quick, n_components, model_kwargs)
    rates = [float(r) for r in speed_factors]
    rows = _fold_rows(demos, fits, lab_map, rates, seed, n_observations, observed_fraction,
                      estimate_offset, speed_prior_std, speed_prior_floor)
    with tempfile.TemporaryDirectory() as tmp:      # E5's figures are not E10's
        e5 = e5_speed(tmp, quick=quick, seed=seed, n_components=n_components,
                      speed_factors=rates, n_observations=n_observations,
                      observed_fraction=observed_fraction, **model_kwargs)
    config = {"estimate_offset": bool(estimate_offset), "speed_prior_std": speed_prior_std,
              "speed_prior_floor": speed_prior_floor, "n_components": n_components}
    res = _summary(demos, rows, rates, e5, config, n_observations, observed_fraction)
    res["figures"] = _figures(res, e5, rates, out)
    return res


def _fold_rows(demos, fits, lab_map, rates, seed, n_observations, observed_fraction,
               estimate_offset, speed_prior_std, speed_prior_floor) -> dict:
    """E10's per-fold, per-rate measurements (lists over rates of lists over folds)."""
    keys = ("q_end", "p_ok", "hit", "a_err", "a_bias", "t_err", "a_std",
            "p_true", "p_flat", "rival")    # p_true, p_flat, rival: plate demos only
    rows = {key: [[] for _ in rates] for key in keys}
    one = torch.ones(1, dtype=torch.float64)
    for i in range(len(demos)):
        model, test = fits.models[i], demos[i]
        dur = float(model.duration_)
        # E5's samples: the same seeded draw among the first observed_fraction of samples
        rng = np.random.default_rng([seed, i])
        n_first = first_idx(test, observed_fraction)
        pick = torch.as_tensor(np.sort(rng.choice(n_first, size=min(n_observations, n_first),
                                                  replace=False)))
        true = int(demos.labels[i])
        for k, r in enumerate(rates):
            s = sim.time_scale(test, 1.0 / r)
            t = s.times[0]
            values = s.trajectories[0][pick][:, model.observed]
            post = condition_with_phase(
                model, t[pick], values, offsets=None if estimate_offset else [float(t[0])],
                speed_prior_std=speed_prior_std, speed_prior_floor=speed_prior_floor)
            est = post.phase_estimate
            truth = r * float(test.durations[0]) / dur
            rows["a_err"][k].append(abs(est.alpha / truth - 1))
            rows["a_bias"][k].append(est.alpha / truth - 1)
            if true == 0:
                ambiguity(model, t[pick], values, truth, float(t[0]), lab_map[i] == true,
                          rows["p_true"][k], rows["p_flat"][k], rows["rival"][k])
            rows["t_err"][k].append(abs(est.t0 - float(t[0])))
            rows["a_std"][k].append(est.alpha_std)
            rows["q_end"][k].append(post.trajectory(one, model.inferred).mean[-1])  # comp. C
            rows["p_ok"][k].append(float(post.probs.cpu()[lab_map[i] == true].sum()))
            rows["hit"][k].append(float(lab_map[i][est.component] == true))
    return rows


def _summary(demos, rows, rates, e5, config, n_observations, observed_fraction) -> dict:
    """E10's fields from :func:`_fold_rows` (errors: eq. 23 at the final flange position)."""
    robot = kuka_lwr4()
    truth_end = robot(torch.stack([y[-1, demos.inferred] for y in demos.trajectories]))
    err = [cartesian_error(robot(torch.stack(q)), truth_end).numpy() for q in rows["q_end"]]
    plate = (demos.labels == 0).numpy()
    every = np.ones(len(demos), dtype=bool)

    def stat(x, sel):
        return [mean_std(np.asarray(v)[sel]) for v in x]

    def means(key):
        return [float(np.mean(v)) for v in rows[key]]

    e, p = stat(err, plate), stat(rows["p_ok"], plate)
    res = {"speed_factors": rates, "error_m": [v[0] for v in e],
           "error_std_m": [v[1] for v in e], "correct_task_prob": [v[0] for v in p],
           "correct_task_prob_std": [v[1] for v in p],
           "recognition_rate": [float(np.mean(np.asarray(h)[plate])) for h in rows["hit"]],
           "error_m_all_tasks": [v[0] for v in stat(err, every)],
           "correct_task_prob_all_tasks": [v[0] for v in stat(rows["p_ok"], every)],
           "alpha_rel_error": means("a_err"),
           "alpha_rel_error_max": [float(np.max(v)) for v in rows["a_err"]],
           "t0_abs_error_s": means("t_err"), "alpha_std": means("a_std"),
           "alpha_bias": means("a_bias"),
           "true_timing_correct_task_prob": means("p_true"),
           "flat_prior_correct_task_prob": means("p_flat"),
           "flat_prior_rival_alpha_ratio": [float(np.median(v)) if v else float("nan")
                                            for v in rows["rival"]],
           "e5_error_m": e5["error_m"], "e5_error_std_m": e5["error_std_m"],
           "e5_correct_task_prob": e5["correct_task_prob"],
           "e5_recognition_rate": e5["recognition_rate"], **config,
           "n_test_demos": int(plate.sum()), "n_observations": n_observations,
           "observed_fraction": observed_fraction,
           "error_at": "end of the robot trajectory (final flange position)",
           "target": f"error at 0.75 and 1.25 within {ERROR_RATIO_TARGET}x of rate 1, "
                     f"p(correct) >= {RECOGNITION_TARGET}"}
    if 1.0 in rates:
        base = res["error_m"][rates.index(1.0)]
        res["error_ratio_to_rate_1"] = [v / base for v in res["error_m"]]
        checks = [rates.index(r) for r in (0.75, 1.25) if r in rates]
        res["target_met"] = bool(all(res["error_ratio_to_rate_1"][j] <= ERROR_RATIO_TARGET
                                     and res["correct_task_prob"][j] >= RECOGNITION_TARGET
                                     for j in checks))
    return res


def _figures(res, e5, rates, out) -> list:
    """E10's two figures beside E5's numbers; returns their file names."""
    labels = [f"{r:g}" for r in rates]
    fig = plot_error_bars(labels, [res["e5_error_m"], res["error_m"]],
                          [res["e5_error_std_m"], res["error_std_m"]],
                          labels=["E5: nominal phase", "E10: estimated phase"],
                          xlabel="speed rate (duration scale)",
                          ylabel="final end-effector error [m]",
                          title="E10: plate handovers, first 25 % observed")
    f1 = save_figure(fig, out / "e10_error.png")
    fig = plot_error_bars(labels, [res["e5_correct_task_prob"], res["correct_task_prob"]],
                          [e5["correct_task_prob_std"], res["correct_task_prob_std"]],
                          labels=["E5: nominal phase", "E10: estimated phase"],
                          xlabel="speed rate (duration scale)", ylabel="p(correct task)",
                          title="E10: task recognition with phase estimation")
    f2 = save_figure(fig, out / "e10_recognition.png")
    return [f1.name, f2.name]


def ambiguity(model, times, values, alpha, t0, correct, p_true, p_flat, rival) -> None:
    """The speed/task ambiguity of one query (appends to the three lists).

    Args:
        model: the fold's fitted model.
        times: ``(n,)`` observation times [s].
        values: ``(n, P)`` observed positions.
        alpha: the true speed factor (``rate * duration_i / duration_``).
        t0: the true start time [s].
        correct: ``(K,)`` bool, the components of the true task.
        p_true: receives ``p(correct task | y*)`` at the true timing (a perfect timing
            estimate: the upper bound of any estimator).
        p_flat: receives ``p(correct task | y*)`` with a flat speed prior (the evidence of
            the data alone, timing marginalized).
        rival: receives (flat prior) the MAP speed of the most probable wrong-task
            component divided by the true speed.
    """
    est = estimate_phase(model, times, values, speed_factors=[alpha], offsets=[t0],
                         refine=False)
    p_true.append(float(est.component_probs.cpu()[correct].sum()))
    est = estimate_phase(model, times, values, refine=False, speed_prior_std=None)
    pr = est.component_probs.cpu()
    p_flat.append(float(pr[correct].sum()))
    if bool((~correct).any()):
        lk = est.component_log_marginal.cpu().masked_fill(correct, -np.inf)
        rival.append(float(est.component_alpha[int(lk.argmax())]) / alpha)
