"""What ``evaluate.py`` does with a composed Hydra config (kept out of the script so it can
be imported and tested).

A checkpoint is scored, by default, on the demos that ``train.py`` held out (the split is in
the training record beside the checkpoint, :mod:`torchpromp.pipeline.provenance`), on the
same data the run trained on unless ``data=...`` says otherwise; ``eval.split=train|val|all``
chooses. ``results.json`` and ``results.md`` record the checkpoint (path, SHA-256), the data
(config, fingerprint), the split, the observed fractions and the observation noise, and say
in words what the numbers mean.
"""

from __future__ import annotations

import logging
from pathlib import Path

from torchpromp.data.atomic import atomic_write_text
from torchpromp.data.validation import dof_difference
from torchpromp.model.interaction import InteractionProMP
from torchpromp.pipeline.progress import progress_switch
from torchpromp.pipeline.provenance import data_fingerprint, file_sha256, read_record, record_path

__all__ = ["check_compatible", "describe_results", "fraction_summary", "load_checkpoint",
           "run_evaluation", "select_split"]

logger = logging.getLogger(__name__)


def load_checkpoint(path) -> InteractionProMP:
    """Load a checkpoint with a clear error for a missing or damaged file.

    Args:
        path: the ``model.pt`` written by ``train.py`` (None: an error with a hint).

    Returns:
        the fitted :class:`InteractionProMP`.
    """
    if path is None:
        raise ValueError("ckpt_path is not set: python evaluate.py ckpt_path=PATH/model.pt "
                         "(or experiment=all for the paper's experiments)")
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"ckpt_path {str(p)!r} does not exist")
    return InteractionProMP.load(p)


def check_compatible(model: InteractionProMP, demos) -> None:
    """Check that the data's DoFs are the checkpoint's (names and order).

    Args:
        model: the loaded model.
        demos: the evaluation :class:`~torchpromp.Demonstrations`.

    Raises:
        ValueError: when the DoF names differ.
    """
    if list(demos.dof_names) != list(model.dof_names):
        inferred = [model.dof_names[d] for d in model.inferred]
        if not any(n in demos.dof_names for n in inferred):
            raise ValueError(
                f"the data has none of the checkpoint's inferred DoFs ({inferred[:3]}...): "
                "evaluation compares the prediction with the true trajectories, so it needs "
                "recordings with them; to predict from observed-only recordings use "
                "model.predict / tp.condition_with_phase in Python")
        raise ValueError(
            f"the data's DoFs do not match the checkpoint's: "
            f"{dof_difference(demos.dof_names, model.dof_names, 'the data', 'the checkpoint')}"
            " (data.columns=[...] loads only the named CSV columns, in the checkpoint's "
            "order; or evaluate with the data the model was trained on, data=...)")


def select_split(demos, record: dict | None, split: str, ckpt_path=None):
    """The evaluation demos of ``split`` under a checkpoint's training record.

    Args:
        demos: all demos of the data set (M).
        record: the training record (:func:`~torchpromp.pipeline.provenance.read_record`)
            or None.
        split: ``"val"`` (the demos held out by ``train.py``), ``"train"`` (the demos it
            fitted) or ``"all"``.
        ckpt_path: the checkpoint, for the messages.

    Returns:
        ``(subset, indices)``: the selected :class:`~torchpromp.Demonstrations` and their
        indices into ``demos``.

    Raises:
        ValueError: an unknown split; ``train``/``val`` without a record, on other data than
            the record's (fingerprints differ), or an empty split.
    """
    if split not in ("val", "train", "all"):
        raise ValueError(f"eval.split must be one of val, train, all; got {split!r}")
    if split == "all":
        return demos, list(range(len(demos)))
    if record is None:
        raise ValueError(f"eval.split={split} needs the training record "
                         f"{str(record_path(ckpt_path)) if ckpt_path else '(*.run.json)'!r} "
                         "that train.py writes next to the checkpoint, and there is none: "
                         "evaluate with eval.split=all data=...")
    if data_fingerprint(demos) != record["data"]["fingerprint"]:
        raise ValueError(f"eval.split={split}: the evaluation data are not the data this "
                         "checkpoint was trained on (their fingerprints differ), so the "
                         "recorded split does not apply: drop data=... to use the training "
                         "data, or evaluate with eval.split=all")
    idx = [int(i) for i in record["split"][split]]
    if not idx:
        raise ValueError(f"eval.split={split}: the training run has no {split} demos "
                         f"(val_fraction={record['split']['val_fraction']}): use "
                         "eval.split=all or eval.split=train")
    return demos[idx], idx


