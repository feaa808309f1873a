"""Messages about DoFs that differ say what differs, not both lists."""

from __future__ import annotations

import pytest
import torch

import torchpromp as tp
from torchpromp.data.validation import dof_difference
from torchpromp.pipeline.evaluation_runner import check_compatible
from torchpromp.pipeline.quality import fitted_quality


def test_dof_difference_in_words():
    assert dof_difference(["a", "b", "frame_id"], ["a", "b"]) == \
        "the data has 'frame_id' that the model lacks"
    assert dof_difference(["a"], ["a", "q7"], "the CSVs", "the checkpoint") == "the CSVs lacks 'q7'"
    assert dof_difference(["b", "a"], ["a", "b"]) == \
        "the same names in another order (first at position 0: 'b' for 'a')"
    many = dof_difference([f"x{i}" for i in range(9)], [])
    assert many.endswith("'x4' and 4 more that the model lacks")


@pytest.fixture(scope="module")
def model(one_thread):
    demos = tp.sim.weak_coupling(seed=0)
    return tp.InteractionProMP(1, n_basis=6).fit(demos), demos


def _renamed(demos, names, keep=None):
    keep = list(range(demos.n_dofs)) if keep is None else keep
    return tp.Demonstrations([y[:, keep] for y in demos.trajectories], demos.times,
                             dof_names=names, observed=[0])


def test_checkpoint_and_data_name_the_extra_column(model):
    m, demos = model
    extra = tp.Demonstrations([torch.cat([y, y[:, :1]], 1) for y in demos.trajectories],
                              demos.times, dof_names=[*demos.dof_names, "frame_id"],
                              observed=demos.observed)
    with pytest.raises(ValueError, match=r"the data has 'frame_id' that the checkpoint lacks"
                                         r" \(data.columns="):
        check_compatible(m, extra)
    human_only = _renamed(demos, ["a_0", "a_1"], keep=[0, 1])
    with pytest.raises(ValueError, match=r"none of the checkpoint's inferred DoFs.*needs "
                                         r"recordings with them"):
        check_compatible(m, human_only)
    with pytest.raises(ValueError, match=r"'b_9' that the model lacks; the test demos lacks 'b_1'"):
        fitted_quality(m, _renamed(demos, ["a_0", "a_1", "b_0", "b_9"]))
