"""The inferred DoFs' regularizer follows the demos' variation along the movement
(:func:`torchpromp.core.regularization.weight_profile`, the default ``reg_covar="auto"``)."""

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.core.regularization import PROFILE_FLOOR, moment_sums, weight_profile


def test_weight_profile_against_numpy():
    rng = np.random.default_rng(0)
    D, N, M = 3, 5, 9
    W = rng.normal(size=(M, D * N)) * rng.uniform(0.01, 2.0, size=D * N)
    W[:, 2 * N:] = 0.7                                     # DoF 2: its weights never vary
    t = torch.as_tensor(W)
    shift = t[0].clone()
    out = weight_profile(moment_sums(t, shift), shift, D, N, [1, 2]).numpy().reshape(D, N)
    v = W.var(0).reshape(D, N)
    np.testing.assert_allclose(out[0], 1.0)                # not profiled
    np.testing.assert_allclose(out[1], np.maximum(v[1] / v[1].mean(), PROFILE_FLOOR),
                               rtol=1e-10)
    assert out[1].mean() == pytest.approx(1.0)
    np.testing.assert_allclose(out[2], 1.0)                # no variation: even


def rest_then_vary(seed=0, M=12):
    """A human reach whose end point the robot follows; both start at a common rest
    posture (2 mm / 0.01 rad of spread) and differ by 30 cm / 0.5 rad at the end."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2, 101)
    s = np.clip(t / 2, 0, 1)
    bump = 10 * s**3 - 15 * s**4 + 6 * s**5
    ys = []
    for _ in range(M):
        goal = rng.normal(0, 0.3)
        h = goal * bump + rng.normal(0, 0.002, t.size)
        q = 1.0 + (0.5 * goal / 0.3 + rng.normal(0, 0.2)) * bump + rng.normal(0, 0.01, t.size)
        ys.append(np.stack([h, q], 1))
    return tp.Demonstrations(ys, times=[t] * M, dof_names=["hand", "joint"],
                             observed=["hand"])


def test_the_band_at_a_common_start_is_the_demos_spread_there():
    """The user probe's case: a robot joint that rests at a common posture, then moves
    differently per demo. Its prior band at the start is the demos' spread there (within
    a factor 3), not a fraction of the range it moves over later; only the inferred DoF's
    regularizer is profiled (the observed one, which recognition and timing read, is even)."""
    demos = rest_then_vary()
    m = tp.InteractionProMP(n_components=1, n_basis=10).fit(demos)
    z = torch.linspace(0, 1, 11, dtype=torch.float64)
    band = m.trajectory(z, m.inferred)
    spread = torch.stack([y[:, 1] for y in demos.trajectories]).std(0)[::10]
    assert float(band.std[0, 0, 0]) < 3 * float(spread[0]) + 0.02, (band.std[0, :, 0], spread)
    N = m.n_basis
    reg = m.reg_.reshape(2, N)
    assert torch.allclose(reg[0], reg[0, :1].expand(N))                # observed: even
    assert float(reg[1, 0]) < 0.1 * float(reg[1].max())                 # inferred: profiled
    numeric = tp.InteractionProMP(n_components=1, n_basis=10, reg_covar=1e-2).fit(demos)
    r = numeric.reg_.reshape(2, N)
    assert torch.allclose(r[1], r[1, :1].expand(N))                    # a number: even