def describe_results(res: dict) -> str:
    """What the numbers of an evaluation mean, in words (the head of ``results.md``).

    Args:
        res: the results dict of :func:`run_evaluation` (with ``checkpoint``, ``data``,
            ``split``, ``noise`` entries).

    Returns:
        markdown text.
    """
    sp, ck, data = res["split"], res["checkpoint"], res["data"]
    n = sp["n_demos"]
    if sp["name"] == "val":
        which = (f"the {n} demos that train.py held out (seed {sp['seed']}, val_fraction "
                 f"{sp['val_fraction']}): the model never saw them, so these are "
                 "generalization errors")
    elif sp["name"] == "train":
        which = (f"the {n} demos the model was fitted on: training errors, optimistic for "
                 "new recordings")
    else:
        n_tr = sp.get("n_train_in_data")
        which = (f"all {n} demos of the data" + (
            f", {n_tr} of which trained the model: optimistic for new recordings"
            if n_tr else ""))
    fr = ", ".join(f"{100 * f:g} %" for f in res["fractions"])
    obs, inf = ", ".join(res["observed_dofs"]), ", ".join(res["inferred_dofs"])
    noise = ", ".join(f"{d}: {v:.3g}" for d, v in zip(res["observed_dofs"],
                                                      res["noise"]["obs_noise"]))
    lines = [
        "## What these numbers are", "",
        f"- checkpoint: `{ck['path']}` (SHA-256 `{ck['sha256'][:16]}...`)",
        f"- data: `{data['config'].get('_target_', '?')}`"
        + (f" `{data['config']['path']}`" if "path" in data["config"] else "")
        + f", {data['n_demos']} demos (fingerprint `{data['fingerprint'][:16]}...`)",
        f"- demos scored: {which}.",
        (f"- each demo's inferred DoFs ({inf}) are predicted as the posterior mean (eq. 19) "
        f"after conditioning (eq. 5, 16) on the first {fr} of its samples of the observed "
        f"DoFs ({obs}), with the model's fitted observation noise variances ({noise}). "
        "The samples are conditioned at each demo's own phase, (t - t_start) / its whole "
        "duration: the offline case, where the recording's duration is known. Live, the "
        "duration is not known yet and the timing must be estimated as well "
        "(tp.condition_with_phase), one more unknown, which usually predicts worse than "
        "these numbers; "
        "eval.evaluations=[reconstruction,recognition,figures,live] scores that case too."),
        ("- `joint_rms`: the root-mean-square error of that prediction against the recorded "
        "values at the demo's own time steps, averaged over the demos (units of the "
        "inferred DoFs, e.g. rad for robot joints); `cartesian_*_m`: the end-effector "
        "distance of eq. (23) in metres, when a robot model applies; `accuracy`: the "
        "fraction of demos whose most probable component maps to their label (the map "
        "comes from the responsibilities of the scored demos; a component holding less "
        "than half a scored demo maps to no label, -1, so a task the scored demos lack "
        "never counts as recognized correctly); `correct_prob`: the mean probability "
        "p(k | observed) given to the components of the demo's own label."),
        ("- `prior_rms`: the same RMS for the prior mean of the recognized component (what "
        "the robot would do without conditioning on the observed DoFs); `nn_rms` (demos "
        "the model did not see: the held-out split, or other data): replaying the inferred DoFs of the training demo whose observed part "
        "is nearest; `conditioned_vs_*`: the ratios (below 1: conditioning helps); "
        "`coverage_50/90/95`: the fraction of true values inside the central 50/90/95 % "
        "predictive band (observation noise included)."), ""]
    return "\n".join(lines)


