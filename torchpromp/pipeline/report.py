"""The checkpoint report of ``evaluate.py ckpt_path=...``: :func:`evaluate_model` writes
``results.json``, ``results.md`` (:func:`results_markdown`) and figures."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import torch

from torchpromp.core.linalg import cholesky
from torchpromp.core.mixture import e_step
from torchpromp.core.threads import num_threads
from torchpromp.data.atomic import atomic_write_text
from torchpromp.data.demonstrations import Demonstrations
from torchpromp.model.interaction import InteractionProMP
from torchpromp.pipeline.config_schema import EVALUATIONS
from torchpromp.pipeline.crossval import component_labels
from torchpromp.pipeline.live_quality import live_quality
from torchpromp.pipeline.metrics import cartesian_metrics, joint_rms
from torchpromp.pipeline.prediction import observation_indices, predict_inferred
from torchpromp.pipeline.quality import fitted_quality

__all__ = ["COVERAGE_CONCERN", "baseline_concerns", "baselines_markdown", "evaluate_model",
           "results_markdown"]

logger = logging.getLogger(__name__)


def _auto_robot(model, robot):
    if robot is None or robot is False or (isinstance(robot, str) and
                                           robot.lower() in ("none", "null", "")):
        return None
    if robot != "auto":
        if isinstance(robot, str):
            from torchpromp.robotics import load_robot

            robot = load_robot(robot)
        n = len(model.inferred)
        if getattr(robot, "n_joints", n) != n:
            raise ValueError(f"eval.robot / robot: {robot.name!r} has {robot.n_joints} joints "
                             f"but the model infers {n} DoFs; give the robot of these joints "
                             "or robot=None (eval.robot=null)")
        return robot
    names = [model.dof_names[d] for d in model.inferred]
    if len(names) != 7 or not all(n.startswith("robot_q") for n in names):
        return None
    try:
        from torchpromp.robotics import load_robot

        rob = load_robot("kuka_lwr4")
    except ImportError:
        return None
    logger.info("Cartesian error (eq. 23) through the KUKA LWR 4+: the inferred DoFs are "
                "named robot_q1..robot_q7 (eval.robot=null turns it off, eval.robot=<URDF> "
                "names your robot)")
    return rob


def _md_table(rows, header) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _fmt(x) -> str:
    if isinstance(x, float):
        return "nan" if math.isnan(x) else f"{x:.4g}"
    return str(x)


def evaluate_model(model: InteractionProMP, demos: Demonstrations,
                   evaluations=("reconstruction", "recognition", "figures"), out_dir=".",
                   fractions=(1.0, 0.4), robot="auto", n_obs: int | None = None,
                   threads: int | None = None, train_demos: Demonstrations | None = None) -> dict:
    """Evaluate a fitted model on demos; writes ``results.json``, ``results.md`` and PNGs.

    Args:
        model: fitted :class:`InteractionProMP` (e.g. ``InteractionProMP.load(ckpt_path)``).
        demos: evaluation demos (with the model's DoFs).
        evaluations: one name or a sequence of ``"reconstruction"`` (joint RMS of the inferred DoFs predicted
            from the first ``fraction`` of the observed DoFs, and the Cartesian error of
            eq. 23 with a robot), ``"recognition"`` (needs ``demos.labels``: accuracy and
            correct-task probability, components mapped to labels by the majority label of
            the responsibilities of ``demos`` under the model), ``"figures"``
            (``prior_component{k}.png`` per component, ``posterior_example.png``),
            ``"live"`` (:func:`~torchpromp.pipeline.live_quality.live_quality`: the timing
            estimated from time stamps, against the offline prediction).
        out_dir: output folder (created).
        fractions: observed fractions of each demo (at least one, each in (0, 1]).
        robot: ``"auto"`` (the KUKA LWR 4+ when the inferred DoFs are ``robot_q1..7``), a
            robot name / :class:`~torchpromp.robotics.Robot`, or None.
        n_obs: condition on at most ``n_obs`` evenly spaced samples per demo (default all;
            the cost of conditioning grows with the square of the observed entries); the
            baselines' comparison conditions on every observed sample.
        threads: ``torch.set_num_threads`` for the evaluation (restored after); None leaves
            it (see :func:`num_threads`).
        train_demos: the demos the model was fitted on, when ``demos`` are others: the
            database of the nearest-neighbour baseline (None: no such baseline).

    Returns:
        dict (also in ``results.json``): ``{"reconstruction": {fraction: {...}},
        "recognition": {fraction: {...}}, "figures": [paths], "n_demos", "n_components"}``
        (with ``"live"``: ``"live": {fraction: {...}}``, ``live_rms``,
        ``live_coverage_95``) plus the headline scalars of the first fraction: ``rms``
        (joint RMS),
        ``cartesian_error_m`` (with a robot), ``recognition_accuracy`` (with labels),
        ``rms_vs_prior`` and ``rms_vs_nn`` (the conditioned RMS over that of the recognized
        component's prior mean, and of the nearest training demo replayed,
        :func:`~torchpromp.pipeline.quality.fitted_quality`) and ``coverage_95`` (the
        fraction of the true inferred values inside the predictive 95 % band).
    """
    with num_threads(threads):
        return _evaluate_model(model, demos, evaluations, out_dir, fractions, robot, n_obs,
                               train_demos)


def _baselines(q: dict) -> dict:
    """The conditioned prediction against the prior and the nearest neighbour, and the
    coverage of its predictive bands (a :func:`fitted_quality` result), as flat report
    entries."""
    out = {"prior_rms": q["rms_prior"], "conditioned_vs_prior": q["ratio_prior"]}
    if not math.isnan(q["rms_nn"]):
        out.update(nn_rms=q["rms_nn"], conditioned_vs_nn=q["ratio_nn"])
    out.update({f"coverage_{round(100 * a)}": c for a, c in q["coverage"].items()})
    return out


def _evaluate_model(model, demos, evaluations, out_dir, fractions, robot, n_obs,
                    train_demos=None) -> dict:
    evaluations, fractions = _checked_evaluations(model, demos, evaluations, fractions)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    res: dict = {"n_demos": len(demos), "n_components": model.n_components,
                 "fractions": [float(f) for f in fractions]}
    preds = {}
    if "reconstruction" in evaluations or "recognition" in evaluations:
        for f in fractions:
            preds[float(f)] = predict_inferred(model, demos, f, n_obs=n_obs, squeeze=False)
    quality = {}
    if "reconstruction" in evaluations:
        quality = _reconstruction(model, demos, train_demos, preds, robot, res)
    if "recognition" in evaluations:
        _recognition(model, demos, preds, res)
    if "live" in evaluations:
        res["live"] = live_quality(model, demos, fractions)
        first = res["live"][str(float(fractions[0]))]
        res["live_rms"], res["live_coverage_95"] = first["live_rms"], first["live_coverage_95"]
    if "figures" in evaluations:
        res["figures"] = _report_figures(model, demos, fractions, n_obs, quality, out_dir)
    atomic_write_text(out_dir / "results.json", json.dumps(res, indent=2))
    atomic_write_text(out_dir / "results.md", results_markdown(res))
    logger.info("evaluation of %d demos written to %s", len(demos), out_dir)
    return res


def _checked_evaluations(model, demos, evaluations, fractions):
    """``(evaluations, fractions)`` as tuples/lists, or a clear error for bad arguments."""
    if isinstance(evaluations, str):
        evaluations = (evaluations,)            # one evaluation by name
    if not isinstance(demos, Demonstrations):
        raise TypeError(f"evaluate_model: demos must be torchpromp.Demonstrations, got "
                        f"{type(demos).__name__}")
    fractions = [fractions] if isinstance(fractions, (int, float)) else list(fractions)
    if not fractions:
        raise ValueError("evaluate_model: fractions is empty: give at least one observed "
                         "fraction in (0, 1], e.g. (1.0, 0.4)")
    unknown = set(evaluations) - set(EVALUATIONS)
    if unknown:
        raise ValueError(f"unknown evaluations {sorted(unknown)}; choose from "
                         f"{', '.join(EVALUATIONS)}")
    if ("reconstruction" in evaluations or "live" in evaluations) and not model.inferred:
        raise ValueError("evaluate_model: the model has no inferred DoFs (every DoF is "
                         "observed), so there is nothing to reconstruct: evaluate "
                         "evaluations=('recognition',) or fit with fewer observed DoFs")
    return evaluations, fractions


def _reconstruction(model, demos, train_demos, preds, robot, res) -> dict:
    """Fills ``res`` with the reconstruction entries; returns the quality per fraction."""
    rob = _auto_robot(model, robot)
    truths = [y[:, model.inferred] for y in demos.trajectories]
    rec, quality = {}, {}
    for f, p in preds.items():
        r = joint_rms(p.mean, truths)
        entry = {"joint_rms": float(r.mean()), "joint_rms_std": float(r.std(unbiased=False))}
        # per inferred DoF (their units differ: joints, a gripper), the mean of per-demo RMS
        per_dof = torch.stack([(m - t).pow(2).mean(0).sqrt() for m, t in zip(p.mean, truths)])
        entry["rms_per_dof"] = {model.dof_names[d]: float(v)
                                for d, v in zip(model.inferred, per_dof.mean(0))}
        quality[f] = fitted_quality(model, demos, train_demos, f, levels=(0.5, 0.9, 0.95))
        entry.update(_baselines(quality[f]))
        if rob is not None:
            cm = cartesian_metrics(rob, p.mean, truths)
            for k, v in cm.items():
                entry[f"cartesian_{k}_m"] = float(v.mean())
                entry[f"cartesian_{k}_m_std"] = float(v.std(unbiased=False))
        rec[str(f)] = entry
    res["reconstruction"] = rec
    first = rec[str(float(next(iter(preds))))]
    res["rms"] = first["joint_rms"]
    res["rms_vs_prior"] = first["conditioned_vs_prior"]
    if "conditioned_vs_nn" in first:
        res["rms_vs_nn"] = first["conditioned_vs_nn"]
    res["coverage_95"] = first["coverage_95"]
    if "cartesian_mean_m" in first:
        res["cartesian_error_m"] = first["cartesian_mean_m"]
    return quality


def _recognition(model, demos, preds, res) -> None:
    """Fills ``res`` with the recognition entries (None without labels)."""
    if demos.labels is None:
        res["recognition"] = None
        return
    W = model.project(demos)
    chol = cholesky(model.covariances_, what="component covariance")
    ones = torch.ones(1, len(demos), dtype=W.dtype, device=W.device)
    _, lr = e_step(W[None], model.weights_[None], model.means_[None], chol[None], ones)
    lab_map = component_labels(lr, ones, demos.labels)[0].cpu()
    labels = demos.labels
    rec = {"component_labels": lab_map.tolist()}
    for f, p in preds.items():
        pr = p.probs.cpu()
        acc = (lab_map[pr.argmax(-1)] == labels).double().mean()
        corr = torch.stack([pr[i, lab_map == labels[i]].sum() for i in range(len(demos))])
        rec[str(f)] = {"accuracy": float(acc), "correct_prob": float(corr.mean())}
    res["recognition"] = rec
    res["recognition_accuracy"] = rec[str(float(next(iter(preds))))]["accuracy"]


def _report_figures(model, demos, fractions, n_obs, quality, out_dir) -> list:
    """The priors, one conditioned example and the baselines figure; returns the paths."""
    from torchpromp.pipeline.plotting import plot_posterior, plot_prior, save_figure

    figs = []
    for k in range(model.n_components):
        figs.append(str(save_figure(plot_prior(model, components=[k], demos=demos),
                                    out_dir / f"prior_component{k}.png")))
    f = min(fractions) if len(fractions) else 1.0
    y, z = demos.trajectories[0], demos.phases()[0]
    idx = observation_indices(y.shape[0], f, None, n_obs)
    obs = y[idx][:, model.observed]
    post = model.condition(z[idx], obs)
    names = list(model.dof_names)
    fig = plot_posterior(model, post, truth=(z, y), observed=(
        z[idx], obs, [names[d] for d in model.observed]))
    figs.append(str(save_figure(fig, out_dir / "posterior_example.png")))
    if quality:
        figs.append(str(save_figure(_baselines_figure(quality), out_dir / "baselines.png")))
    return figs


def _baselines_figure(quality: dict):
    """Bars of the per-demo RMS (mean +- std over the demos) of the conditioned prediction,
    the prior mean and the nearest neighbour at each observed fraction."""
    from torchpromp.pipeline.plotting import plot_error_bars

    keys = [("rms_conditioned_per_demo", "conditioned"), ("rms_prior_per_demo", "prior mean"),
            ("rms_nn_per_demo", "nearest neighbour")]
    keys = [(k, lab) for k, lab in keys if not any(math.isnan(v) for q in quality.values()
                                                    for v in q[k])]
    fr = list(quality)
    return plot_error_bars([f"{100 * f:g} %" for f in fr],
                           [[float(quality[f][k].mean()) for f in fr] for k, _ in keys],
                           [[float(quality[f][k].std()) for f in fr] for k, _ in keys],
                           labels=[lab for _, lab in keys], xlabel="observed fraction",
                           ylabel="RMS of the inferred DoFs",
                           title="prediction against the baselines (mean +- std over demos)")


def results_markdown(res: dict) -> str:
    """The ``results.md`` report of :func:`evaluate_model`.

    Args:
        res: the dict returned by :func:`evaluate_model`.

    Returns:
        markdown text: reconstruction and recognition tables, figure links.
    """
    parts = [f"# Evaluation ({res['n_demos']} demos, {res['n_components']} components)", ""]
    if res.get("reconstruction"):
        rows = [[f, k, _fmt(v)] for f, e in res["reconstruction"].items() for k, v in e.items()]
        parts += ["## Reconstruction of the inferred DoFs", "",
                  _md_table(rows, ["observed fraction", "metric", "value"]), ""]
        parts += baselines_markdown(res["reconstruction"])
    if "recognition" in res:
        if res["recognition"] is None:
            parts += ["## Recognition", "", "no labels in the evaluation data", ""]
        else:
            rec = res["recognition"]
            rows = [[f, k, _fmt(v)] for f, e in rec.items() if isinstance(e, dict)
                    for k, v in e.items()]
            parts += ["## Recognition", "",
                      f"component -> label map: {rec['component_labels']}", "",
                      _md_table(rows, ["observed fraction", "metric", "value"]), ""]
    if res.get("live"):
        rows = [[f, _fmt(e["offline_rms"]), _fmt(e["live_rms"]), _fmt(e["live_vs_offline"]),
                 _fmt(e["offline_coverage_95"]), _fmt(e["live_coverage_95"]),
                 _fmt(e["alpha_median"]), _fmt(e["alpha_error_median"]), e["at_grid_edge"]]
                for f, e in res["live"].items()]
        n = next(iter(res["live"].values()))["n_obs"]
        parts += ["## Live: the timing estimated from time stamps", "",
                  (f"Each demo's first fraction of observed samples (at most {n}, evenly "
                   "spaced) given with their time stamps only (tp.condition_with_phase), "
                   "the inferred DoFs read at the demo's own time stamps through the "
                   "estimated speed and start; offline: the same samples at the demo's own "
                   "phases."), "",
                  _md_table(rows, ["observed fraction", "offline RMS", "live RMS",
                                   "live / offline", "offline 95 % coverage",
                                   "live 95 % coverage", "median speed factor",
                                   "its median error", "estimates at a grid edge"]),
                  "",
                  ("The speed factor is the recording's duration over the demos' mean "
                   "duration, as estimated; its error is relative to the recording's own "
                   "(known here, not live). The timing posterior is tempered (the model's "
                   "timing_temperature_), so from early samples the estimate stays near the "
                   "demos' speed. An estimate at a grid edge: the samples did not determine "
                   "the speed or start within the grid. The offline RMS here conditions on "
                   "the same samples as the live one; the reconstruction section's on all "
                   "samples of the fraction."), ""]
    if res.get("figures"):
        parts += ["## Figures", ""] + [f"![{Path(p).stem}]({Path(p).name})"
                                       for p in res["figures"]] + [""]
    return "\n".join(parts)


#: a 95 % band that holds less than this of the truth is said to be too narrow
COVERAGE_CONCERN = 0.90


def baseline_concerns(vs_prior: float, vs_nn: float | None, coverage_95: float | None) -> list:
    """What is worth a warning in one evaluation against the baselines: conditioning worse
    than the recognized task's mean, worse than replaying the nearest training demo, or a
    95 % band that holds less than :data:`COVERAGE_CONCERN` of the truth.

    Args:
        vs_prior: RMS of the conditioned prediction over the prior mean's.
        vs_nn: over the nearest neighbour's, or None (no training demos).
        coverage_95: the share of true values inside the 95 % band, or None.

    Returns:
        sentences (markdown emphasis marks the finding; empty: nothing to say).
    """
    out = []
    if vs_prior > 1:
        out.append("**Conditioning predicts worse than the task's mean here**: the "
                   "coupling learned between the observed and the inferred DoFs does not "
                   "hold for these demos (too few demos per task, or a coupling that is "
                   "not there); record more demos per task, or fit with "
                   "`coupling_shrinkage=1.0` to predict each task's mean.")
    if vs_nn is not None and vs_nn > 1:
        out.append("**Replaying the nearest training demo predicts better here**: with few "
                   "demos per task, or when the task is not recognized from this part of "
                   "the movement (see the recognition), the model's mean is further from "
                   "these recordings than one recorded demo; record more demos per task, "
                   "start EM from task labels (`use_labels=true`) when the fit mixes tasks.")
    if coverage_95 is not None and coverage_95 < COVERAGE_CONCERN:
        out.append(f"**The 95 % band is too narrow here** ({100 * coverage_95:.1f} %): these "
                   "recordings vary more than the training demos showed (another person, "
                   "other conditions), or their task was not recognized and the band is the "
                   "wrong task's (`mode=\"mixture\"` gives the band of every task); do not "
                   "plan with it as a 95 % band, record demos that show that variation.")
    return out


def baselines_markdown(reconstruction: dict) -> list:
    """What the baseline entries of :func:`evaluate_model` say, in words: is conditioning
    on the observed DoFs better than the recognized task's mean, and than replaying the
    nearest training demo; do the 95 % bands hold 95 % of the truth
    (:func:`baseline_concerns`).

    Args:
        reconstruction: ``res["reconstruction"]``, ``{fraction: entries}``.

    Returns:
        markdown lines (none without the baseline entries).
    """
    lines = []
    for f, e in reconstruction.items():
        if "conditioned_vs_prior" not in e:
            continue
        r, c = e["conditioned_vs_prior"], e["coverage_95"]
        text = (f"- observed {100 * float(f):g} %: conditioning gives {r:.3g} x the RMS of "
                f"the recognized component's prior mean")
        if "conditioned_vs_nn" in e:
            text += f" and {e['conditioned_vs_nn']:.3g} x that of the nearest training demo"
        text += f"; the predictive 95 % band holds {100 * c:.1f} % of the true values."
        for concern in baseline_concerns(r, e.get("conditioned_vs_nn"), c):
            text += " " + concern
        if e.get("rms_per_dof"):
            text += " RMS per inferred DoF (each in its own units): " + ", ".join(
                f"{name} {v:.3g}" for name, v in e["rms_per_dof"].items()) + "."
        lines.append(text)
    if not lines:
        return []
    return ["## Against the baselines", ""] + lines + [""]
