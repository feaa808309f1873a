"""Reliability of the data side: atomic umask-safe saving, damaged files, bundled data."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.data import (
    Demonstrations,
    atomic_write,
    available_datasets,
    demonstrations_from_csv_dir,
    load_dataset,
    save_csv_dir,
)
from torchpromp.data.atomic import STALE_AFTER_S

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def demos():
    g = torch.Generator().manual_seed(0)
    trajs = [torch.randn(T, 2, generator=g, dtype=torch.float64) for T in (5, 7, 6)]
    return Demonstrations(trajs, dof_names=["a", "b"], observed=[0], labels=[0, 1, 0])


@pytest.fixture
def umask():
    old = os.umask(0o022)
    os.umask(old)

    def set_(m):
        os.umask(m)

    yield set_
    os.umask(old)


def _tmp_files(folder: Path):
    return [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]


# ------------------------------------------------------------------ atomic writer
@pytest.mark.parametrize(("mask", "mode"), [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_saved_file_mode_follows_umask_and_umask_unchanged(tmp_path, demos, umask, mask, mode):
    umask(mask)
    demos.save(tmp_path / "d.npz")
    save_csv_dir(demos, tmp_path / "csv")
    atomic_write(tmp_path / "x.txt", lambda p: Path(p).write_text("hi"))
    assert os.umask(mask) == mask  # unchanged by the saves
    for f in [tmp_path / "d.npz", tmp_path / "x.txt", *(tmp_path / "csv").iterdir()]:
        assert (f.stat().st_mode & 0o777) == mode, f


def test_atomic_write_never_calls_umask(tmp_path, demos, monkeypatch):
    def boom(*a):
        raise AssertionError("os.umask called")

    monkeypatch.setattr(os, "umask", boom)
    demos.save(tmp_path / "d.npz")
    save_csv_dir(demos, tmp_path / "csv")
    assert len(Demonstrations.load(tmp_path / "d.npz")) == 3


def test_failed_save_keeps_old_file_and_no_temp(tmp_path, demos):
    path = tmp_path / "d.npz"
    demos.save(path)
    before = path.read_bytes()

    def half(tmp):
        Path(tmp).write_bytes(b"partial")
        raise RuntimeError("killed midway")

    with pytest.raises(RuntimeError, match="midway"):
        atomic_write(path, half)
    assert path.read_bytes() == before and _tmp_files(tmp_path) == []
    # and through Demonstrations.save: a value that cannot be written
    bad = demos[:2]
    bad.dof_names = None  # json/np fail while the temp file is being written
    with pytest.raises(TypeError):
        bad.save(path)
    assert path.read_bytes() == before and _tmp_files(tmp_path) == []


def test_disk_full_message_names_file(tmp_path):
    path = tmp_path / "model.pt"
    path.write_text("old")

    def full(tmp):
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError, match="disk full") as info:
        atomic_write(path, full)
    assert str(path) in str(info.value) and info.value.errno == errno.ENOSPC
    assert path.read_text() == "old" and _tmp_files(tmp_path) == []


def test_temp_name_and_stale_sweep(tmp_path):
    path = tmp_path / "d.npz"
    seen = []
    atomic_write(path, lambda p: seen.append(Path(p).name) or Path(p).write_text("x"))
    assert seen[0].startswith(".d.npz.") and seen[0].endswith(".tmp")
    stale, fresh, other = (tmp_path / ".d.npz.dead1.tmp", tmp_path / ".d.npz.live2.tmp",
                           tmp_path / ".e.npz.dead3.tmp")
    for f in (stale, fresh, other):
        f.write_text("junk")
    old = time.time() - STALE_AFTER_S - 60
    os.utime(stale, (old, old))
    os.utime(other, (old, old))
    atomic_write(path, lambda p: Path(p).write_text("y"))
    assert not stale.exists() and fresh.exists() and other.exists()
    assert path.read_text() == "y"


def test_model_side_signature(tmp_path):
    calls = []
    atomic_write(str(tmp_path / "sub" / "f.bin"), lambda p: calls.append(isinstance(p, str))
                 or torch.save({"a": 1}, p))
    assert calls == [True] and torch.load(tmp_path / "sub" / "f.bin") == {"a": 1}


# ------------------------------------------------------------------ damaged npz files
def _rewrite(path: Path, edit):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    edit(arrays)
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def test_truncated_npz_is_value_error_naming_file(tmp_path, demos):
    path = tmp_path / "d.npz"
    demos.save(path)
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 10, 30):
        path.write_bytes(data[:cut])
        with pytest.raises(ValueError, match="d.npz") as info:
            Demonstrations.load(path)
        assert not isinstance(info.value, zipfile.BadZipFile)


def _set_meta(arrays, **changes):
    meta = json.loads(bytes(arrays["meta"]).decode())
    meta.update(changes)
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)


@pytest.mark.parametrize(("change", "field"), [
    ({"dof_names": "ab"}, "dof_names"), ({"observed": None}, "observed"),
    ({"n_demos": "3"}, "n_demos"), ({"format": "x"}, "format"), ({"version": 99}, "version"),
    ({"sources": [1, 2, 3]}, "sources"), ({"dof_names": ["a"]}, "dof_names"),
    ({"observed": [5]}, "observed"),
])
def test_edited_meta_is_value_error_naming_file_and_field(tmp_path, demos, change, field):
    path = tmp_path / "d.npz"
    demos.save(path)
    _rewrite(path, lambda a: _set_meta(a, **change))
    with pytest.raises(ValueError, match="d.npz") as info:
        Demonstrations.load(path)
    assert field in str(info.value) or (field == "dof_names" and "DoFs" in str(info.value))


def test_meta_not_an_object_or_missing_field(tmp_path, demos):
    path = tmp_path / "d.npz"
    demos.save(path)
    _rewrite(path, lambda a: a.__setitem__("meta", np.frombuffer(b"[1, 2]", dtype=np.uint8)))
    with pytest.raises(ValueError, match="d.npz.*not an object"):
        Demonstrations.load(path)
    demos.save(path)

    def drop(a):
        meta = json.loads(bytes(a["meta"]).decode())
        del meta["dof_names"]
        a["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)

    _rewrite(path, drop)
    with pytest.raises(ValueError, match="'dof_names' is missing"):
        Demonstrations.load(path)


@pytest.mark.parametrize("n", [1, 2, 4])
def test_edited_n_demos_does_not_drop_demos(tmp_path, demos, n):
    path = tmp_path / "d.npz"
    demos.save(path)
    _rewrite(path, lambda a: _set_meta(a, n_demos=n))
    with pytest.raises(ValueError, match=rf"d.npz.*'n_demos' is {n} but the file holds 3"):
        Demonstrations.load(path)


# ------------------------------------------------------------------ CSV
def test_non_utf8_csv_names_file(tmp_path):
    (tmp_path / "a.csv").write_bytes(b"time,x\n0,1\n1,2\n")
    (tmp_path / "b.csv").write_bytes("time,\xe9t\xe9\n0,1\n1,2\n".encode("latin-1"))
    with pytest.raises(ValueError, match=r"b\.csv.*UTF-8"):
        demonstrations_from_csv_dir(tmp_path)


def test_save_csv_dir_refuses_foreign_csv_files(tmp_path, demos):
    (tmp_path / "other.csv").write_text("time,a,b\n0,1,2\n1,2,3\n")
    with pytest.raises(ValueError, match=r"other\.csv.*extra demos"):
        save_csv_dir(demos, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.csv"]
    # a smaller save over a larger one would leave stale demo files: refused too
    save_csv_dir(demos, tmp_path / "run")
    with pytest.raises(ValueError, match="demo_002.csv"):
        save_csv_dir(demos[:2], tmp_path / "run")
    save_csv_dir(demos, tmp_path / "run")  # same names: replaced
    assert len(demonstrations_from_csv_dir(tmp_path / "run")) == 3


# ------------------------------------------------------------------ arguments
def test_negative_stride_views_are_accepted_and_copied():
    a = np.arange(30, dtype=np.float64).reshape(3, 5, 2)
    t = np.linspace(1.0, 0.0, 5)[::-1]
    d = Demonstrations(a[:, ::-1], [t, t, t], labels=np.array([2, 1, 0])[::-1])
    torch.testing.assert_close(d.trajectories[0], torch.from_numpy(a[0, ::-1].copy()))
    assert d.labels.tolist() == [0, 1, 2]
    d2 = Demonstrations([a[0][::-1, ::-1]])
    assert d2.trajectories[0][0].tolist() == [9.0, 8.0]


def test_negative_labels_are_rejected():
    t = torch.linspace(0, 1, 5, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"label -1 at position 1 is negative"):
        Demonstrations([torch.zeros(5, 2)] * 3, [t] * 3, labels=[0, -1, 1])


def test_fractional_labels_are_rejected_not_truncated():
    y = [np.zeros((3, 1))] * 3
    with pytest.raises(ValueError, match=r"labels: label 1\.5"):
        Demonstrations(y, labels=[0.0, 1.5, 2.0])
    assert Demonstrations(y, labels=[0.0, 1.0, 2.0]).labels.tolist() == [0, 1, 2]
    with pytest.raises(ValueError, match="non-finite"):
        Demonstrations(y, labels=[0.0, np.nan, 2.0])
    with pytest.raises(TypeError, match="labels"):
        Demonstrations(y, labels=[None, 1, 2])
    # task names are labels too (tests/unit/test_component_labels.py)
    assert Demonstrations(y, labels=["b", "a", "b"]).labels.tolist() == [1, 0, 1]


@pytest.mark.parametrize(("obs", "err"), [(True, TypeError), ([True], TypeError),
                                          ([1.7], ValueError), ([None], TypeError),
                                          (1.5, ValueError)])
def test_bad_observed_names_the_argument(obs, err):
    with pytest.raises(err, match="observed"):
        Demonstrations([np.zeros((3, 2))], observed=obs)


def test_resolve_dofs_names_the_argument():
    from torchpromp.data import resolve_dofs

    with pytest.raises(ValueError, match=r"dofs: DoF index 1\.7 is not an integer"):
        resolve_dofs([1.7], ["a", "b"])
    assert resolve_dofs([1.0, "a"], ["a", "b"]) == [1, 0]
    assert resolve_dofs(np.array([1]), ["a", "b"]) == [1]


# ------------------------------------------------------------------ bundled data
def test_bundled_by_name_and_documented_path_from_any_directory(tmp_path, monkeypatch):
    assert "toolbox" in available_datasets()
    a = load_dataset("toolbox")
    assert len(a) == 48 and a.n_dofs == 10
    monkeypatch.chdir(tmp_path)
    for ref in ("toolbox", "data/toolbox.npz", Path("data") / "toolbox.npz"):
        b = Demonstrations.load(ref)
        assert len(b) == 48 and all(torch.equal(x, y) for x, y in
                                    zip(a.trajectories, b.trajectories))
    with pytest.raises(FileNotFoundError, match="toolbox"):
        Demonstrations.load("data/no_such.npz")
    with pytest.raises(ValueError, match="available"):
        load_dataset("nope")


def test_existing_file_wins_over_bundled_name(tmp_path, demos, monkeypatch):
    monkeypatch.chdir(tmp_path)
    demos.save(tmp_path / "toolbox.npz")
    assert len(Demonstrations.load("toolbox.npz")) == 3


def test_no_duplicate_copies_in_repository():
    assert not (ROOT / "data" / "toolbox.npz").exists()
    assert not (ROOT / "data" / "robots").exists()
    assert (ROOT / "torchpromp" / "data" / "toolbox.npz").is_file()


def test_data_package_has_no_import_cycle():
    code = ("import sys, importlib\n"
            "for m in ['csv', 'lasa', 'npz', 'atomic', 'registry', 'validation']:\n"
            "    importlib.import_module('torchpromp.data.' + m)\n"
            "import torchpromp.data.demonstrations as d\n"
            "import torchpromp.data.rest as r\n"
            "import torchpromp.data.loaders as lo\n"
            "import torchpromp.data.formats as f\n"
            "assert f.save_csv_dir is lo.save_csv_dir\n"
            "assert f.demonstrations_from_csv_dir is d.demonstrations_from_csv_dir\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
    assert tp.io.demonstrations_from_csv_dir is demonstrations_from_csv_dir


def test_every_file_the_package_writes_goes_through_atomic_write():
    """The README's promise: no module of the package writes a file except through
    torchpromp.data.atomic (results, reports, sweep tables, figures, records, models)."""
    import re

    direct = re.compile(r"\.write_text\(|\.write_bytes\(|\.savefig\(|open\([^)]*['\"][wa]b?['\"]")
    offenders = []
    for py in sorted((ROOT / "torchpromp").rglob("*.py")):
        if py.name == "atomic.py":                                   # the writer itself
            continue
        text = py.read_text()
        for num, line in enumerate(text.splitlines(), 1):
            if direct.search(line) and "tmp" not in line:
                offenders.append(f"{py.relative_to(ROOT)}:{num}: {line.strip()}")
    assert offenders == []


def test_a_figure_whose_save_fails_keeps_the_old_file(tmp_path):
    pytest.importorskip("matplotlib")
    from torchpromp.pipeline.plotting import pyplot, save_figure

    plt = pyplot()
    path = tmp_path / "fig.png"
    save_figure(plt.figure(), path)
    before = path.read_bytes()
    assert before[:8] == b"\x89PNG\r\n\x1a\n"              # the format from the suffix
    fig = plt.figure()

    def half(tmp, **kwargs):
        Path(tmp).write_bytes(b"partial")
        raise RuntimeError("renderer failed")

    fig.savefig = half
    with pytest.raises(RuntimeError, match="renderer failed"):
        save_figure(fig, path)
    assert path.read_bytes() == before and _tmp_files(tmp_path) == []
    save_figure(plt.figure(), tmp_path / "fig.svg")
    assert b"<svg" in (tmp_path / "fig.svg").read_bytes()[:500]
    save_figure(plt.figure(), tmp_path / "fig.v1")                  # unknown suffix: PNG
    assert (tmp_path / "fig.v1").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
