"""``core.shapes.broadcast_shapes``: torch's rule without torch's symbolic shapes, whose
first import (with sympy, ~0.7 s) the first conditioning of a process and the first update
of a live stream used to pay."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchpromp.core.shapes import broadcast_shapes

dims = st.lists(st.sampled_from([0, 1, 2, 3]), max_size=4)


@settings(max_examples=200, deadline=None)
@given(st.lists(dims, min_size=1, max_size=4))
def test_the_same_rule_as_torch(shapes):
    try:
        want = torch.broadcast_shapes(*shapes)
    except RuntimeError:
        with pytest.raises(RuntimeError, match="shape mismatch"):
            broadcast_shapes(*shapes)
        return
    got = broadcast_shapes(*shapes)
    assert isinstance(got, torch.Size) and got == want


def test_fit_condition_and_a_stream_do_not_import_sympy():
    code = (
        "import sys, torchpromp as tp\n"
        "d = tp.sim.toolbox(0)[:12]\n"
        "m = tp.InteractionProMP(n_components=2, n_basis=8).fit(d)\n"
        "z, y = d.phases()[0][:10], d.trajectories[0][:10, d.observed]\n"
        "m.condition(z, y).trajectory(z)\n"
        "on = tp.PhaseEstimatingOnlineConditioner(m, speed_factors=[1.0], n_offsets=3)\n"
        "on.update(0.0, y[0]); on.mean()\n"
        "print('sympy' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True,
                         text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "False"