def _training_demos(record: dict | None, demos, split: str):
    """The demos a checkpoint was fitted on, as the nearest-neighbour baseline's database,
    when the scored demos are others: the held-out split (``"val"``), or other data
    (``"all"`` on data whose fingerprint is not the record's: the training data are rebuilt
    from the record's data config). None where the scored demos include the training demos
    (the neighbour would find each one itself) or the training data cannot be rebuilt."""
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate

    if record is None or not record["split"]["train"]:
        return None
    idx = [int(i) for i in record["split"]["train"]]
    if split == "val":
        return demos[idx]
    if split == "train" or data_fingerprint(demos) == record["data"]["fingerprint"]:
        return None
    try:
        train_data = instantiate(record["data"]["config"])
    except (InstantiationException, OSError, ValueError) as err:  # moved or deleted files
        logger.info("no nearest-neighbour baseline: the training data of the record cannot "
                    "be loaded (%s)", err)
        return None
    if data_fingerprint(train_data) != record["data"]["fingerprint"]:
        logger.info("no nearest-neighbour baseline: the training data of the record have "
                    "changed since training (their fingerprint differs)")
        return None
    return train_data[idx]


def _experiment(cfg, out_dir: Path) -> dict:
    from torchpromp.pipeline.experiments import runner as experiments

    name = str(cfg.experiment_name)
    params = dict(cfg.get("experiment_params") or {})
    quick, reports = bool(cfg.get("quick", False)), bool(cfg.get("reports", False))
    if quick and reports:
        raise ValueError("reports=true with quick=true: quick-mode numbers never go into "
                         "reports/; drop quick=true to regenerate reports/")
    if name.lower() == "all":
        target = Path(cfg.paths.reports_dir) if reports else out_dir
        experiments.run_all(target, quick=quick, progress=bool(cfg.get("progress", True)))
        if not reports:
            logger.info("wrote the report to %s (reports/ is regenerated only with "
                        "reports=true, or make reports)", target)
        return {"out_dir": str(target), "summary": {"report": str(target / "paper.md")},
                "metric": None}
    res = experiments.run_experiment(name, out_dir, quick=quick, **params)
    _write_json(out_dir / "results.json", res)
    summary = {k: v for k, v in res.items() if not isinstance(v, (list, dict))}
    return {"out_dir": str(out_dir), "summary": summary, "metric": None}


def fraction_summary(res: dict) -> dict:
    """What the log says of each observed fraction: the first is the one of the headline
    scalars (``rms``, ``rms_vs_prior``, ...), the others one line each.

    Args:
        res: the result of :func:`~torchpromp.pipeline.report.evaluate_model`.

    Returns:
        ``{"observed fraction": ..., "at observed fraction F": line, ...}`` (empty without
        a reconstruction).
    """
    rec, recog = res.get("reconstruction") or {}, res.get("recognition") or {}
    fractions = res.get("fractions") or []
    if not rec or not fractions:
        return {}
    out = {"observed fraction": f"{fractions[0]:g} (eval.fractions[0]; the rms, coverage "
                                f"and recognition scalars below are for it)"}
    for f in dict.fromkeys(float(f) for f in fractions[1:]):      # each once, in order
        e = rec.get(str(f))
        if e is None or f == float(fractions[0]):
            continue
        parts = [f"rms {e['joint_rms']:.4g}", f"{e['conditioned_vs_prior']:.3g} x prior"]
        if "conditioned_vs_nn" in e:
            parts.append(f"{e['conditioned_vs_nn']:.3g} x nearest neighbour")
        if "coverage_95" in e:
            parts.append(f"95 % band holds {100 * e['coverage_95']:.1f} %")
        if str(float(f)) in recog:
            parts.append(f"recognition {100 * recog[str(float(f))]['accuracy']:.0f} %")
        out[f"at observed fraction {float(f):g}"] = ", ".join(parts)
    return out


def run_evaluation(cfg) -> dict:
    """Run an experiment (``experiment_name`` set by ``experiment=...``) or evaluate
    ``ckpt_path`` on the ``eval.split`` demos of the data.

    Args:
        cfg: the composed ``evaluate`` config (``DictConfig``): ``ckpt_path``, ``data``
            (None: the data the checkpoint was trained on, from its training record),
            ``eval.split``, ``eval.evaluations``, ``eval.fractions``, ``progress``,
            ``quick``/``reports`` (experiments: ``experiment=all`` writes into
            ``paths.reports_dir`` only with ``reports=true``, else into the run folder).

    Returns:
        ``{"out_dir", "summary", "metric"}`` (metric: the joint RMS of a checkpoint
        evaluation, else None).
    """
    with progress_switch(bool(cfg.get("progress", True))):
        return _run_evaluation(cfg)


