"""The paper's experiments (Maeda et al. 2017, Sects. 3.4-5.3 and the Appendix) on the
simulated scenarios of :mod:`torchpromp.sim`, one module each:

* :mod:`.e1_reaching` (Sect. 4.2, Fig. 6-7), :mod:`.e2_toolbox` (Sect. 4.3, Fig. 10-11),
  :mod:`.e3_nearest_neighbor` (Sect. 4.4, Fig. 13c), :mod:`.e4_pole` (Sect. 4.5,
  Fig. 15-16), :mod:`.e5_speed` (Sect. 5.1, Fig. 17);
* :mod:`.e6_sparse` (Fig. 4-5, ProMP vs Interaction DMP), :mod:`.e7_pi2` (Sect. 5.2,
  Fig. 18-19), :mod:`.e8_inverse_dynamics` (Sect. 5.3, Fig. 20), :mod:`.e9_alignment`
  (Appendix, Fig. 21), :mod:`.e10_phase` (E5 with phase estimation);
* shared helpers and the common protocol in :mod:`.common`.

Each experiment ``eN_name(out_dir, quick=False, **kw) -> dict`` returns JSON-serializable
results and writes its PNG figure(s) into ``out_dir``; ``quick=True`` shrinks the data and
the model for tests (seconds). :func:`run_experiment` dispatches by name ("E1".."E10" or
"e2_toolbox"), :func:`run_all` runs all of them and writes ``paper.md`` / ``paper.json``.
"""

from __future__ import annotations

import json
import logging
import time

from torchpromp.core.threads import num_threads
from torchpromp.data.atomic import atomic_write_text
from torchpromp.pipeline.experiments.common import N_OBS, output_dir
from torchpromp.pipeline.experiments.e1_reaching import e1_reaching
from torchpromp.pipeline.experiments.e2_toolbox import (
    SELECTION_TOLERANCE,
    e2_toolbox,
)
from torchpromp.pipeline.experiments.e3_nearest_neighbor import e3_nearest_neighbor
from torchpromp.pipeline.experiments.e4_pole import e4_pole
from torchpromp.pipeline.experiments.e5_speed import e5_speed, first_idx
from torchpromp.pipeline.experiments.e6_sparse import e6_sparse
from torchpromp.pipeline.experiments.e7_pi2 import e7_pi2
from torchpromp.pipeline.experiments.e8_inverse_dynamics import e8_inverse_dynamics
from torchpromp.pipeline.experiments.e9_alignment import e9_alignment
from torchpromp.pipeline.experiments.e10_phase import e10_phase
from torchpromp.pipeline.progress import progress_bar

__all__ = [
    "EXPERIMENTS",
    "N_OBS",
    "PAPER_CONTEXT",
    "SELECTION_TOLERANCE",
    "e1_reaching",
    "e2_toolbox",
    "e3_nearest_neighbor",
    "e4_pole",
    "e5_speed",
    "e6_sparse",
    "e7_pi2",
    "e8_inverse_dynamics",
    "e9_alignment",
    "e10_phase",
    "experiment_key",
    "first_idx",
    "paper_json",
    "paper_markdown",
    "run_all",
    "run_experiment",
    "summary",
]

logger = logging.getLogger(__name__)

EXPERIMENTS = {"E1": e1_reaching, "E2": e2_toolbox, "E3": e3_nearest_neighbor,
               "E4": e4_pole, "E5": e5_speed, "E6": e6_sparse, "E9": e9_alignment,
               "E7": e7_pi2, "E8": e8_inverse_dynamics, "E10": e10_phase}

#: ``key -> (the paper's section and figures, the question, the paper's result)`` of each
#: experiment (the first columns of ``reports/paper.md``)
PAPER_CONTEXT = {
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
    "E6": ("Sect. 3.4, Fig. 4/5",
           "ProMP vs DMP: 4 sparse observations; joint RMS vs noise (first 40 % observed)",
           "DMP impractical with sparse observations; ProMP error < half of DMP's"),
    "E9": ("Appendix, Fig. 21", "smooth time alignment vs DTW on warped demos",
           "DTW loses parts of the trajectory; the smooth warp is continuous"),
    "E7": ("Sect. 5.2, Fig. 18/19",
           "via-point avoidance; PI^2 cost vs iteration (prior mean, posterior, straight line)",
           "the posterior halves the initial cost; 6 vs 13 iterations to converge"),
    "E8": ("Sect. 5.3, Fig. 20",
           "planar arm, unseen target: tracking error, PD alone vs PD + predicted torques",
           "0.153 m -> 0.008 m"),
    "E10": ("beyond Sect. 5.1, Fig. 17",
            "E5 with phase (speed, start time) estimation from the time stamps",
            ("none (the paper's stated limitation); target: error at x0.75 and x1.25 "
             "within 1.5x of x1, p(correct) >= 90 %")),
}


