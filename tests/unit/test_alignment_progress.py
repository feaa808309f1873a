"""Progress bars of the alignment (issue 11): counted steps, the off switches, no pipeline
import from the alignment layer."""

from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp import progress
from torchpromp.alignment import dtw, smooth

pytestmark = pytest.mark.usefixtures("one_thread")


def warped_pair(T=(40, 55)):
    """Two smooth 2-DoF demos, the second a time-warped copy of the first."""
    out = []
    for n in T:
        z = np.linspace(0, 1, n) ** (1.0 if n == T[0] else 1.3)
        out.append(torch.tensor(np.stack([np.sin(3 * z), z ** 2], 1)))
    return out


class Recorder:
    """Wraps progress_bar: real bars (tqdm, drawn into a buffer at once), kept for checks."""

    def __init__(self):
        self.bars, self.calls = [], []

    def __call__(self, total, desc, enabled=True, rank=None, unit="it", delay=None):
        self.calls.append((total, desc, enabled))
        bar = progress.progress_bar(total, desc, enabled=enabled, rank=rank, unit=unit,
                                    delay=0.0)
        if hasattr(bar, "fp"):
            bar.fp = io.StringIO()
        self.bars.append(bar)
        return bar


@pytest.mark.parametrize("method, module, total", [("smooth", smooth, 30), ("dtw", dtw, None)])
def test_align_bar_counts_every_step(monkeypatch, method, module, total):
    pytest.importorskip("tqdm")
    rec = Recorder()
    monkeypatch.setattr(module, "progress_bar", rec)
    trajs = warped_pair()
    kw = {"n_iter": 30} if method == "smooth" else {}
    tp.align(trajs, method=method, **kw)
    (bar,) = rec.bars
    expected = total if total is not None else trajs[0].shape[0] + trajs[1].shape[0] - 2
    assert bar.total == bar.n == expected
    assert not isinstance(bar, progress.NullBar)          # a real tqdm bar was drawn
    assert method in rec.calls[0][1]


@pytest.mark.parametrize("method, module", [("smooth", smooth), ("dtw", dtw)])
def test_progress_false_and_global_switch_turn_it_off(monkeypatch, method, module):
    rec = Recorder()
    monkeypatch.setattr(module, "progress_bar", rec)
    trajs = warped_pair()
    kw = {"n_iter": 5} if method == "smooth" else {}
    _, wa = tp.align(trajs, method=method, progress=False, **kw)
    assert rec.calls[-1][2] is False and isinstance(rec.bars[-1], progress.NullBar)
    with progress.progress_switch(False):
        _, wb = tp.align(trajs, method=method, **kw)
    assert isinstance(rec.bars[-1], progress.NullBar)
    assert progress.progress_enabled()                    # restored after the block
    for x, y in zip(wa, wb):                              # the bar never changes results
        assert torch.equal(x, y)


def test_bar_only_on_rank_zero(monkeypatch):
    monkeypatch.setenv("RANK", "1")
    assert isinstance(progress.progress_bar(10, "align (smooth)"), progress.NullBar)


def test_pipeline_progress_is_the_same_switch():
    from torchpromp.pipeline import progress as pipeline_progress

    assert pipeline_progress.progress_bar is progress.progress_bar
    with pipeline_progress.progress_switch(False):
        assert not progress.progress_enabled()
    assert progress.progress_enabled()


def test_alignment_does_not_import_the_pipeline():
    code = ("import sys, torchpromp.alignment; "
            "assert not [m for m in sys.modules if m.startswith('torchpromp.pipeline')], "
            "[m for m in sys.modules if m.startswith('torchpromp.pipeline')]")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_unknown_keyword_still_rejected():
    with pytest.raises(TypeError, match="unexpected keyword"):
        tp.align(warped_pair(), method="dtw", n_iter=3)
