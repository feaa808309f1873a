"""What a training run logs besides the EM curves: its hyper-parameters with the final
metrics (TensorBoard's HParams tab, to compare the runs of a sweep) and the prior
trajectory figures of the fitted components."""

from __future__ import annotations

import inspect

from torchpromp.model.interaction import InteractionProMP

__all__ = ["hparams", "log_hyperparams", "log_prior_figures"]


def log_prior_figures(model: InteractionProMP, fabric, step: int = 0) -> None:
    """Log the prior trajectory distribution of every component (mean +- 2 std per DoF,
    eq. 4) as a TensorBoard figure ``prior/component_k`` (rank 0, TensorBoard loggers only).

    Args:
        model: fitted :class:`InteractionProMP`.
        fabric: a launched ``lightning_fabric.Fabric`` or None (nothing is logged).
        step: the global step of the figures.
    """
    if fabric is None or not fabric.is_global_zero:
        return
    from torchpromp.pipeline.plotting import plot_prior

    for logger in fabric.loggers:
        writer = getattr(logger, "experiment", None)
        if writer is None or not hasattr(writer, "add_figure"):
            continue
        for k in range(model.n_components):
            writer.add_figure(f"prior/component_{k}", plot_prior(model, components=[k]),
                              global_step=step)


def hparams(model: InteractionProMP, record: dict) -> dict:
    """The hyper-parameters of a training run, flat, for TensorBoard's HParams tab.

    Args:
        model: the fitted model (its :meth:`~InteractionProMP.get_params`).
        record: the training record (see :mod:`torchpromp.pipeline.provenance`): its
            ``data`` and ``split`` entries add the data set and the split sizes.

    Returns:
        ``{name: int | float | str | bool}`` (None becomes ``"None"``).
    """
    params = {f"model/{k}": v for k, v in model.get_params().items()}
    data = (record.get("data") or {}).get("config") or {}
    params["data/_target_"] = data.get("_target_", "")
    if "path" in data:
        params["data/path"] = data["path"]
    split = record.get("split") or {}
    for key in ("seed", "val_fraction"):
        if key in split:
            params[key] = split[key]
    params["n_train"] = len(split.get("train", []))
    params["n_val"] = len(split.get("val", []))
    return {k: v if isinstance(v, (int, float, str, bool)) else str(v)
            for k, v in params.items()}


def log_hyperparams(loggers, params: dict, metrics: dict, step: int) -> None:
    """Log a run's hyper-parameters with its final metrics (TensorBoard: ``add_hparams``
    semantics, in the run's own folder, so the HParams tab compares the runs of a sweep);
    loggers without metric support in ``log_hyperparams`` get the two separately.

    Args:
        loggers: the Fabric loggers.
        params: flat hyper-parameters (see :func:`hparams`).
        metrics: final metrics, ``{name: float}``.
        step: the step of the metrics (the number of EM iterations).
    """
    for lg in loggers:
        if "metrics" in inspect.signature(lg.log_hyperparams).parameters:
            lg.log_hyperparams(params, metrics=metrics, step=step)
        else:
            lg.log_hyperparams(params)
            lg.log_metrics(metrics, step=step)
