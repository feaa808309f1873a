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
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .config_error import ConfigError, check_number, fail
from .config_paths import check_data, check_split_exists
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
            fail(key, f"not a field of the '{name}' config",
                  "check the spelling (`--help` lists the fields)")
        default = OmegaConf.select(schema, key, default=None)
        example = f"e.g. {key}={default}" if default not in (None, "") else \
            f"give {key} a value of the right type"
        fail(key, first, example)


def _resolved(cfg, key: str, default=None):
    """``cfg.key`` with interpolations such as ``${seed}`` resolved (``None`` if unset)."""
    from omegaconf import OmegaConf

    node = OmegaConf.select(cfg, key, default=default)
    if OmegaConf.is_config(node):
        return OmegaConf.to_container(node, resolve=True)
    return node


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
            fail("model", msg, "see `help(torchpromp.InteractionProMP)` for the ranges")
        # the rank is what a low-rank type lacks ("covariance_type='ppca' needs n_factors")
        key = "n_factors" if any(k == "n_factors" for _, k in named) else min(named)[1]
        example = FIX_EXAMPLES.get(key, getattr(ModelConfig, key, None))
        fail(f"model.{key}", msg, f"e.g. model.{key}="
              f"{'null' if example is None else example}"
              + (" (the default)" if key not in FIX_EXAMPLES else ""))
    except (RuntimeError, MemoryError) as err:          # e.g. an n_basis beyond memory
        fail("model", f"InteractionProMP({kwargs}) cannot be built: "
              f"{str(err).splitlines()[0]}", "smaller values (n_basis is per DoF, e.g. 20)")


def _check_trainer(tr: dict, cuda_count: int, cpu_count: int) -> None:
    acc = tr.get("accelerator")
    if acc not in ACCELERATORS:
        fail("trainer.accelerator", f"got {acc!r}", f"one of {', '.join(ACCELERATORS)}")
    check_number("trainer.log_every", tr.get("log_every"), 1, integer=True)
    check_number("trainer.num_nodes", tr.get("num_nodes", 1), 1, integer=True)
    dev = tr.get("devices")
    if dev == "auto":
        n = None
    elif isinstance(dev, list):
        if not dev or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0
                              for d in dev):
            fail("trainer.devices", f"got {dev!r}", "a list of device indices >= 0, e.g. [0]")
        n = len(dev)
    else:
        check_number("trainer.devices", dev, 1, integer=True)
        n = dev
    if acc in ("cuda", "gpu"):
        if cuda_count == 0:
            fail("trainer.accelerator", f"'{acc}' needs a CUDA GPU and none is available "
                  "(torch.cuda.is_available() is False)", "trainer=default (CPU)")
        if n is not None and n > cuda_count:
            fail("trainer.devices", f"trainer.devices={n} but only {cuda_count} CUDA "
                  "device(s) are available", f"trainer.devices<={cuda_count}")
    elif acc == "cpu" and n is not None and n > cpu_count:
        fail("trainer.devices", f"trainer.devices={n} processes but this machine has only "
              f"{cpu_count} CPU core(s)", f"trainer.devices<={cpu_count}")


def _check_train(cfg, cuda_count: int, cpu_count: int) -> None:
    check_number("seed", _resolved(cfg, "seed"), 0, integer=True)
    check_number("val_fraction", _resolved(cfg, "val_fraction"), 0, 1, hi_open=True)
    check_number("loocv_max_demos", _resolved(cfg, "loocv_max_demos", LOOCV_MAX_DEMOS), 2,
                  integer=True)
    check_number("val_observed_fraction", _resolved(cfg, "val_observed_fraction"), 0, 1,
                  lo_open=True)
    if not str(_resolved(cfg, "ckpt_name") or "").strip():
        fail("ckpt_name", "empty", "ckpt_name=model.pt")
    _check_model(_resolved(cfg, "model"))
    _check_trainer(_resolved(cfg, "trainer"), cuda_count, cpu_count)
    check_data(_resolved(cfg, "data"), required=True)


def _check_evaluate(cfg) -> None:
    check_number("seed", _resolved(cfg, "seed"), 0, integer=True)
    if _resolved(cfg, "experiment_name"):
        if _resolved(cfg, "quick") and _resolved(cfg, "reports"):
            fail("reports", "quick=true numbers never go into reports/",
                  "drop quick=true to regenerate reports/ (or drop reports=true)")
        return
    ev = _resolved(cfg, "eval")
    if ev["split"] not in SPLITS:
        fail("eval.split", f"got {ev['split']!r}", f"eval.split=val (one of {', '.join(SPLITS)})")
    unknown = [e for e in ev["evaluations"] if e not in EVALUATIONS]
    if unknown:
        fail("eval.evaluations", f"unknown {unknown}", f"a subset of {list(EVALUATIONS)}")
    for f in ev["fractions"]:
        check_number("eval.fractions", f, 0, 1, lo_open=True)
    if ev.get("threads") is not None:
        check_number("eval.threads", ev["threads"], 1, integer=True)
    ckpt = _resolved(cfg, "ckpt_path")
    if ckpt is None:
        fail("ckpt_path", "not set", "evaluate.py ckpt_path=PATH/model.pt "
              "(or experiment=all for the paper's experiments)")
    if not Path(str(ckpt)).expanduser().is_file():
        fail("ckpt_path", f"{str(ckpt)!r} does not exist",
              "ckpt_path=<the model.pt that train.py printed>")
    check_split_exists(Path(str(ckpt)).expanduser(), ev["split"])
    check_data(_resolved(cfg, "data"), required=False)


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
