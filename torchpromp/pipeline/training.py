"""EM training under Lightning Fabric: devices, DDP sharding, TensorBoard logging, checkpoints.

EM is not gradient descent, so the loop stays ours (:func:`torchpromp.core.em.fit_from`);
Fabric supplies the device, the processes and their ``all_reduce``, the loggers and the
seeding. With ``W`` processes each takes a contiguous shard of the demos, projects it to
weights, and the EM sufficient statistics (counts, first moments, then the *centred* scatter
about the iteration's final means) are summed across processes: the fitted parameters equal
the single-process fit up to floating-point summation order. The k-means++ initialization
runs on every process on the all-gathered weights (M x D*N numbers), so all start alike.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import torch

from torchpromp.core.em import fit_from, initialize
from torchpromp.core.em_result import final_log_resp, pooled_result
from torchpromp.core.exceptions import ConvergenceWarning
from torchpromp.core.phase import duration_log_std
from torchpromp.data.demonstrations import Demonstrations
from torchpromp.data.validation import check_number
from torchpromp.model.interaction import InteractionProMP
from torchpromp.model.odd_recordings import leave_out_odd
from torchpromp.model.partition import record_partition
from torchpromp.pipeline.model_selection import LOOCV_MAX_DEMOS, training_loocv
from torchpromp.pipeline.progress import progress_bar
from torchpromp.pipeline.provenance import data_fingerprint, write_record
from torchpromp.pipeline.run_logging import hparams, log_hyperparams, log_prior_figures

logger = logging.getLogger(__name__)


def shard_bounds(n: int, world: int, rank: int) -> tuple[int, int]:
    """Contiguous shard of demos for one process.

    Args:
        n: number of demos.
        world: number of processes.
        rank: this process's rank.

    Returns:
        ``(start, stop)``: the demos ``[start, stop)`` of ``rank``.
    """
    per = -(-n // world)
    return min(rank * per, n), min((rank + 1) * per, n)


def _gather_weights(fabric, W_local: torch.Tensor, n_total: int, world: int) -> torch.Tensor:
    """All-gather the contiguous shards ``(M_r, d)`` into ``(M, d)`` in demo order."""
    per = -(-n_total // world)
    pad = torch.zeros(per, W_local.shape[1], dtype=W_local.dtype, device=W_local.device)
    pad[:W_local.shape[0]] = W_local
    gathered = fabric.all_gather(pad).reshape(world * per, -1)
    return gathered[:n_total]


def fit(model: InteractionProMP, demos: Demonstrations, fabric=None, log_every: int = 1,
        progress: bool = True, labels=None) -> InteractionProMP:
    """Fit ``model`` on ``demos`` with EM, sharded over the processes of ``fabric``.

    Args:
        model: an unfitted :class:`InteractionProMP` (its hyper-parameters are used).
        demos: all demonstrations (every process passes the same set; each uses its shard).
        fabric: a launched ``lightning_fabric.Fabric`` or None (one process, no logging).
        log_every: log lower bound, mixture weights and responsibility entropy to the
            Fabric loggers every this many EM iterations.
        progress: show a ``tqdm`` bar of the EM iterations on rank 0 (see
            :mod:`torchpromp.pipeline.progress`); it ends at the number of iterations run.
        labels: as :meth:`InteractionProMP.fit`: EM starts from these task labels (True:
            ``demos.labels``) instead of k-means.

    Returns:
        ``model``, fitted, on ``fabric.device``.
    """
    world = fabric.world_size if fabric is not None else 1
    rank = fabric.global_rank if fabric is not None else 0
    try:
        lab, names = model.check_labels(labels, demos)
    except ValueError as exc:
        raise ValueError(f"use_labels: {exc}" + ("" if "no labels" in str(exc) else f" (the "
                         f"{len(demos)} training demos: the validation split may hold every "
                         "demo of a task; lower val_fraction or change seed)")) from None
    demos, lab = leave_out_odd(demos, lab, names, "leave_out")   # as InteractionProMP.fit
    M = len(demos)
    if M < model.n_components:
        raise ValueError(f"model.n_components={model.n_components}: fewer training demos ({M}, "
                         f"the validation split's left out) than components; give <= {M}")
    if M < world:
        raise ValueError(f"{M} demonstrations cannot be sharded over {world} processes")
    if fabric is not None:
        model = model.to(fabric.device)

    def reduce(x):
        return fabric.all_reduce(x, reduce_op="sum") if world > 1 else x

    lo, hi = shard_bounds(M, world, rank)
    shard = demos[list(range(lo, hi))]
    model.dof_names, model.observed = list(demos.dof_names), list(demos.observed)
    W = model.project(shard)
    first = demos[[0]]
    shift = model.data_shift(first, model.project(first))   # the same on every process
    if model.needs_selection():
        # "auto" regularization: every process holds all demos, so each makes the same
        # (deterministic) choice on all of them; the sharded EM below then uses it
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            chooser = InteractionProMP(**model.get_params()).to(W.device).fit(demos,
                                                                             labels=lab)
        model.preset_selection(chooser.selected_values(), chooser.timing_scales())
    shrink = model.shrinkage_factor()
    regs = model.regularizers(reduce(model.data_sums(shard, W, shift)), shift)
    W_all = _gather_weights(fabric, W, M, world) if world > 1 else W
    duration = reduce(shard.durations.sum().to(W)) / M
    # the k-means++ seeding runs identically on every process, on all the weights
    start = initialize(W_all, None, model.n_components, regs.reg, model.generator(),
                       model.n_init, model.initial_guess(), shrink, labels=lab)
    bar = progress_bar(model.max_iter, "EM", enabled=progress, rank=rank, unit="iter")

    def callback(it, lb, weights, log_resp):
        best = int(lb.argmax())
        bar.update(it - bar.n)
        bar.set_postfix_str(f"lower bound {float(lb[best]):.6g}", refresh=False)
        if fabric is None or it % log_every:
            return
        r = log_resp.exp()
        ent = reduce(-(r * log_resp).nan_to_num().sum((-1, -2)))[best] / M
        # + 0.0: an entropy of exactly zero is shown as 0, not -0
        metrics = {"em/lower_bound": float(lb[best]),
                   "em/responsibility_entropy": float(ent) + 0.0}
        metrics.update({f"em/weight_{k}": float(w) for k, w in enumerate(weights[best])})
        fabric.log_dict(metrics, step=it)

    try:
        res = fit_from(start, W, None, regs.reg, max_iter=model.max_iter, tol=model.tol,
                       reduce=reduce, callback=callback, shrink=shrink)
    finally:
        bar.total = bar.n          # end the bar at the iterations actually run
        bar.close()
    # the pooled prior of the fitted mixture, as InteractionProMP.fit applies it
    res = pooled_result(res, torch.full((1,), M, dtype=W.dtype, device=W.device),
                        model.pooling_strength())
    model.set_em_result(res, regs, duration,
                        duration_log_std=duration_log_std(demos.durations))
    resp = final_log_resp(res, W_all[None], torch.ones_like(W_all[None, :, 0]))[0].exp()
    record_partition(model, demos, resp, labels=lab, names=names)
    if rank == 0:
        logger.info("EM: %d iterations, lower bound %.6g, converged: %s", model.n_iter_,
                    model.lower_bound_, model.converged_)
    return model


def load_demonstrations(path) -> Demonstrations:
    """``Demonstrations.load`` with a clear error for a missing file (used by configs).

    Args:
        path: the data file.

    Returns:
        :class:`Demonstrations`.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"data file {str(p)!r} does not exist (data.path in the config)")
    return Demonstrations.load(p)


