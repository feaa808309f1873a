"""The command-line programs: ``torchpromp-train`` / ``python train.py`` and
``torchpromp-evaluate`` / ``python evaluate.py`` (the same Hydra apps).

The configs ship inside the package (:data:`CONFIG_DIR`, ``torchpromp/configs``) and are
found by package path, so the programs run from any directory. Before Hydra runs anything,
:func:`check_overrides` composes the config with the command-line overrides -- every job of
a ``-m`` sweep -- and validates it against the typed schema
(:mod:`torchpromp.pipeline.config_schema`): an unknown key or option, a wrong type or range,
a device this machine lacks, or missing data fails with one message and exit code 2. What
the programs report goes through ``logging``, so Hydra's ``train.log`` / ``evaluate.log``
in the run folder hold it too.
"""

from __future__ import annotations

import itertools
import logging
import os
import re
import sys
from pathlib import Path

__all__ = ["CONFIG_DIR", "HINT", "MAX_CHECKED_JOBS", "check_overrides", "evaluate",
           "evaluate_task", "summary_lines", "sweep_jobs", "train", "train_task"]

logger = logging.getLogger(__name__)

#: The packaged Hydra configs (``torchpromp/configs``; the repository's ``configs`` links here).
CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"

#: A sweep with more jobs than this is checked one swept value at a time.
MAX_CHECKED_JOBS = 64

HINT = ("hint: `{script} --help` lists the config groups and their options; "
        "a key that is not in the config needs a leading '+' (e.g. +model.my_key=1); "
        "every option is in " + str(CONFIG_DIR))

_MULTIRUN = ("-m", "--multirun")


