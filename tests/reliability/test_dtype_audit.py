"""Regressions of the audit of numeric types, autograd, devices and batch shapes
(docs/notes/reliability.md, fifth audit)."""

import pytest
import torch

import torchpromp as tp


@pytest.fixture(scope="module")
def toolbox():
    demos = tp.sim.toolbox(seed=0)
    return demos, tp.InteractionProMP(n_components=3).fit(demos)


def test_float32_small_noise_message_names_the_dtype(toolbox):
    demos, model = toolbox
    m32 = type(model)(n_components=3).fit(demos).to(torch.float32)
    z = demos.phases()[0][:60:2]
    y = demos.trajectories[0][:60:2, :3]
    with pytest.raises(ValueError, match=r"zero noise \(variance <= .*torch\.float32 epsilon"
                                         r".*use float64 for noise this small"):
        m32.condition(z, y, noise=1e-12)
    with pytest.raises(ValueError, match="numerically dependent"):
        model.condition(torch.linspace(0, 0.02, 15, dtype=torch.float64),
                        torch.zeros(15, 3, dtype=torch.float64), noise=0.0)