# --------------------------------------------------------------------------- config runner
def _fit_worker(fabric, model, train, val, cfg_values):
    """Runs in every process: fit (sharded), then on rank 0 save, evaluate and log.

    Returns plain Python values (tensors do not cross the process boundary of spawn). With
    several processes, all of them wait for rank 0 and then leave the process group
    together: a process that exits while its gloo peers still hold connections can abort.
    """
    out = _fit_and_report(fabric, model, train, val, cfg_values)
    if fabric.world_size > 1:
        fabric.barrier()
        if torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()
    return out


def _fit_and_report(fabric, model, train, val, cfg_values):
    fabric.seed_everything(int(cfg_values["seed"]), verbose=False)
    model = fit(model, train, fabric, log_every=cfg_values["log_every"],
                progress=cfg_values["progress"], labels=cfg_values.get("use_labels") or None)
    if fabric.is_global_zero and choice_summary(model):
        logger.info("%s", choice_summary(model))
    if fabric.is_global_zero and model.component_labels_ is not None:
        logger.info("component -> task: %s", dict(enumerate(model.component_labels_)))
    out = {"ckpt_path": cfg_values["ckpt_path"], "record_path": None, "log_dir": None,
           "val_rms": None, "n_val": len(val) if val is not None else 0, "n_train": len(train),
           "lower_bound": model.lower_bound_, "n_iter": model.n_iter_,
           "converged": model.converged_}
    if not fabric.is_global_zero:
        return out
    model.save(cfg_values["ckpt_path"])
    baselines = {}
    if val is not None:
        out["val_rms"] = validation_rms(model, val, cfg_values["val_observed_fraction"])
        baselines = validation_baselines(model, val, train, cfg_values["val_observed_fraction"])
    out["val_baselines"] = baselines
    out["loocv"] = training_loocv(model, train, cfg_values["val_observed_fraction"],
                                  bool(cfg_values.get("loocv")),
                                  cfg_values.get("loocv_max_demos", LOOCV_MAX_DEMOS),
                                  bool(cfg_values.get("use_labels")), cfg_values["progress"])
    final = {"final/lower_bound": model.lower_bound_, "final/n_iter": model.n_iter_}
    if out["val_rms"] is not None:
        final["val/rms"] = out["val_rms"]
        final.update({f"val/{k}": v for k, v in baselines.items()})
    if out["loocv"]:
        final["loocv/rms"] = out["loocv"]["rms"]
    record = dict(cfg_values.get("record") or {})
    loo = out["loocv"] or {}
    record.update(metrics={"val_rms": out["val_rms"], **{f"val_{k}": v for k, v in
                                                         baselines.items()},
                           **{f"loocv_{k}": v for k, v in loo.items()},
                           "lower_bound": model.lower_bound_,
                           "n_iter": model.n_iter_, "converged": model.converged_},
                  ckpt_path=str(Path(cfg_values["ckpt_path"]).resolve()))
    out["record_path"] = str(write_record(cfg_values["ckpt_path"], record))
    if fabric.loggers:
        log_hyperparams(fabric.loggers, hparams(model, record), final, step=model.n_iter_)
        log_prior_figures(model, fabric, step=model.n_iter_)
        for lg in fabric.loggers:
            lg.finalize("success")
        out["log_dir"] = fabric.loggers[0].log_dir
    return out