def sweep_jobs(overrides: list[str]) -> list[list[str]]:
    """The override lists of the jobs of a ``-m`` sweep (Hydra's sweep syntax:
    ``k=1,2,3``, ``range(...)``, ``choice(...)``).

    Args:
        overrides: the command-line overrides.

    Returns:
        the cartesian product of the swept values, or -- beyond :data:`MAX_CHECKED_JOBS`
        jobs -- one job per swept value (the others at their first value), so that every
        value is checked.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(overrides)
    dims = []
    for text, o in zip(overrides, parsed):
        if o.is_sweep_override():
            key = o.get_key_element()
            dims.append([f"{key}={v}" for v in o.sweep_string_iterator()])
        else:
            dims.append([text])
    n_jobs = 1
    for d in dims:
        n_jobs *= max(len(d), 1)
    if n_jobs <= MAX_CHECKED_JOBS:
        return [list(job) for job in itertools.product(*dims)]
    jobs = []
    for i, d in enumerate(dims):
        for v in d[1:] if i else d:
            jobs.append([v if j == i else dj[0] for j, dj in enumerate(dims)])
    return jobs


def _fail(lines: list[str]) -> None:
    for line in lines:
        print(line, file=sys.stderr)
    sys.exit(2)


def _quoting_hint(job) -> str | None:
    """The fix for an override whose value holds characters of Hydra's override grammar
    (a path such as ``multirun/.../2_model.n_components=4/model.pt``): quote the value."""
    for o in job:
        key, eq, value = o.partition("=")
        if eq and any(c in value for c in "=,[]{}()") and not value.startswith(("'", '"', "[")):
            return (f"the value of {key.lstrip('+~')} holds characters of Hydra's override "
                    f"grammar; fix: quote it, \"{key}='{value}'\"")
    return None


def _compose_error(err: Exception, config_name: str, where: str, script: str,
                   job=()) -> list[str]:
    """The lines printed for a config Hydra cannot compose: one line for an unknown option
    of a config group (``data=toolbx``: the options, not Hydra's search path), one for a
    value that needs quoting (a sweep's run folder in ``ckpt_path``), else Hydra's message
    and :data:`HINT`."""
    quote = _quoting_hint(job) if "mismatched input" in str(err) else None
    if quote:
        return [f"error: {quote}{where}"]
    missing = getattr(err, "missing_cfg_file", None)
    options = getattr(err, "options", None)
    if isinstance(missing, str) and "/" in missing and options:
        group, _, name = missing.rpartition("/")
        return [(f"error: {group}={name}: no such option in the config group '{group}'{where}; "
                 f"fix: {group}=<one of {', '.join(options)}> (hint: `{script} --help` lists "
                 f"the config groups and their options)")]
    return [f"error composing the '{config_name}' config{where}: {str(err).strip()}",
            HINT.format(script=script)]


def check_overrides(config_dir: str | Path, config_name: str, argv=None) -> None:
    """Compose and validate the config for the command line before Hydra runs; exit 2 with
    one message on the first problem.

    An unknown key or group option gives Hydra's message plus a hint; a value of the wrong
    type or range, a device this machine lacks or missing data gives the
    :class:`~torchpromp.pipeline.config_schema.ConfigError` line (field and fix). With
    ``-m`` every job of the sweep is checked (:func:`sweep_jobs`). Hydra's other flags
    (``--help``, ``--cfg``, ...) are left to Hydra.

    Args:
        config_dir: the configs folder (:data:`CONFIG_DIR`).
        config_name: ``"train"`` or ``"evaluate"``.
        argv: the command-line arguments (default ``sys.argv[1:]``).
    """
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from torchpromp.pipeline.config_schema import ConfigError, validate_config

    argv = list(sys.argv[1:] if argv is None else argv)
    multirun = any(a in _MULTIRUN for a in argv)
    rest = [a for a in argv if a not in _MULTIRUN]
    if any(a.startswith("-") for a in rest):
        return
    overrides = [a for a in rest if not a.lstrip("+~").startswith(("hydra.", "hydra/"))]
    script = Path(sys.argv[0]).name or config_name
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(str(Path(config_dir).resolve()), version_base="1.3"):
            jobs = sweep_jobs(overrides) if multirun else [overrides]
            for job in jobs:
                where = f" (sweep job {' '.join(job)})" if multirun else ""
                try:
                    cfg = compose(config_name, overrides=job)
                except Exception as err:  # noqa: BLE001 -- Hydra raises several error types
                    _fail(_compose_error(err, config_name, where, script, job))
                try:
                    validate_config(cfg, config_name)
                except ConfigError as err:
                    _fail([f"error: {err}{where}"])
    except Exception as err:  # noqa: BLE001 -- a sweep Hydra cannot parse
        _fail([f"error reading the overrides of '{config_name}': {str(err).strip()}",
               HINT.format(script=script)])
    finally:
        GlobalHydra.instance().clear()


def _report_errors(task, cfg):
    """Run ``task(cfg)``; a library error in a single run becomes one logged line and exit
    code 1; in a sweep job, one line, and the sweep goes on (its table names the failed
    jobs, and the sweep exits with code 1); ``HYDRA_FULL_ERROR=1`` keeps Hydra's
    handling."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.errors import InstantiationException
    from hydra.types import RunMode

    user_errors = (ValueError, TypeError, FileNotFoundError, OSError)
    try:
        return task(cfg)
    except (*user_errors, InstantiationException) as err:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        sweep_job = HydraConfig.get().mode != RunMode.RUN
        where = ""
        if isinstance(err, InstantiationException):
            # a data / model config whose _target_ raised (a damaged file, a bad argument
            # of a scenario): the library's message, named by the config key
            if not isinstance(err.__cause__, user_errors):
                raise
            key = re.search(r"full_key: (\S+)", str(err))
            where = f"{key.group(1)}: " if key else ""
            err = err.__cause__
        # the run's log file keeps the error; the console shows it once, as the error line
        console = [h for h in logging.getLogger().handlers if type(h) is logging.StreamHandler]
        for h in console:
            h.addFilter(_not_this_error)
        try:
            logger.error("%s: %s%s", type(err).__name__, where, err)
        finally:
            for h in console:
                h.removeFilter(_not_this_error)
        if sweep_job:               # the other jobs go on; the sweep's table names this one
            print(f"error (sweep job {HydraConfig.get().job.num}): {where}{err}",
                  file=sys.stderr)
            return None
        print(f"error: {where}{err}", file=sys.stderr)
        sys.exit(1)


def _not_this_error(record: logging.LogRecord) -> bool:
    return record.name != logger.name or record.levelno != logging.ERROR


def summary_lines(out: dict) -> list[tuple[int, str]]:
    """What ``train.py`` says about its validation and leave-one-out scores.

    Args:
        out: :func:`~torchpromp.pipeline.training.run_training`'s result.

    Returns:
        ``[(logging level, line)]``: the validation RMS with its ratios to the baselines
        (and a note when they come from fewer than 5 demos), a warning when conditioning
        predicted worse than the recognized task's mean, and the leave-one-out RMS.
    """
    lines = []
    if out["val_rms"] is not None:
        b = out.get("val_baselines") or {}
        extra = ("" if not b else
                 f" ({b['vs_prior']:.3g} x the recognized task's prior mean, "
                 f"{b['vs_nn']:.3g} x the nearest training demo replayed; the 95 % band "
                 f"holds {100 * b['coverage_95']:.1f} % of the true values)")
        n_val = int(out.get("n_val") or 0)
        few = 0 < n_val < 5
        if b and few:
            extra += (f"; from {n_val} held-out demo{'s' if n_val > 1 else ''} only, so these "
                      "ratios are noisy: score new recordings with evaluate.py "
                      "ckpt_path=... data=... eval.split=all")
        lines.append((logging.INFO,
                      f"validation RMS of the inferred DoFs: {out['val_rms']:.6g}{extra}"))
        if b and b["vs_prior"] > 1:
            lines.append((logging.WARNING, (
                f"conditioning predicted the validation demos worse than the recognized "
                f"task's mean ({b['vs_prior']:.3g} x): the coupling learned between the "
                f"observed and the inferred DoFs does not hold for them (too few demos per "
                f"task, or a coupling that is not there"
                f"{', or chance: few validation demos' if few else ''}); record more demos "
                f"per task, or fit with model.coupling_shrinkage=1.0 to predict each task's "
                f"mean")))
        if b:                              # the nearest neighbour and the band (said above)
            from torchpromp.pipeline.report import baseline_concerns

            for concern in baseline_concerns(0.0, b.get("vs_nn"), b.get("coverage_95")):
                lines.append((logging.WARNING, "validation: " + concern.replace("**", "")
                              + (f" (from {n_val} held-out demos only)" if few else "")))
    loo = out.get("loocv")
    if loo:
        lines.append((logging.INFO, (
            f"leave-one-out RMS of the inferred DoFs over the {out['n_train']} training "
            f"demos: {loo['rms']:.6g} +- {loo['rms_std']:.3g} (the score of "
            f"tp.select_n_components; a -m sweep over model.n_components marks the K it "
            f"chooses)")))
    return lines


def train_task(cfg) -> float | None:
    """The body of the training app: :func:`~torchpromp.pipeline.training.run_training`,
    then a summary through ``logging``.

    Args:
        cfg: the composed ``train`` config.

    Returns:
        the validation RMS (what sweeps optimise), or None without validation demos.
    """
    from torchpromp.pipeline.progress import progress_switch
    from torchpromp.pipeline.training import run_training

    with progress_switch(bool(cfg.get("progress", True))):
        out = run_training(cfg)
    logger.info("checkpoint: %s", out["ckpt_path"])
    if out.get("record_path"):
        logger.info("training record (data, split, metrics): %s", out["record_path"])
    if out["log_dir"]:
        logger.info("tensorboard logs: %s  (tensorboard --logdir %s)", out["log_dir"],
                    out["log_dir"])
    logger.info("lower bound %.6g after %d EM iterations (converged: %s)",
                out["lower_bound"], out["n_iter"], out["converged"])
    for level, line in summary_lines(out):
        logger.log(level, "%s", line)
    return out["val_rms"]


def evaluate_task(cfg):
    """The body of the evaluation app:
    :func:`~torchpromp.pipeline.evaluation_runner.run_evaluation`, then its summary through
    ``logging``.

    Args:
        cfg: the composed ``evaluate`` config.

    Returns:
        the joint RMS of a checkpoint evaluation, else None.
    """
    from torchpromp.pipeline.evaluation_runner import run_evaluation

    out = run_evaluation(cfg)
    for key, value in out["summary"].items():
        logger.info("%s: %s", key, value)
    logger.info("results written to %s", out["out_dir"])
    return out["metric"]


def _app(name: str, task):
    import hydra

    from torchpromp.pipeline.config_schema import register_configs

    register_configs()               # the tp_dirname resolver of the sweep folders

    def main(cfg):
        # warnings (a recording in other units, a clock column, a degenerate component) go
        # through logging too, so that the run's log file keeps them
        logging.captureWarnings(True)
        return _report_errors(task, cfg)

    main.__name__ = f"{name}_main"
    return hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name=name)(main)


def train() -> None:
    """Console entry point ``torchpromp-train`` (and ``python train.py``): check the
    command line, then run the Hydra training app."""
    check_overrides(CONFIG_DIR, "train")
    _app("train", train_task)()


def evaluate() -> None:
    """Console entry point ``torchpromp-evaluate`` (and ``python evaluate.py``): check the
    command line, then run the Hydra evaluation app."""
    check_overrides(CONFIG_DIR, "evaluate")
    _app("evaluate", evaluate_task)()
