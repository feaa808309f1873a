"""Typed schemas of the ``train`` and ``evaluate`` configs (Hydra structured configs).

The dataclasses below are registered in Hydra's ``ConfigStore`` (group ``schema``, names
``train`` and ``evaluate``; :func:`register_configs`). :func:`validate_config` merges a
composed config onto its schema, which checks every type (``model.n_components=abc`` or
``2.5`` is refused, never coerced), then checks ranges, the machine (``trainer.devices``
against the CPU cores / CUDA devices, ``trainer=gpu`` without a GPU) and the data
(``data.path`` exists; ``data=csv_dir`` names its observed columns). Every failure is one
:class:`ConfigError` whose message names the field and says how to fix it; ``train.py`` and
``evaluate.py`` print it as one line and exit with code 2 before anything runs.

The YAML files in ``torchpromp/configs/`` hold the values; the schemas hold the types.
Groups whose options differ in their fields (``data``, ``logger``, ``experiment_params``)
are free-form dictionaries here and checked by :func:`validate_config` itself.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..data.csv import csv_files
from ..data.gaps import MISSING_MODES
from .model_selection import LOOCV_MAX_DEMOS

__all__ = [
    "MAX_DIRNAME",
    "ConfigError",
    "EvalConfig",
    "EvaluateConfig",
    "ModelConfig",
    "TrainConfig",
    "TrainerConfig",
    "register_configs",
    "short_dirname",
    "validate_config",
]

EVALUATIONS = ("reconstruction", "recognition", "figures", "live")
#: what ``evaluate.py`` computes unless ``eval.evaluations`` says otherwise ("live" costs a
#: phase estimate per demo and fraction)
DEFAULT_EVALUATIONS = ("reconstruction", "recognition", "figures")
SPLITS = ("val", "train", "all")
ACCELERATORS = ("cpu", "cuda", "gpu", "auto")


class ConfigError(ValueError):
    """A config value of the wrong type or range, or one this machine cannot run.

    The message is one line: the field, what is wrong, and the fix.
    """


@dataclass
class ModelConfig:
    """``model/``: the constructor arguments of :class:`~torchpromp.InteractionProMP`."""

    _target_: str = "torchpromp.InteractionProMP"
    n_components: int = 3
    n_basis: int = 20
    reg_covar: float | int | str = "auto"
    obs_noise: float | int | str = "auto"
    coupling_shrinkage: float | int | str = "auto"
    covariance_type: str = "full"
    n_factors: int | str | None = None
    scaling: str = "dof"
    n_init: int = 5
    max_iter: int = 100
    tol: float = 1e-6
    random_state: int | None = 0
    ridge: float = 1e-8
    basis_width: float | None = None
    timing_temperature: float | int | str = "auto"


@dataclass
class TrainerConfig:
    """``trainer/``: Lightning Fabric settings of the EM loop."""

    accelerator: str = "cpu"
    devices: Any = 1            # an int >= 1, "auto", or a list of device indices
    strategy: str = "auto"
    num_nodes: int = 1          # machines; each runs `devices` processes (torchrun/SLURM)
    log_every: int = 1
    progress: bool = True


@dataclass
class EvalConfig:
    """``eval/``: what ``evaluate.py ckpt_path=...`` computes, on which demos."""

    evaluations: list[str] = field(default_factory=lambda: list(DEFAULT_EVALUATIONS))
    fractions: list[float] = field(default_factory=lambda: [1.0, 0.4])
    split: str = "val"
    threads: int | None = 1
    robot: str | None = "auto"


@dataclass
class TrainConfig:
    """The ``train`` config (``train.py``)."""

    task_name: str = "train"
    seed: int = 0
    val_fraction: float = 0.2
    val_observed_fraction: float = 1.0
    loocv: bool = True
    loocv_max_demos: int = LOOCV_MAX_DEMOS
    use_labels: bool = False
    ckpt_name: str = "model.pt"
    progress: bool = True
    data: dict[str, Any] = field(default_factory=dict)
    model: ModelConfig = field(default_factory=ModelConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    logger: dict[str, Any] | None = None
    paths: dict[str, Any] = field(default_factory=dict)


@dataclass
class EvaluateConfig:
    """The ``evaluate`` config (``evaluate.py``)."""

    task_name: str = "evaluate"
    seed: int = 0
    ckpt_path: str | None = None
    data: dict[str, Any] | None = None
    eval: EvalConfig = field(default_factory=EvalConfig)
    paths: dict[str, Any] = field(default_factory=dict)
    progress: bool = True
    experiment_name: str | None = None
    quick: bool = False
    reports: bool = False
    experiment_params: dict[str, Any] = field(default_factory=dict)


SCHEMAS = {"train": TrainConfig, "evaluate": EvaluateConfig}


#: the longest name [bytes] of a sweep job's run folder (file systems allow 255)
MAX_DIRNAME = 120


def short_dirname(name: str) -> str:
    """A sweep job's folder name (its overrides) cut to :data:`MAX_DIRNAME` bytes, with a
    hash of the whole name so that two long names stay apart (resolver ``tp_dirname``).

    Args:
        name: Hydra's ``override_dirname``.

    Returns:
        ``name`` itself when short enough, else its first bytes + ``-`` + 10 hex digits.
    """
    raw = str(name).encode()
    if len(raw) <= MAX_DIRNAME:
        return str(name)
    digest = hashlib.sha1(raw).hexdigest()[:10]
    return raw[:MAX_DIRNAME - 11].decode(errors="ignore") + "-" + digest


def register_configs() -> None:
    """Store the schemas in Hydra's ``ConfigStore`` as ``schema/train`` and
    ``schema/evaluate``, and register the ``tp_dirname`` resolver (idempotent)."""
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    cs = ConfigStore.instance()
    for name, schema in SCHEMAS.items():
        cs.store(group="schema", name=name, node=schema)
    OmegaConf.register_new_resolver("tp_dirname", short_dirname, replace=True)


def _fail(key: str, why: str, fix: str) -> None:
    raise ConfigError(f"{key}: {why}; fix: {fix}")


def _type_check(cfg, name: str) -> None:
    """Merge ``cfg`` (without ``hydra``) onto the stored schema; refuse wrong types."""
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    register_configs()
    schema = ConfigStore.instance().load(f"schema/{name}.yaml").node
    plain = {k: cfg[k] for k in cfg if k != "hydra"} if hasattr(cfg, "keys") else dict(cfg)
    try:
        OmegaConf.merge(schema, plain)
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None) or "config"
        first = str(err).splitlines()[0].strip()
        if first.startswith("Key ") and "not in" in first:
            _fail(key, f"not a field of the '{name}' config",
                  "check the spelling (`--help` lists the fields)")
        default = OmegaConf.select(schema, key, default=None)
        example = f"e.g. {key}={default}" if default not in (None, "") else \
            f"give {key} a value of the right type"
        _fail(key, first, example)


def _resolved(cfg, key: str, default=None):
    """``cfg.key`` with interpolations such as ``${seed}`` resolved (``None`` if unset)."""
    from omegaconf import OmegaConf

    node = OmegaConf.select(cfg, key, default=default)
    if OmegaConf.is_config(node):
        return OmegaConf.to_container(node, resolve=True)
    return node


def _check_number(key, value, lo=None, hi=None, lo_open=False, hi_open=False, auto=False,
                  integer=False, strings=()):
    if (auto and value == "auto") or (isinstance(value, str) and value in strings):
        return
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if ok and integer:
        ok = isinstance(value, int)
    if ok:
        ok = math.isfinite(value)
        if lo is not None:
            ok = ok and (value > lo if lo_open else value >= lo)
        if hi is not None:
            ok = ok and (value < hi if hi_open else value <= hi)
    if not ok:
        rng = []
        if lo is not None:
            rng.append(f"{'>' if lo_open else '>='} {lo}")
        if hi is not None:
            rng.append(f"{'<' if hi_open else '<='} {hi}")
        kind = "an integer" if integer else "a number"
        names = (["'auto'"] if auto else []) + [repr(x) for x in strings]
        want = f"{kind} {' and '.join(rng)}".strip() + "".join(f" or {x}" for x in names)
        _fail(key, f"got {value!r}, expected {want}", f"set {key} to {want}")


#: the example a fix gives for a field whose default would not fix it
FIX_EXAMPLES = {"n_factors": "auto"}


def _check_model(model: dict) -> None:
    """The model's own constructor checks the fields the config sets (absent ones take the
    model's defaults): each range is stated once, in :class:`~torchpromp.InteractionProMP`;
    its message names the field (the one named first in it)."""
    from ..model.interaction import InteractionProMP

    kwargs = {k: v for k, v in model.items() if k != "_target_"}
    try:
        InteractionProMP(**kwargs)
    except (TypeError, ValueError) as err:
        msg = str(err)
        named = [(m.start(), k) for k in kwargs
                 for m in [re.search(rf"\b{re.escape(k)}\b", msg)] if m is not None]
        if not named:
            _fail("model", msg, "see `help(torchpromp.InteractionProMP)` for the ranges")
        # the rank is what a low-rank type lacks ("covariance_type='ppca' needs n_factors")
        key = "n_factors" if any(k == "n_factors" for _, k in named) else min(named)[1]
        example = FIX_EXAMPLES.get(key, getattr(ModelConfig, key, None))
        _fail(f"model.{key}", msg, f"e.g. model.{key}="
              f"{'null' if example is None else example}"
              + (" (the default)" if key not in FIX_EXAMPLES else ""))
    except (RuntimeError, MemoryError) as err:          # e.g. an n_basis beyond memory
        _fail("model", f"InteractionProMP({kwargs}) cannot be built: "
              f"{str(err).splitlines()[0]}", "smaller values (n_basis is per DoF, e.g. 20)")


def _check_trainer(tr: dict, cuda_count: int, cpu_count: int) -> None:
    acc = tr.get("accelerator")
    if acc not in ACCELERATORS:
        _fail("trainer.accelerator", f"got {acc!r}", f"one of {', '.join(ACCELERATORS)}")
    _check_number("trainer.log_every", tr.get("log_every"), 1, integer=True)
    _check_number("trainer.num_nodes", tr.get("num_nodes", 1), 1, integer=True)
    dev = tr.get("devices")
    if dev == "auto":
        n = None
    elif isinstance(dev, list):
        if not dev or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0
                              for d in dev):
            _fail("trainer.devices", f"got {dev!r}", "a list of device indices >= 0, e.g. [0]")
        n = len(dev)
    else:
        _check_number("trainer.devices", dev, 1, integer=True)
        n = dev
    if acc in ("cuda", "gpu"):
        if cuda_count == 0:
            _fail("trainer.accelerator", f"'{acc}' needs a CUDA GPU and none is available "
                  "(torch.cuda.is_available() is False)", "trainer=default (CPU)")
        if n is not None and n > cuda_count:
            _fail("trainer.devices", f"trainer.devices={n} but only {cuda_count} CUDA "
                  "device(s) are available", f"trainer.devices<={cuda_count}")
    elif acc == "cpu" and n is not None and n > cpu_count:
        _fail("trainer.devices", f"trainer.devices={n} processes but this machine has only "
              f"{cpu_count} CPU core(s)", f"trainer.devices<={cpu_count}")


def _csv_columns(files: list) -> list[str]:
    if not files:
        return []
    with open(files[0], encoding="utf-8", errors="replace") as fh:
        return [c.strip() for c in fh.readline().strip().split(",") if c.strip()]


def _guess_observed(dofs: list) -> list:
    """A guess at the human's columns for a hint: those named ``human*`` / ``obs*``, else
    the columns sharing the first column's prefix (``wrist_x, wrist_y, wrist_z``)."""
    named = [c for c in dofs if c.lower().startswith(("human", "obs"))]
    if named or not dofs:
        return named
    prefix = re.split(r"[_\-. ]|(?<=[a-zA-Z])(?=\d)", dofs[0])[0]
    return [c for c in dofs if c.startswith(prefix)] or dofs[:1]