def experiment_key(name: str) -> str:
    """The key ``"E1"``.. of an experiment given by key, function name or prefix.

    Args:
        name: ``"E2"``, ``"e2"``, ``"e2_toolbox"`` (case-insensitive).

    Returns:
        the key in :data:`EXPERIMENTS`; ``ValueError`` listing the choices otherwise.
    """
    key = str(name).strip().upper()
    if key in EXPERIMENTS:
        return key
    for k, f in EXPERIMENTS.items():
        if key == f.__name__.upper() or key.split("_")[0] == k:
            return k
    raise ValueError(f"unknown experiment {name!r}; choose from "
                     f"{list(EXPERIMENTS)} or {[f.__name__ for f in EXPERIMENTS.values()]}")


def run_experiment(name: str, out_dir="reports", quick: bool = False, **kw) -> dict:
    """Run one experiment by name.

    Args:
        name: "E1".."E5" (case-insensitive) or a function name such as "e2_toolbox".
        out_dir: folder of the figures (created).
        quick: small data and models (seconds, for tests).
        **kw: further arguments of the experiment function.

    Returns:
        its result dict with ``seconds`` (wall time) added.
    """
    key = experiment_key(name)
    t0 = time.perf_counter()
    logger.info("running %s (%s)%s", key, EXPERIMENTS[key].__name__, " quick" if quick else "")
    res = EXPERIMENTS[key](out_dir, quick=quick, **kw)
    res["seconds"] = time.perf_counter() - t0
    logger.info("%s done in %.1f s", key, res["seconds"])
    return res


def summary(key: str, r: dict) -> str:
    """One line of the "ours" column of ``paper.md`` for experiment ``key``.

    Args:
        key: the experiment key.
        r: its result dict.

    Returns:
        the text ("" for an unknown key).
    """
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
    if key == "E6":
        rm = ", ".join(f"{s:g}: {p:.3f} / {d:.3f} / {g:.3f}" for s, p, d, g in zip(
            r["noise_levels"], r["promp_rms"], r["dmp_rms"], r["dmp_diag_rms"]))
        return (f"joint RMS [rad] ProMP / DMP / DMP (independent accelerations) by noise "
                f"std [m]: {rm}; {r['n_sparse']} sparse observations: ProMP "
                f"{r['sparse_promp_rms']:.3f}, DMP {r['sparse_dmp_rms']:.3f} (prior "
                f"{r['prior_rms']:.3f})")
    if key == "E9":
        s, d = r["smooth"], r["dtw"]
        return (f"cost (eq. 25) smooth {s['cost']:.4f} vs DTW {d['cost']:.4f}; max warp "
                f"curvature {s['max_warp_curvature']:.3f} vs {d['max_warp_curvature']:.1f}; "
                f"repeated steps {100 * s['repeated_fraction']:.1f} % vs "
                f"{100 * d['repeated_fraction']:.1f} %; largest step / reference's "
                f"{s['max_step_ratio']:.2f} vs {d['max_step_ratio']:.2f}; warp error "
                f"{s['warp_error_samples']:.2f} vs {d['warp_error_samples']:.2f} samples")
    if key == "E7":
        c, it = r["initial_cost"], r["iterations_to_converge"]
        return (f"initial cost prior {c['prior']:.2f}, posterior {c['posterior']:.2f} "
                f"(ratio {r['posterior_to_prior_initial_ratio']:.2f}), straight line "
                f"{c['straight_line']:.1f}; iterations to converge: prior {it['prior']}, "
                f"posterior {it['posterior']}, straight line {it['straight_line']}")
    if key == "E8":
        return (f"PD alone {r['pd_error_m']:.3f} m -> PD + predicted torques "
                f"{r['pd_torque_error_m']:.3f} m (ideal torques "
                f"{r['ideal_torque_error_m']:.1e} m)")
    if key == "E10":
        es = ", ".join(f"{s:g}: {cm(e)} / p={p:.2f} (E5 {cm(e5)} / p={p5:.2f})"
                       for s, e, p, e5, p5 in zip(r["speed_factors"], r["error_m"],
                                                  r["correct_task_prob"], r["e5_error_m"],
                                                  r["e5_correct_task_prob"]))
        return (f"rate: error / p(correct) with estimation (without): {es}; target met: "
                f"{r.get('target_met')}")
    return ""


