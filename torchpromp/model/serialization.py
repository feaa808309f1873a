"""Model files: tensors + JSON metadata + a SHA-256 checksum, verified on load.

A file is a ``torch.save`` of a dict of plain tensors and strings, read back with
``torch.load(weights_only=True)`` (no pickled objects, nothing executes). On load every
field is checked: the checksum of the tensors and metadata, the metadata's types and
shapes against the tensors, mixture weights positive and summing to 1, finite means,
symmetric positive definite covariances (one Cholesky) and a known dtype. Any failure is a
:class:`ModelFileError` (a ``ValueError``) naming the file and the field.
"""

from __future__ import annotations

import hashlib
import json
import math
import pickle
import re
from pathlib import Path

import torch

from ..core.basis import RBFBasis
from ..data.atomic import atomic_write
from .stored_fields import (
    MAX_LOG_STD,
    SPEED_FIELDS,
    check_label_field,
    label_field,
    speed_fields,
    speed_values_ok,
)

FORMAT = "torchpromp.InteractionProMP"
VERSION = 2
BUFFERS = ("weights_", "means_", "covariances_", "reg_", "obs_noise_", "velocity_noise_",
           "duration_", "lower_bounds_", "residual_var_")
DTYPES = {"float64": torch.float64, "float32": torch.float32}


class ModelFileError(ValueError):
    """A model file that is foreign, truncated, tampered with or inconsistent."""



def checksum(metadata: str, state: dict) -> str:
    """SHA-256 over the metadata string and every tensor's dtype, shape and bytes.

    Args:
        metadata: the JSON metadata.
        state: buffer name -> CPU tensor.

    Returns:
        the hex digest.
    """
    h = hashlib.sha256(metadata.encode())
    for name in sorted(state):
        t = state[name].detach().cpu().contiguous()
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()



def model_metadata(model) -> dict:
    """The JSON-serializable metadata of a model: format, configuration, basis, DoFs and
    the scalar fitted attributes (stored in files and in ``state_dict()["_extra_state"]``).

    Args:
        model: a :class:`~torchpromp.InteractionProMP` (``InteractionProMP.save`` refuses
            an unfitted one).

    Returns:
        a dict of plain Python values.
    """
    return {"format": FORMAT, "version": VERSION, "config": model.get_params(),
            "basis": model.basis_module.config(), "dof_names": list(model.dof_names),
            "observed": list(model.observed), "converged_": bool(model.converged_),
            "n_iter_": int(model.n_iter_), "lower_bound_": float(model.lower_bound_),
            "reg_covar_": model.reg_covar_, "coupling_shrinkage_": model.coupling_shrinkage_,
            "n_factors_": model.n_factors_,
            "shrinkage_": getattr(model, "shrinkage_", None),
            "duration_log_std_": getattr(model, "duration_log_std_", None),
            **speed_fields(model), "component_labels_": label_field(model),
            "variance_scale_": float(getattr(model, "variance_scale_", 1.0)),
            "pooling_": getattr(model, "pooling_", None),
            "noise_scale_": float(getattr(model, "noise_scale_", 1.0)),
            "band_noise_scale_": getattr(model, "band_noise_scale_", None),
            "timing_reg_scale_": float(getattr(model, "timing_reg_scale_", 1.0)),
            "timing_noise_scale_": float(getattr(model, "timing_noise_scale_", 1.0)),
            "timing_temperature_": float(getattr(model, "timing_temperature_", 1.0)),
            "dtype": str(model.dtype).replace("torch.", "")}


def save_model(model, path) -> None:
    """Write ``model`` to ``path`` atomically (temp file + rename, umask respected).

    Args:
        model: a :class:`~torchpromp.InteractionProMP` (``InteractionProMP.save`` refuses
            an unfitted one).
        path: destination file.
    """
    meta = json.dumps(model_metadata(model))
    state = {b: getattr(model, b).detach().cpu().clone() for b in BUFFERS}
    payload = {"format": FORMAT, "metadata": meta, "state": state,
               "sha256": checksum(meta, state)}
    atomic_write(path, lambda tmp: torch.save(payload, tmp))