def _corrected(given: list, dofs: list) -> list:
    """``given`` with each name that is not a column replaced by its closest column (a
    typo), or dropped when none is close."""
    import difflib

    out = []
    for name in given:
        name = str(name)
        if name in dofs:
            out.append(name)
            continue
        close = difflib.get_close_matches(name, dofs, n=1, cutoff=0.6)
        if close and close[0] not in out:
            out.append(close[0])
    return out or dofs[:1]


def _check_labels(labels, n_files: int) -> None:
    """A list of ``data.labels`` must hold one label per CSV file (a mapping is checked
    when the files are read)."""
    if labels is None or isinstance(labels, (str, dict)) or not hasattr(labels, "__len__"):
        return
    if hasattr(labels, "items"):                               # an OmegaConf DictConfig
        return
    if len(labels) != n_files:
        _fail("data.labels", f"{len(labels)} labels for {n_files} CSV files",
              "one label per CSV file, in sorted file order (or a mapping file name -> "
              "task)")


def _check_data(data: dict | None, required: bool) -> None:
    if not data:
        if required:
            _fail("data", "no data set selected", "data=toolbox (or data=file data.path=...)")
        return
    target = str(data.get("_target_", ""))
    if not target:
        _fail("data._target_", "missing", "choose a data option, e.g. data=toolbox")
    if "seed" in data:
        _check_number("data.seed", data["seed"], integer=True)
    if target.endswith(("from_csv_dir", "load_demonstrations")):
        p = data.get("path")
        if p in (None, "???"):
            _fail("data.path", "not set", f"data.path=<your {'folder' if 'csv' in target else 'file'}>")
        path = Path(str(p)).expanduser()
        if target.endswith("from_csv_dir"):
            if not path.is_dir():
                _fail("data.path", f"{str(path)!r} is not a directory",
                      "data.path=<a folder holding one CSV per demo>")
            files = csv_files(path, str(data.get("pattern", "*.csv")))
            cols = _csv_columns(files)
            if not cols:
                _fail("data.path", f"{str(path)!r} holds no *.csv file",
                      "data.path=<a folder holding one CSV per demo>")
            time_col = data.get("time_column", "time")
            if data.get("missing", "error") not in MISSING_MODES:
                _fail("data.missing", f"{data.get('missing')!r} is not one of "
                      f"{list(MISSING_MODES)}", "data.missing=interpolate")
            dofs = [c for c in cols if c != time_col]
            keep = data.get("columns")
            if isinstance(keep, str):
                _fail("data.columns", f"{keep!r} is one string, not a list of column names",
                      f"data.columns=[{keep}]")
            if keep:
                absent = [c for c in keep if c not in dofs]
                if absent:
                    _fail("data.columns", f"{absent} are not DoF columns of the CSVs "
                          f"(columns: {cols})", f"data.columns=[{','.join(dofs)}]")
                dofs = [str(c) for c in keep]
            obs = data.get("observed")
            if not obs:
                _fail("data.observed", "data=csv_dir needs the observed (human) columns; "
                      f"the DoF columns of the CSVs are {dofs}",
                      f"data.observed=[{','.join(_guess_observed(dofs))}] (the columns you "
                      "will observe at run time)")
            unknown = [o for o in obs if isinstance(o, str) and o not in dofs]
            if unknown and keep:
                _fail("data.observed", f"{unknown} are not among data.columns {list(keep)}",
                      f"data.columns=[{','.join([*map(str, keep), *unknown])}]")
            if unknown:
                _fail("data.observed", f"{unknown} are not DoF columns of the CSVs "
                      f"(DoF columns: {dofs})",
                      f"data.observed=[{','.join(_corrected(obs, dofs))}]")
            _check_labels(data.get("labels"), len(files))
        elif not path.exists():
            from torchpromp.data.registry import available_datasets

            names = available_datasets()
            if str(p) not in names and path.name not in {f"{n}.npz" for n in names}:
                _fail("data.path", f"{str(path)!r} does not exist", "data.path=<an .npz "
                      f"written by Demonstrations.save> (or a bundled name: {names})")