def _run_evaluation(cfg) -> dict:
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    out_dir = Path(cfg.paths.output_dir)
    if cfg.get("experiment_name"):
        return _experiment(cfg, out_dir)
    ckpt = cfg.ckpt_path
    model = load_checkpoint(ckpt)
    record = read_record(ckpt)
    if cfg.get("data") is None:
        if record is None:
            raise ValueError(f"{str(ckpt)!r} has no training record "
                             f"({str(record_path(ckpt))!r}), so its data are unknown: "
                             "name them, e.g. data=toolbox eval.split=all")
        data_cfg = record["data"]["config"]
    else:
        data_cfg = OmegaConf.to_container(cfg.data, resolve=True)
    all_demos = instantiate(data_cfg)
    check_compatible(model, all_demos)
    split = str(cfg.eval.get("split", "val"))
    demos, idx = select_split(all_demos, record, split, ckpt)
    from torchpromp.pipeline.report import baseline_concerns, evaluate_model, results_markdown

    logger.info("evaluating %s on %d demos (eval.split=%s)", ckpt, len(demos), split)
    train_demos = _training_demos(record, all_demos, split)
    res = evaluate_model(model, demos, evaluations=list(cfg.eval.evaluations),
                         out_dir=out_dir, fractions=tuple(cfg.eval.fractions),
                         threads=cfg.eval.get("threads", 1), train_demos=train_demos,
                         robot=cfg.eval.get("robot", "auto"))
    rsplit = {"name": split, "indices": idx, "n_demos": len(idx)}
    if record is not None:
        rsplit.update(seed=record["split"]["seed"], val_fraction=record["split"]["val_fraction"])
        if split == "all" and data_fingerprint(all_demos) == record["data"]["fingerprint"]:
            rsplit["n_train_in_data"] = len(record["split"]["train"])
    res.update(
        checkpoint={"path": str(Path(ckpt).resolve()), "sha256": file_sha256(ckpt),
                    "record": str(record_path(ckpt)) if record is not None else None},
        data={"config": data_cfg, "n_demos": len(all_demos),
              "fingerprint": data_fingerprint(all_demos)},
        split=rsplit,
        observed_dofs=[model.dof_names[d] for d in model.observed],
        inferred_dofs=[model.dof_names[d] for d in model.inferred],
        noise={"obs_noise": [float(model.obs_noise_[d]) for d in model.observed],
               "meaning": "the fitted observation noise variance of each observed DoF "
                          "(conditioning's default, noise=None)"})
    for f, e in (res.get("reconstruction") or {}).items():       # said in the log as well
        if "conditioned_vs_prior" in e:
            for concern in baseline_concerns(e["conditioned_vs_prior"],
                                             e.get("conditioned_vs_nn"), e.get("coverage_95")):
                logger.warning("observed %g %%: %s", 100 * float(f), concern.replace("**", ""))
    res["meaning"] = describe_results(res)
    _write_json(out_dir / "results.json", res)
    atomic_write_text(out_dir / "results.md", res["meaning"] + "\n" + results_markdown(res))
    summary = {k: v for k, v in res.items() if not isinstance(v, (list, dict))
               and k != "meaning"}
    summary["split"] = f"{split} ({len(idx)} demos)"
    _log_tensorboard(out_dir, {k: v for k, v in summary.items() if k != "split"})
    per_fraction = fraction_summary(res)
    head = {k: per_fraction.pop(k) for k in list(per_fraction)[:1]}
    summary = {**head, **summary, **per_fraction}
    return {"out_dir": str(out_dir), "summary": summary,
            "metric": summary.get("rms") if isinstance(summary.get("rms"), float) else None}


def _write_json(path: Path, obj) -> None:
    import json

    atomic_write_text(path, json.dumps(obj, indent=2, default=float))


def _log_tensorboard(out_dir: Path, summary: dict) -> None:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is an optional extra
        return
    w = SummaryWriter(str(out_dir / "tensorboard"))
    for k, v in summary.items():
        if isinstance(v, (int, float)):
            w.add_scalar(f"eval/{k}", v)
    w.close()