def _read(path: Path):
    if not path.exists():
        raise FileNotFoundError(f"InteractionProMP.load: no such file {str(path)!r}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        # torch's text advises loading untrusted files with weights_only=False; name only
        # the object it refused (a model file holds tensors, strings and numbers only)
        found = re.search(r"(?:Unsupported global: GLOBAL|unsupported GLOBAL) ([^\s,]+)", str(err))
        if found:
            raise ModelFileError(f"InteractionProMP.load: {str(path)!r} is not a torchpromp "
                                 "model file; refused to unpickle it (it holds Python objects "
                                 f"such as {found.group(1)}, and unpickling those can run "
                                 "code)") from None
        raise ModelFileError(f"InteractionProMP.load: {str(path)!r} is truncated or not a "
                             "torchpromp model file "
                             f"({(str(err) or repr(err)).splitlines()[0]})") from None
    except Exception as err:  # noqa: BLE001 - any failure of a damaged zip/pickle stream
        raise ModelFileError(f"InteractionProMP.load: {str(path)!r} is truncated or not a "
                             "torchpromp model file "
                             f"({(str(err) or repr(err)).splitlines()[0]})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ModelFileError(f"InteractionProMP.load: {str(path)!r} is not a torchpromp model "
                             "file (no torchpromp format marker)")
    return payload


def check_mixture_parameters(fail, weights, means, covariances,
                             names=("weights_", "means_", "covariances_")) -> None:
    """The invariants of mixture parameters: weights positive and summing to 1 (within
    1e-6), finite means, finite symmetric positive definite covariances (one Cholesky).

    Args:
        fail: ``fail(field, why)`` raises the caller's error.
        weights: ``(K,)``.
        means: ``(K, d)``.
        covariances: ``(K, d, d)``.
        names: the three field names used in the messages.
    """
    w = weights.detach().double()
    if not bool(torch.isfinite(w).all()) or bool((w <= 0).any()) or \
            abs(float(w.sum()) - 1.0) > 1e-6:
        fail(names[0], f"mixture weights must be positive and sum to 1, got {w.tolist()}")
    if not bool(torch.isfinite(means).all()):
        fail(names[1], "contains NaN or inf")
    cov = covariances.double()
    if not bool(torch.isfinite(cov).all()):
        fail(names[2], "contains NaN or inf")
    asym = (cov - cov.transpose(-1, -2)).abs().amax()
    if float(asym) > 1e-8 * float(cov.abs().amax().clamp_min(1e-300)):
        fail(names[2], f"not symmetric (largest asymmetry {float(asym):.3g})")
    _, info = torch.linalg.cholesky_ex(cov)
    if bool((info > 0).any()):
        fail(names[2], f"component {int((info > 0).nonzero()[0])} is not positive definite")


def check_model_state(fail, meta: dict, state: dict) -> None:
    """Shapes of the buffers against the metadata, and the values' invariants.

    Args:
        fail: ``fail(field, why)`` raises the caller's error.
        meta: the metadata (:func:`model_metadata`).
        state: buffer name -> tensor (every name of :data:`BUFFERS`).
    """
    K = meta["config"].get("n_components") if isinstance(meta["config"], dict) else None
    N = meta["basis"].get("n_basis") if isinstance(meta["basis"], dict) else None
    if not isinstance(K, int) or not isinstance(N, int):
        fail("config", f"n_components ({K!r}) and n_basis ({N!r}) must be integers")
    D = len(meta["dof_names"])
    fitted = state["means_"].numel() > 0
    if not fitted:
        return
    d = D * N
    shapes = {"weights_": (K,), "means_": (K, d), "covariances_": (K, d, d), "reg_": (d,),
              "obs_noise_": (D,), "velocity_noise_": (D,), "duration_": ()}
    for name, shape in shapes.items():
        if tuple(state[name].shape) != shape:
            fail(name, f"shape {tuple(state[name].shape)} does not match the metadata "
                       f"(K={K}, D={D}, N={N}: expected {shape})")
    if state["residual_var_"].numel() not in (0, D):
        fail("residual_var_", f"has {state['residual_var_'].numel()} entries for {D} DoFs")
    check_mixture_parameters(fail, state["weights_"], state["means_"], state["covariances_"])
    for name in ("reg_", "obs_noise_", "velocity_noise_", "duration_",
                 "residual_var_"):
        if not bool(torch.isfinite(state[name]).all()):
            fail(name, "contains NaN or inf")
    for name in ("reg_", "obs_noise_", "velocity_noise_", "residual_var_"):
        if bool((state[name] < 0).any()):
            fail(name, "contains negative variances")
    if not float(state["duration_"]) > 0:
        fail("duration_", f"must be > 0, got {float(state['duration_'])}")
    obs = meta["observed"]
    if not isinstance(obs, list) or not all(isinstance(i, int) and not isinstance(i, bool) and 0 <= i < D for i in obs) \
            or len(set(obs)) != len(obs):
        fail("observed", f"must be distinct DoF indices in [0, {D}), got {obs}")


def load_model(cls, path, map_location="cpu"):
    """Read and verify a model file written by :func:`save_model`.

    Args:
        cls: the model class to build (:class:`~torchpromp.InteractionProMP`).
        path: the file.
        map_location: device of the loaded model.

    Returns:
        the model.
    """
    path = Path(path)
    payload = _read(path)

    def fail(field, why):
        raise ModelFileError(f"InteractionProMP.load: {str(path)!r}, field {field!r}: {why}")

    meta_str, state = payload.get("metadata"), payload.get("state")
    if not isinstance(meta_str, str):
        fail("metadata", "missing or not a string")
    if not isinstance(state, dict):
        fail("state", "missing or not a dict of tensors")
    stored = payload.get("sha256")
    if stored is not None and stored != checksum(meta_str, state):
        fail("sha256", "checksum mismatch: the file was modified or damaged after saving")
    try:
        meta = json.loads(meta_str)
    except json.JSONDecodeError as err:
        fail("metadata", f"not valid JSON ({err})")
    if not isinstance(meta, dict):
        fail("metadata", "not a JSON object")
    for key in ("config", "basis", "dof_names", "observed", "converged_", "n_iter_",
                "lower_bound_", "dtype"):
        if key not in meta:
            fail(key, "missing from the metadata")
    if meta["dtype"] not in DTYPES:
        fail("dtype", f"unknown dtype {meta['dtype']!r}; expected one of {sorted(DTYPES)}")
    dtype = DTYPES[meta["dtype"]]
    if not isinstance(meta["dof_names"], list) or \
            not all(isinstance(n, str) for n in meta["dof_names"]):
        fail("dof_names", "must be a list of strings")
    for b in BUFFERS:
        t = state.get(b)
        if t is None and b == "residual_var_":          # files of version 1
            state[b] = torch.empty(0)
            continue
        if not isinstance(t, torch.Tensor):
            fail(b, "missing or not a tensor")
    try:
        model = cls(**meta["config"], dtype=dtype)
        model.basis_module = RBFBasis(**meta["basis"]).to(dtype)
    except (TypeError, ValueError) as err:
        fail("config", str(err))
    if model.n_basis != meta["config"]["n_basis"]:
        fail("basis", "n_basis differs from the config")
    check_model_state(fail, meta, state)
    for b in BUFFERS:
        setattr(model, b, state[b].to(dtype))
    restore_metadata(fail, model, meta)
    return model.to(map_location)


def restore_metadata(fail, model, meta: dict) -> None:
    """Set a model's DoFs and scalar fitted attributes from checked metadata.

    Args:
        fail: ``fail(field, why)`` raises the caller's error.
        model: the :class:`~torchpromp.InteractionProMP` to update.
        meta: the metadata (:func:`model_metadata`).
    """
    model.dof_names, model.observed = list(meta["dof_names"]), list(meta["observed"])
    try:
        model.converged_ = bool(meta["converged_"])
        model.n_iter_ = int(meta["n_iter_"])
        model.lower_bound_ = float(meta["lower_bound_"])
        model.reg_covar_ = meta.get("reg_covar_")
        model.coupling_shrinkage_ = meta.get("coupling_shrinkage_")
        q = meta.get("n_factors_")
        model.n_factors_ = None if q is None else int(q)
    except (TypeError, ValueError) as err:
        fail("converged_/n_iter_/lower_bound_", str(err))
    rho = meta.get("shrinkage_")                         # absent in older files: None
    if rho is not None and (not isinstance(rho, list) or not all(
            isinstance(r, (int, float)) and not isinstance(r, bool) and 0 <= r <= 1
            for r in rho)):
        fail("shrinkage_", f"must be null or a list of numbers in [0, 1], got {rho!r}")
    model.shrinkage_ = None if rho is None else [float(r) for r in rho]
    s = meta.get("duration_log_std_")                    # absent in older files: unknown
    if s is not None and (isinstance(s, bool) or not isinstance(s, (int, float))
                          or not 0 < s <= MAX_LOG_STD):
        fail("duration_log_std_", f"must be null or a number in (0, {MAX_LOG_STD:g}] (the "
                                  f"spread of the log durations), got {s!r}")
    model.duration_log_std_ = None if s is None else float(s)
    speeds = [meta.get("speed_log_means_"), meta.get("speed_log_stds_")]   # absent: shared
    for (name, low), v in zip(SPEED_FIELDS, speeds):
        if v is not None and not (isinstance(v, list) and speed_values_ok(v, model.n_components,
                                                                          low)):
            fail(name, f"must be null or a list of {model.n_components} numbers in "
                       f"({low:g}, {MAX_LOG_STD:g}], got {v!r}")
    if (speeds[0] is None) != (speeds[1] is None):
        fail("speed_log_means_/speed_log_stds_", "must both be given or both be null")
    model.speed_log_means_, model.speed_log_stds_ = [
        None if v is None else [float(x) for x in v] for v in speeds]
    model.component_labels_ = check_label_field(fail, meta.get("component_labels_"),
                                                model.n_components)
    pooling = meta.get("pooling_")                   # absent (older files): not chosen
    if pooling is not None and (isinstance(pooling, bool) or not isinstance(
            pooling, (int, float)) or not (math.isfinite(pooling) and pooling >= 0)):
        fail("pooling_", f"must be null or a finite number >= 0, got {pooling!r}")
    model.pooling_ = None if pooling is None else float(pooling)
    band = meta.get("band_noise_scale_")             # absent (older files): the noise's
    if band is not None and (isinstance(band, bool) or not isinstance(
            band, (int, float)) or not (math.isfinite(band) and band > 0)):
        fail("band_noise_scale_", f"must be null or a positive finite number, got {band!r}")
    model.band_noise_scale_ = None if band is None else float(band)
    for name, low in (("variance_scale_", 1.0), ("noise_scale_", 0.0),   # absent: 1
                      ("timing_reg_scale_", 0.0), ("timing_noise_scale_", 0.0),
                      ("timing_temperature_", 0.0)):
        c = meta.get(name, 1.0)
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not (
                math.isfinite(c) and (c >= low if low else c > 0)):
            want = "a finite number >= 1" if low else "a positive finite number"
            fail(name, f"must be {want}, got {c!r}")
        setattr(model, name, float(c))


#: the ``state_dict()`` key of the metadata (``nn.Module``'s extra-state key)
EXTRA_STATE = "_extra_state"


def metadata_tensor(model) -> torch.Tensor:
    """:func:`model_metadata` as UTF-8 JSON bytes in a ``uint8`` tensor ``(n_bytes,)``: the
    model's extra state in ``state_dict()``, so that every entry of the state dict is a
    tensor (``torch.equal``, ``torch.load(weights_only=True)``, checkpoints) and a fresh
    model can ``load_state_dict`` it.

    Args:
        model: a :class:`~torchpromp.InteractionProMP`.

    Returns:
        ``(n_bytes,)`` uint8 CPU tensor.
    """
    raw = json.dumps(model_metadata(model), sort_keys=True).encode()
    return torch.frombuffer(bytearray(raw), dtype=torch.uint8).clone()


def metadata_from_tensor(fail, data) -> dict:
    """The metadata dict of :func:`metadata_tensor`, checked.

    Args:
        fail: ``fail(field, why)`` raises the caller's error.
        data: the ``uint8`` tensor.

    Returns:
        the metadata dict.
    """
    if not isinstance(data, torch.Tensor) or data.dtype != torch.uint8 or data.ndim != 1:
        fail(EXTRA_STATE, "not the metadata of a torchpromp InteractionProMP (expected a uint8 "
                          "tensor of JSON bytes)")
    try:
        meta = json.loads(bytes(data.cpu().tolist()).decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        fail(EXTRA_STATE, f"not valid JSON ({err})")
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        fail(EXTRA_STATE, "not the metadata of a torchpromp InteractionProMP")
    for key in ("config", "basis", "dof_names", "observed", "converged_", "n_iter_",
                "lower_bound_", "dtype"):
        if key not in meta:
            fail(key, "missing from the metadata")
    return meta


def prepare_state_dict_load(model, state_dict, prefix: str = "") -> None:
    """Check a ``state_dict`` before ``load_state_dict`` copies it into ``model``, and give
    the model's buffers the shapes of the state (a fresh model has empty ones).

    Registered as the model's ``load_state_dict`` pre-hook. The state must come from a
    model of the same ``n_components`` and ``n_basis`` (anything else is refused with the
    configuration to build instead); the basis is rebuilt from the state's metadata and the
    tensors pass the checks of :meth:`InteractionProMP.load`. A state dict without the
    metadata entry is left to ``load_state_dict`` (a missing key when ``strict``).

    Args:
        model: the :class:`~torchpromp.InteractionProMP` being loaded into.
        state_dict: the state dict.
        prefix: the model's key prefix in ``state_dict``.

    Raises:
        ValueError: a state of another configuration, or tensors that fail the checks.
    """
    if prefix + EXTRA_STATE not in state_dict:
        return

    def fail(field, why):
        raise ValueError(f"InteractionProMP.load_state_dict: field {field!r}: {why}")

    meta = metadata_from_tensor(fail, state_dict[prefix + EXTRA_STATE])
    cfg = meta["config"] if isinstance(meta["config"], dict) else {}
    for key in ("n_components", "n_basis"):
        if cfg.get(key) != getattr(model, key):
            fail(key, f"the state is of a model with {key}={cfg.get(key)}, this one has "
                      f"{getattr(model, key)}; build InteractionProMP(**config) with the "
                      f"state's config {cfg} and load into that")
    state = {b: state_dict.get(prefix + b) for b in BUFFERS}
    if not all(isinstance(t, torch.Tensor) for t in state.values()):
        return                                   # load_state_dict reports the missing keys
    check_model_state(fail, meta, state)
    try:
        basis = RBFBasis(**meta["basis"])
    except (TypeError, ValueError) as err:
        fail("basis", str(err))
    model.basis_module = basis.to(dtype=model.dtype, device=model.device)
    for b, t in state.items():
        if tuple(getattr(model, b).shape) != tuple(t.shape):
            setattr(model, b, torch.empty(t.shape, dtype=model.dtype, device=model.device))
