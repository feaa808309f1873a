"""The EM fit sharded over 2 gloo processes (Fabric ddp_spawn) equals the 1-process fit."""

import numpy as np
import pytest
import torch

import torchpromp as tp

pytestmark = pytest.mark.slow

KW = {"n_components": 2, "n_basis": 6, "reg_covar": 1e-3, "obs_noise": 1e-3, "n_init": 2,
      "max_iter": 40, "tol": 1e-10, "random_state": 0}


def demos(M=60, seed=0):
    from tests.conftest import two_task_demos

    return two_task_demos(seed=seed, n_per_task=(M // 2, M // 2))


def worker(fabric):
    from torchpromp.pipeline.training import fit

    torch.set_num_threads(1)
    model = fit(tp.InteractionProMP(**KW), demos(), fabric, progress=False)
    if fabric.world_size > 1:            # leave the gloo group together (clean exit)
        fabric.barrier()
        torch.distributed.destroy_process_group()
    return (model.weights_.numpy(), model.means_.numpy(), model.covariances_.numpy(),
            float(model.lower_bound_))


def test_two_processes_equal_one():
    import lightning_fabric  # the "train" extra, installed by make test

    one = lightning_fabric.Fabric(accelerator="cpu", devices=1)
    one.launch()
    ref = worker(one)
    two = lightning_fabric.Fabric(accelerator="cpu", devices=2, strategy="ddp_spawn")
    got = two.launch(worker)
    assert got[3] == pytest.approx(ref[3], rel=1e-10)
    for a, b in zip(got[:3], ref[:3]):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-12)