def _check_devices(accelerator: str, devices) -> None:
    import os

    if isinstance(devices, str) or devices is None:
        return
    n = len(devices) if isinstance(devices, (list, tuple)) else int(devices)
    if accelerator in ("cuda", "gpu"):
        avail = torch.cuda.device_count()
        if n > avail:
            raise ValueError(f"trainer.devices={n} but only {avail} CUDA device(s) are available")
    elif accelerator == "cpu":
        avail = os.cpu_count() or 1
        if n > avail:
            raise ValueError(f"trainer.devices={n} processes but this machine has only {avail} "
                             "CPU core(s); use trainer.devices<=" + str(avail))


def split_demos(demos: Demonstrations, val_fraction: float, seed: int):
    """Seeded split into training and validation demos.

    Args:
        demos: M demonstrations.
        val_fraction: fraction of the demos held out (rounded to a count).
        seed: seed of the permutation.

    Returns:
        ``(train, val)``; ``val`` is None when no demo is held out.
    """
    train_idx, val_idx = split_indices(len(demos), val_fraction, seed)
    if not val_idx:
        return demos, None
    return demos[train_idx], demos[val_idx]


def split_indices(n_demos: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """The demo indices of :func:`split_demos` (recorded next to the checkpoint).

    Args:
        n_demos: M, the number of demos.
        val_fraction: fraction of the demos held out (rounded to a count).
        seed: seed of the permutation.

    Returns:
        ``(train, val)``: sorted index lists partitioning ``range(M)``.

    Raises:
        ValueError: ``val_fraction`` outside [0, 1), or holding out every demo.
    """
    val_fraction = check_number("val_fraction", val_fraction, 0.0, 1.0, upper_open=True)
    n_val = round(val_fraction * n_demos)
    if n_val >= n_demos:
        raise ValueError(f"val_fraction={val_fraction} holds out all {n_demos} demos; "
                         "lower it so that some demos remain for training")
    if n_val == 0:
        return list(range(n_demos)), []
    perm = torch.randperm(n_demos, generator=torch.Generator().manual_seed(seed)).tolist()
    return sorted(perm[n_val:]), sorted(perm[:n_val])


def validation_rms(model: InteractionProMP, val: Demonstrations, fraction: float = 1.0) -> float:
    """Validation metric: RMS error of the inferred DoFs of each validation demo, predicted
    (eq. 19) from the first ``fraction`` of its observed DoFs, at its own phases.

    Args:
        model: fitted :class:`InteractionProMP`.
        val: validation demonstrations.
        fraction: observed fraction of each demo's samples.

    Returns:
        the mean over demos of the per-demo joint RMS.
    """
    from torchpromp.pipeline.metrics import joint_rms
    from torchpromp.pipeline.prediction import predict_inferred

    pred = predict_inferred(model, val, fraction=fraction, squeeze=False)
    truth = [y[:, model.inferred] for y in val.trajectories]
    return float(joint_rms([p.cpu() for p in pred.mean], truth).mean())


def choice_summary(model: InteractionProMP) -> str:
    """The regularization that ``"auto"`` chose for a fit, in one sentence ("" if all given).

    Args:
        model: fitted :class:`InteractionProMP`.

    Returns:
        e.g. ``"regularization ("auto": chosen by held-out likelihood): reg_covar 0.001 (x each
        DoF's weight variance), coupling_shrinkage 0.9, obs_noise 1 x the demos' residual
        variance, variance scale 2, the bands' noise 5 x"``, noting when no coupling was kept.
    """
    if "auto" not in (model.reg_covar, model.obs_noise) or model.reg_covar_ is None:
        return ""
    text = (f"regularization (\"auto\": chosen by held-out likelihood): reg_covar "
            f"{model.reg_covar_:g} (x each DoF's weight variance), coupling_shrinkage "
            f"{model.coupling_shrinkage_:g}, obs_noise {model.noise_scale_:g} x the demos' "
            f"residual variance, variance scale {model.variance_scale_:g}"
            + ("" if model.band_noise_scale_ is None else
               f", the bands' noise {model.band_noise_scale_:g} x"))
    if model.coupling_shrinkage_ == 1.0 and model.covariance_type != "diag":
        text += (" -- no coupling between the DoFs held up in the held-out demos, so "
                 "conditioning on the observed DoFs predicts each task's mean for the "
                 "inferred ones")
    return text


def validation_baselines(model: InteractionProMP, val: Demonstrations,
                         train: Demonstrations, fraction: float = 1.0) -> dict:
    """How the validation prediction compares with the baselines
    (:func:`~torchpromp.pipeline.quality.fitted_quality`).

    Args:
        model: fitted :class:`InteractionProMP`.
        val: validation demonstrations.
        train: the demonstrations the model was fitted on (the nearest neighbour's database).
        fraction: observed fraction of each demo's samples.

    Returns:
        ``{"vs_prior", "vs_nn", "coverage_95"}``: the conditioned RMS over that of the
        recognized component's prior mean and over that of the nearest training demo
        replayed, and the fraction of true inferred values inside the predictive 95 % band.
    """
    from torchpromp.pipeline.quality import fitted_quality

    q = fitted_quality(model, val, train, fraction, levels=(0.95,))
    return {"vs_prior": q["ratio_prior"], "vs_nn": q["ratio_nn"],
            "coverage_95": q["coverage"][0.95]}


def _task_overrides() -> list[str]:
    """The command-line overrides of the running Hydra job ([] outside Hydra)."""
    try:
        from hydra.core.hydra_config import HydraConfig
    except ImportError:
        return []
    if not HydraConfig.initialized():
        return []
    return [str(o) for o in HydraConfig.get().overrides.task]


def data_source(data_cfg) -> dict:
    """The data config as plain values, with interpolations resolved and a relative
    ``path`` made absolute, so that ``evaluate.py`` can rebuild the same demos later from
    another directory.

    Args:
        data_cfg: the ``data`` node of a composed config (``DictConfig`` or dict).

    Returns:
        a JSON-serializable dict with ``_target_``.
    """
    from omegaconf import OmegaConf

    data = (OmegaConf.to_container(data_cfg, resolve=True) if OmegaConf.is_config(data_cfg)
            else dict(data_cfg))
    path = data.get("path")
    if isinstance(path, str) and Path(path).expanduser().exists():
        data["path"] = str(Path(path).expanduser().resolve())
    return data


def run_training(cfg) -> dict:
    """What ``train.py`` does with a composed Hydra config: seed, instantiate data and model,
    fit under Fabric, save the checkpoint, log, and compute the validation metric.

    Args:
        cfg: the composed ``train`` config (``DictConfig``).

    Returns:
        dict with ``ckpt_path``, ``record_path`` (the training record beside it, see
        :mod:`torchpromp.pipeline.provenance`), ``log_dir``, ``val_rms`` (or None),
        ``n_val`` (the number of validation demos), ``n_train``, ``val_baselines`` (``vs_prior``,
        ``vs_nn``, ``coverage_95``; empty without validation demos), ``loocv``
        (``{"rms", "rms_std"}`` of
        :func:`~torchpromp.pipeline.model_selection.loocv_score` on the training demos, or
        None), ``lower_bound``,
        ``n_iter``, ``converged``.
    """
    from hydra.utils import instantiate
    from lightning_fabric import Fabric, seed_everything

    seed_everything(int(cfg.seed), verbose=False)
    out_dir = Path(cfg.paths.output_dir)
    demos = instantiate(cfg.data)
    if not isinstance(demos, Demonstrations):
        raise TypeError(f"data config must produce Demonstrations, got {type(demos).__name__}")
    train, val = split_demos(demos, float(cfg.val_fraction), int(cfg.seed))
    train_idx, val_idx = split_indices(len(demos), float(cfg.val_fraction), int(cfg.seed))
    record = {"data": {"config": data_source(cfg.data), "n_demos": len(demos),
                       "dof_names": list(demos.dof_names), "observed": list(demos.observed),
                       "fingerprint": data_fingerprint(demos)},
              "split": {"seed": int(cfg.seed), "val_fraction": float(cfg.val_fraction),
                        "train": train_idx, "val": val_idx},
              "val_observed_fraction": float(cfg.val_observed_fraction),
              "overrides": _task_overrides()}
    model = instantiate(cfg.model)
    tr = cfg.trainer
    _check_devices(str(tr.accelerator), tr.devices)
    loggers = [instantiate(cfg.logger)] if cfg.get("logger") else []
    strategy = tr.strategy
    n_dev = tr.devices if isinstance(tr.devices, int) else None
    if strategy == "auto" and n_dev is not None and n_dev > 1:
        strategy = "ddp_spawn"
    num_nodes = int(tr.get("num_nodes", 1))
    if strategy == "auto" and num_nodes > 1:
        strategy = "ddp"            # several machines: processes started by the launcher
    fabric = Fabric(accelerator=tr.accelerator, devices=tr.devices, strategy=strategy,
                    num_nodes=num_nodes, loggers=loggers)
    values = {"seed": int(cfg.seed), "log_every": int(tr.log_every),
              "progress": bool(tr.progress), "ckpt_path": str(out_dir / cfg.ckpt_name),
              "val_observed_fraction": float(cfg.val_observed_fraction), "record": record,
              "loocv": bool(cfg.get("loocv", True)), "use_labels": bool(cfg.get("use_labels")),
              "loocv_max_demos": int(cfg.get("loocv_max_demos", LOOCV_MAX_DEMOS))}
    if n_dev is not None and n_dev > 1 and strategy == "ddp_spawn":
        return fabric.launch(_fit_worker, model, train, val, values)
    fabric.launch()
    return _fit_worker(fabric, model, train, val, values)