def _check_train(cfg, cuda_count: int, cpu_count: int) -> None:
    _check_number("seed", _resolved(cfg, "seed"), 0, integer=True)
    _check_number("val_fraction", _resolved(cfg, "val_fraction"), 0, 1, hi_open=True)
    _check_number("loocv_max_demos", _resolved(cfg, "loocv_max_demos", LOOCV_MAX_DEMOS), 2,
                  integer=True)
    _check_number("val_observed_fraction", _resolved(cfg, "val_observed_fraction"), 0, 1,
                  lo_open=True)
    if not str(_resolved(cfg, "ckpt_name") or "").strip():
        _fail("ckpt_name", "empty", "ckpt_name=model.pt")
    _check_model(_resolved(cfg, "model"))
    _check_trainer(_resolved(cfg, "trainer"), cuda_count, cpu_count)
    _check_data(_resolved(cfg, "data"), required=True)


def _check_evaluate(cfg) -> None:
    _check_number("seed", _resolved(cfg, "seed"), 0, integer=True)
    if _resolved(cfg, "experiment_name"):
        if _resolved(cfg, "quick") and _resolved(cfg, "reports"):
            _fail("reports", "quick=true numbers never go into reports/",
                  "drop quick=true to regenerate reports/ (or drop reports=true)")
        return
    ev = _resolved(cfg, "eval")
    if ev["split"] not in SPLITS:
        _fail("eval.split", f"got {ev['split']!r}", f"eval.split=val (one of {', '.join(SPLITS)})")
    unknown = [e for e in ev["evaluations"] if e not in EVALUATIONS]
    if unknown:
        _fail("eval.evaluations", f"unknown {unknown}", f"a subset of {list(EVALUATIONS)}")
    for f in ev["fractions"]:
        _check_number("eval.fractions", f, 0, 1, lo_open=True)
    if ev.get("threads") is not None:
        _check_number("eval.threads", ev["threads"], 1, integer=True)
    ckpt = _resolved(cfg, "ckpt_path")
    if ckpt is None:
        _fail("ckpt_path", "not set", "evaluate.py ckpt_path=PATH/model.pt "
              "(or experiment=all for the paper's experiments)")
    if not Path(str(ckpt)).expanduser().is_file():
        _fail("ckpt_path", f"{str(ckpt)!r} does not exist",
              "ckpt_path=<the model.pt that train.py printed>")
    _check_split_exists(Path(str(ckpt)).expanduser(), ev["split"])
    _check_data(_resolved(cfg, "data"), required=False)


