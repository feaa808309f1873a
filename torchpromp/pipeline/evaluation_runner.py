"""What ``evaluate.py`` does with a composed Hydra config (kept out of the script so it can
be imported and tested)."""

from __future__ import annotations

from pathlib import Path

from torchpromp.model.interaction import InteractionProMP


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
        raise ValueError(
            f"the data's DoFs {list(demos.dof_names)} do not match the checkpoint's "
            f"{list(model.dof_names)}: evaluate with the data the model was trained on "
            "(data=...)")


def run_evaluation(cfg) -> dict:
    """Run an experiment (``experiment_name`` set by ``experiment=...``) or evaluate
    ``ckpt_path`` on ``data``.

    Args:
        cfg: the composed ``evaluate`` config (``DictConfig``).

    Returns:
        ``{"out_dir", "summary", "metric"}`` (metric: the joint RMS of a checkpoint
        evaluation, else None).
    """
    from hydra.utils import instantiate

    out_dir = Path(cfg.paths.output_dir)
    name = cfg.get("experiment_name")
    if name:
        from torchpromp.pipeline.experiments import runner as experiments

        params = dict(cfg.get("experiment_params") or {})
        quick = bool(cfg.get("quick", False))
        if str(name).lower() == "all":
            reports = Path(cfg.paths.reports_dir)
            res = experiments.run_all(reports, quick=quick)
            return {"out_dir": str(reports), "summary": {"report": str(reports / "paper.md")},
                    "metric": None}
        res = experiments.run_experiment(name, out_dir, quick=quick, **params)
        _write_json(out_dir / "results.json", res)
        summary = {k: v for k, v in res.items() if not isinstance(v, (list, dict))}
        return {"out_dir": str(out_dir), "summary": summary, "metric": None}
    model = load_checkpoint(cfg.ckpt_path)
    demos = instantiate(cfg.data)
    check_compatible(model, demos)
    from torchpromp.pipeline.report import evaluate_model

    res = evaluate_model(model, demos, evaluations=list(cfg.eval.evaluations),
                         out_dir=out_dir, fractions=tuple(cfg.eval.fractions),
                         threads=cfg.eval.get("threads", 1))
    summary = {k: v for k, v in res.items() if not isinstance(v, (list, dict))}
    _log_tensorboard(out_dir, summary)
    return {"out_dir": str(out_dir), "summary": summary,
            "metric": summary.get("rms") if isinstance(summary.get("rms"), float) else None}


def _write_json(path: Path, obj) -> None:
    import json

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=float))
    tmp.replace(path)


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
