"""estimate_phase takes the online conditioner's n_offsets: the same grid, the same answer."""

import numpy as np
import pytest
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


def test_default_offsets_hold_the_first_observation_and_both_sides():
    """Odd counts are symmetric about the first observation; of an even count's two points
    nearest it the later one moves onto it, so the most negative offset (a stream that
    joined late) stays; one point is the first observation itself."""
    from torchpromp.core.phase_grid import OFFSET_RANGE, default_offsets

    lo, hi, n = OFFSET_RANGE
    assert (lo, hi, n) == (-0.5, 0.5, 51)
    full = default_offsets(2.0, 4.0)
    assert full.shape == (51,) and float(full[25]) == 2.0
    torch.testing.assert_close(full, 2.0 + 4.0 * torch.linspace(-0.5, 0.5, 51,
                                                                   dtype=torch.float64))
    assert default_offsets(2.0, 4.0, n=2).tolist() == [0.0, 2.0]
    four = default_offsets(0.0, 1.0, n=4).tolist()
    assert four[0] == -0.5 and four[2] == 0.0 and four[3] == 0.5
    assert default_offsets(3.0, 1.0, n=1).tolist() == [3.0]


def test_a_prior_that_is_zero_on_the_whole_grid_is_refused():
    """A speed prior narrower than the grid's spacing without a floor underflows on every
    candidate: a ValueError saying what to change, never a NaN estimate."""
    import pytest

    demos = tp.sim.toolbox(seed=0)
    model = tp.InteractionProMP(n_components=1, n_basis=8, reg_covar=1e-3,
                                obs_noise=1e-3).fit(demos[:6])
    t, y = demos.times[0][:8], demos.trajectories[0][:8, :3]
    with pytest.raises(ValueError, match="timing prior is 0 on every candidate"):
        tp.estimate_phase(model, t, y, speed_prior_std=1e-200, speed_prior_floor=0)


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "3"])
def test_grid_sizes_are_positive_integers(bad):
    from torchpromp.core.phase_grid import default_offsets, default_speed_factors

    with pytest.raises(ValueError, match=f"n must be a positive integer, got {bad!r}"):
        default_speed_factors(n=bad)
    with pytest.raises(ValueError, match="n must be a positive integer"):
        default_offsets(0.0, 1.0, n=bad)


def test_a_one_point_speed_grid_is_the_demos_own_speed():
    from torchpromp.core.phase_grid import default_speed_factors

    assert default_speed_factors(n=1).tolist() == [1.0]
    assert default_speed_factors(n=np.int64(3)).tolist() == pytest.approx([0.5, 1.0, 2.0])