def _check_split_exists(ckpt: Path, split: str) -> None:
    """``eval.split=val`` / ``train`` of a run that kept no such demos (``val_fraction=0``)
    fails before anything runs (the record is verified again when it is used)."""
    import json

    from .provenance import record_path

    if split not in ("val", "train"):
        return
    try:
        rec = json.loads(record_path(ckpt).read_text())
        idx, frac = rec["split"][split], rec["split"].get("val_fraction")
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return                     # no record (or a damaged one): the run says why
    if isinstance(idx, list) and not idx:
        _fail("eval.split", f"eval.split={split} but the training run kept no {split} demos "
              f"(val_fraction={frac})", "eval.split=all data=csv_dir data.path=<your test "
              "recordings> ... (or eval.split=train)")


def validate_config(cfg, name: str, cuda_count: int | None = None,
                    cpu_count: int | None = None) -> None:
    """Check a composed config before anything runs.

    Args:
        cfg: the composed ``DictConfig`` (with or without its ``hydra`` node; the
            ``paths`` and ``logger`` nodes, which interpolate Hydra's runtime, are not
            resolved).
        name: ``"train"`` or ``"evaluate"``.
        cuda_count: CUDA devices of this machine (default ``torch.cuda.device_count()``).
        cpu_count: CPU cores (default ``os.cpu_count()``).

    Raises:
        ConfigError: the first problem found, in one line naming the field and the fix.
    """
    if name not in SCHEMAS:
        raise ValueError(f"validate_config: name must be one of {sorted(SCHEMAS)}, got {name!r}")
    from omegaconf.errors import OmegaConfBaseException

    _type_check(cfg, name)
    if name == "train":
        if cuda_count is None:
            import torch

            cuda_count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        cpu_count = (os.cpu_count() or 1) if cpu_count is None else cpu_count
        try:
            _check_train(cfg, int(cuda_count), int(cpu_count))
        except OmegaConfBaseException as err:   # a bad interpolation such as ${nope}
            raise ConfigError(f"{getattr(err, 'full_key', 'config')}: "
                              f"{str(err).splitlines()[0]}") from None
    else:
        try:
            _check_evaluate(cfg)
        except OmegaConfBaseException as err:
            raise ConfigError(f"{getattr(err, 'full_key', 'config')}: "
                              f"{str(err).splitlines()[0]}") from None
