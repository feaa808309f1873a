"""Tampered model files: none may load silently with different parameters.

Bit flips (200 seeded), truncations, metadata edited with a recomputed checksum and foreign
pickles either raise a ``ValueError`` (``ModelFileError``) naming the file, or load a model
whose state equals the saved one.
"""

from __future__ import annotations

import io
import json
import os
import pickle

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.model.serialization import BUFFERS, ModelFileError, checksum

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def saved(one_thread, make_two_task_demos, tmp_path_factory):
    model = tp.InteractionProMP(n_components=2, n_basis=6, reg_covar=1e-2, obs_noise=1e-3,
                                n_init=1).fit(make_two_task_demos(seed=1))
    path = tmp_path_factory.mktemp("tamper") / "m.pt"
    model.save(path)
    return model, path, path.read_bytes()


def _same(a, b) -> bool:
    return all(torch.equal(getattr(a, n), getattr(b, n)) for n in BUFFERS) and \
        a.dof_names == b.dof_names and a.observed == b.observed and \
        a.get_params() == b.get_params() and a.n_iter_ == b.n_iter_


def _load_or_error(path, model):
    """``"error"`` (a ValueError naming the file) or ``"same"``; fails on a silent change."""
    try:
        back = tp.InteractionProMP.load(path)
    except ValueError as err:
        assert str(path) in str(err)
        return "error"
    assert _same(back, model), "a damaged file loaded with different parameters"
    return "same"


def test_bit_flips_never_load_with_other_parameters(saved, tmp_path):
    model, _, raw = saved
    rng = np.random.default_rng(0)
    path = tmp_path / "flip.pt"
    outcomes = []
    for _ in range(200):
        data = bytearray(raw)
        pos = int(rng.integers(len(data)))
        data[pos] ^= 1 << int(rng.integers(8))
        path.write_bytes(bytes(data))
        outcomes.append(_load_or_error(path, model))
    assert outcomes.count("error") > 100          # most flips are caught, none is silent


@pytest.mark.parametrize("fraction", [0.0, 0.1, 0.5, 0.9, 0.999])
def test_truncated_files_are_refused(saved, tmp_path, fraction):
    _, _, raw = saved
    path = tmp_path / "cut.pt"
    path.write_bytes(raw[: int(len(raw) * fraction)])
    with pytest.raises(ModelFileError, match="cut.pt"):
        tp.InteractionProMP.load(path)


def _resave(path, src, edit_meta=None, edit_state=None, fix_checksum=True):
    payload = torch.load(src, weights_only=True)
    meta = json.loads(payload["metadata"])
    if edit_meta:
        edit_meta(meta)
    payload["metadata"] = json.dumps(meta)
    if edit_state:
        edit_state(payload["state"])
    if fix_checksum:
        payload["sha256"] = checksum(payload["metadata"], payload["state"])
    torch.save(payload, path)


def _set(key, value):
    def edit(d):
        d[key] = value
    return edit


def _set_cfg(key, value):
    def edit(d):
        d["config"][key] = value
    return edit


def _drop(key):
    def edit(d):
        d.pop(key)
    return edit


@pytest.mark.parametrize(("edit", "field"), [
    (_set_cfg("n_components", 3), "weights_"),
    (_set_cfg("n_components", 2.5), "config"),
    (_set_cfg("n_basis", 7), "basis"),
    (_set("dof_names", ["h", "r1"]), "weights_|means_"),
    (_set("dof_names", [1, 2, 3]), "dof_names"),
    (_set("observed", [7]), "observed"),
    (_set("observed", True), "observed"),
    (_set("observed", [0, 0]), "observed"),
    (_set("dtype", "float16"), "dtype"),
    (_drop("converged_"), "converged_"),
    (_drop("config"), "config"),
    (_set("n_iter_", "many"), "n_iter_"),
    (_set("basis", {"n_basis": 6, "width": -1.0}), "config|basis"),
    (_set("variance_scale_", 0.5), "variance_scale_"),
    (_set("variance_scale_", "large"), "variance_scale_"),
    (_set("noise_scale_", -1.0), "noise_scale_"),
    (_set("band_noise_scale_", 0.0), "band_noise_scale_"),
    (_set("band_noise_scale_", True), "band_noise_scale_"),
    (_set("component_labels_", [0]), "component_labels_"),
    (_set("component_labels_", [True, 1]), "component_labels_"),
    (_set("component_labels_", "plate"), "component_labels_"),
])
def test_edited_metadata_with_a_valid_checksum_is_refused(saved, tmp_path, edit, field):
    _, src, _ = saved
    path = tmp_path / "edit.pt"
    _resave(path, src, edit_meta=edit)
    with pytest.raises(ModelFileError, match=f"edit.pt.*({field})"):
        tp.InteractionProMP.load(path)


@pytest.mark.parametrize(("name", "value", "field"), [
    ("weights_", torch.tensor([float("nan"), 0.5]), "weights_"),
    ("weights_", torch.tensor([-0.5, 1.5]), "weights_"),
    ("weights_", torch.tensor([0.3, 0.3]), "weights_"),
    ("means_", None, "means_"),
    ("covariances_", None, "covariances_"),
    ("obs_noise_", torch.tensor([-1.0, 1.0, 1.0]), "obs_noise_"),
    ("duration_", torch.tensor(0.0), "duration_"),
    ("covariances_", torch.zeros(3), "covariances_"),
])
def test_edited_tensors_with_a_valid_checksum_are_refused(saved, tmp_path, name, value, field):
    _, src, _ = saved
    path = tmp_path / "state.pt"

    def edit(state):
        if value is not None:
            state[name] = value.double()
        elif name == "means_":
            state[name] = state[name].clone()
            state[name][0, 0] = float("nan")
        else:                                     # an indefinite covariance
            state[name] = state[name].clone()
            state[name][0] = -state[name][0]
    _resave(path, src, edit_state=edit)
    with pytest.raises(ModelFileError, match=f"state.pt.*{field}"):
        tp.InteractionProMP.load(path)


def test_edit_without_a_new_checksum_is_a_checksum_error(saved, tmp_path):
    _, src, _ = saved
    path = tmp_path / "nochk.pt"

    def scale(state):
        state["means_"] = state["means_"] * 1.0001
    _resave(path, src, edit_state=scale, fix_checksum=False)
    with pytest.raises(ModelFileError, match="sha256"):
        tp.InteractionProMP.load(path)


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > /dev/null",))


@pytest.mark.parametrize("payload", ["evil", "dict", "tensor", "list"])
def test_foreign_pickles_are_refused_and_nothing_runs(tmp_path, payload, monkeypatch):
    path = tmp_path / "foreign.pt"
    obj = {"evil": _Evil(), "dict": {"weights_": torch.ones(2)}, "tensor": torch.ones(3),
           "list": [1, 2, 3]}[payload]
    if payload == "evil":
        buf = io.BytesIO()
        pickle.dump(obj, buf, protocol=2)
        path.write_bytes(buf.getvalue())
    else:
        torch.save(obj, path)
    ran = []
    monkeypatch.setattr(os, "system", lambda *a: ran.append(a))
    with pytest.raises(ModelFileError, match="foreign.pt"):
        tp.InteractionProMP.load(path)
    assert ran == []