def paper_json(results: dict) -> dict:
    """The ``paper.json`` content: each experiment's headline fields, the rest under
    ``details``.

    Args:
        results: ``{key: result dict}``.

    Returns:
        a JSON-serializable dict.
    """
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
        "E6": ["noise_levels", "promp_rms", "promp_rms_std", "dmp_rms", "dmp_rms_std",
               "dmp_diag_rms", "dmp_diag_rms_std", "promp_over_dmp", "sparse_promp_rms",
               "sparse_dmp_rms", "sparse_dmp_diag_rms", "prior_rms",
               "paper_promp_over_dmp_max"],
        "E9": ["methods", "smooth", "dtw", "true_max_warp_curvature"],
        "E7": ["cost_by_iteration", "initial_cost", "final_cost", "iterations_to_converge",
               "posterior_to_prior_initial_ratio", "paper_posterior_to_prior_initial_ratio",
               "paper_iterations_to_converge"],
        "E8": ["pd_error_m", "pd_torque_error_m", "ideal_torque_error_m", "paper_pd_error_m",
               "paper_pd_torque_error_m"],
        "E10": ["speed_factors", "error_m", "error_std_m", "correct_task_prob",
                "recognition_rate", "e5_error_m", "e5_correct_task_prob",
                "e5_recognition_rate", "alpha_rel_error", "error_ratio_to_rate_1",
                "target_met"],
    }
    out = {}
    for k, r in results.items():
        out[k] = {f: r[f] for f in keep.get(k, []) if f in r}
        out[k]["details"] = {f: v for f, v in r.items() if f not in out[k]}
    return out


def run_all(out_dir="reports", quick: bool = False, threads: int | None = 1,
            experiments=("E1", "E2", "E3", "E4", "E5", "E6", "E7", "E8", "E9", "E10"),
            progress: bool = True) -> dict:
    """Run the experiments (default all, E1-E10) and write ``paper.md`` and ``paper.json`` (and every figure) to ``out_dir``.

    Args:
        out_dir: the report folder (created).
        quick: small data and models (seconds, for tests).
        threads: ``torch.set_num_threads`` during the run (restored after); 1 is fastest
            for these many small ops on a small machine. None leaves it.
        experiments: the experiments to run, by name (see :func:`run_experiment`).
        progress: show a progress bar over the experiments (see
            :mod:`torchpromp.pipeline.progress`).

    Returns:
        ``{"E1": {...}, ..., "total_seconds": float}``.
    """
    out = output_dir(out_dir)
    t0 = time.perf_counter()
    results = {}
    keys = [experiment_key(name) for name in experiments]
    with num_threads(threads), progress_bar(len(keys), "experiments", enabled=progress,
                                            unit="exp") as bar:
        for key in keys:
            bar.set_postfix_str(key)
            results[key] = run_experiment(key, out, quick=quick)
            bar.update(1)
    total = time.perf_counter() - t0
    logger.info("paper experiments %s done in %.1f s", ", ".join(keys), total)
    paper = paper_json(results)
    paper["total_seconds"] = total
    paper["quick"] = bool(quick)
    atomic_write_text(out / "paper.json", json.dumps(paper, indent=2))
    atomic_write_text(out / "paper.md", paper_markdown(results, total, quick))
    logger.info("wrote %s and %s", out / "paper.md", out / "paper.json")
    results["total_seconds"] = total
    return results


def paper_markdown(results: dict, total: float, quick: bool) -> str:
    """The ``paper.md`` table: paper's result beside ours, with the figures.

    Args:
        results: ``{key: result dict}``.
        total: wall time in seconds.
        quick: whether the results are of the quick mode.

    Returns:
        the markdown text.
    """
    lines = ["# Paper experiments (simulated KUKA LWR 4+ scenarios)", "",
             ("Maeda et al., Autonomous Robots 2017. Our numbers come from the synthetic "
             "scenarios of `torchpromp.sim` (not the paper's recordings): compare trends, "
             "not digits. Generated by `torchpromp.experiments.run_all`"
             f"{' (quick mode)' if quick else ''} in {total:.0f} s."), "",
             "| id | paper | question | paper's result | ours | our figure |",
             "|---|---|---|---|---|---|"]
    for key, r in results.items():
        sect, q, paper = PAPER_CONTEXT[key]
        figs = " ".join(f"![{key}]({f})" for f in r.get("figures", []))
        lines.append(f"| {key} | {sect} | {q} | {paper} | {summary(key, r)} | {figs} |")
    lines += ["", ("Protocols: see the docstrings of `torchpromp.experiments` (seeds fixed; "
              "model defaults; whole-trajectory conditioning on at most "
              f"{N_OBS} evenly spaced human samples)."), ""]
    return "\n".join(lines)
