"""estimate_phase takes the online conditioner's n_offsets: the same grid, the same answer."""

import numpy as np
import torch

import torchpromp as tp


def test_estimate_phase_n_offsets_equals_the_online_grid():
    demos = tp.sim.toolbox(seed=0)
    model = tp.InteractionProMP(n_components=3).fit(demos)
    t, y = demos.times[5][:12], demos.trajectories[5][:12, :3]
    speeds = np.geomspace(0.5, 2, 9)
    online = tp.PhaseEstimatingOnlineConditioner(model, speed_factors=speeds, n_offsets=9)
    for ti, yi in zip(t, y):
        online.update(float(ti), yi)
    batch = tp.estimate_phase(model, t, y, speed_factors=speeds, n_offsets=9, refine=False)
    torch.testing.assert_close(batch.component_probs, online.probs, rtol=1e-9, atol=1e-12)
    assert batch.alpha == online.phase_estimate.alpha
    assert batch.t0 == online.phase_estimate.t0
