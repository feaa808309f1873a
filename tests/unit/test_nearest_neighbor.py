"""Nearest-neighbour lookup-table baseline (Sect. 4.4, Fig. 13)."""

import numpy as np
import pytest
import torch

from torchpromp.baselines import NearestNeighbor
from torchpromp.data.demonstrations import Demonstrations

G = 101


@pytest.fixture(scope="module")
def demos():
    """8 demos on the model's phase grid: 2 observed (human) DoFs, 2 inferred (robot) DoFs."""
    g = torch.Generator().manual_seed(3)
    z = torch.linspace(0, 1, G, dtype=torch.float64)
    trajs, times = [], []
    for _ in range(8):
        a = torch.randn(4, 3, generator=g, dtype=torch.float64)
        basis = torch.stack([torch.sin(np.pi * z), torch.sin(2 * np.pi * z), z], dim=1)  # (G, 3)
        trajs.append(basis @ a.T)                                                        # (G, 4)
        times.append(2.0 + 1.7 * z)  # t0 = 2 s, duration 1.7 s: phase is (t - t0) / 1.7
    return Demonstrations(trajs, times, dof_names=["h1", "h2", "r1", "r2"], observed=[0, 1])


@pytest.fixture(scope="module")
def nn(demos):
    return NearestNeighbor(n_phase=G).fit(demos)


def test_fit_stores_demos_on_phase_grid(nn, demos):
    assert nn.database_.shape == (8, G, 4) and nn.database_.dtype == torch.float64
    assert nn.observed_ == [0, 1] and nn.inferred_ == [2, 3]
    for m, y in enumerate(demos.trajectories):
        torch.testing.assert_close(nn.database_[m], y, rtol=0, atol=1e-12)


def test_exact_recovery_when_query_is_a_training_demo(nn, demos):
    z = demos.phases()[5]
    obs = demos.trajectories[5][:, :2]
    idx, dist = nn.nearest(z[:60:3], obs[:60:3])
    assert int(idx) == 5 and float(dist) < 1e-10
    out = nn.predict(z[:60:3], obs[:60:3], z)
    assert out.shape == (G, 2)
    torch.testing.assert_close(out, demos.trajectories[5][:, 2:], rtol=0, atol=1e-12)
    # off-grid output phases: linear interpolation of the stored trajectory
    zo = torch.tensor([0.0, 0.123, 0.5, 1.0], dtype=torch.float64)
    ref = torch.stack([torch.from_numpy(np.interp(zo.numpy(), z.numpy(),
                                                  demos.trajectories[5][:, d].numpy()))
                       for d in (2, 3)], dim=1)
    torch.testing.assert_close(nn.predict(z[:60:3], obs[:60:3], zo), ref, rtol=0, atol=1e-12)


def test_nearest_in_euclidean_distance_with_missing_values(nn, demos):
    g = torch.Generator().manual_seed(1)
    z = torch.rand(7, generator=g, dtype=torch.float64)
    y = demos.trajectories[2][:, :2]
    obs = torch.stack([torch.from_numpy(np.interp(z.numpy(), demos.phases()[2].numpy(),
                                                  y[:, d].numpy())) for d in range(2)], 1)
    noisy = obs + 0.01 * torch.randn(obs.shape, generator=g, dtype=torch.float64)
    # brute-force Euclidean distances to every demo
    d_all = torch.stack([(noisy - torch.stack(
        [torch.from_numpy(np.interp(z.numpy(), demos.phases()[m].numpy(),
                                    demos.trajectories[m][:, d].numpy())) for d in range(2)],
        1)).norm() for m in range(8)])
    idx, dist = nn.nearest(z, noisy)
    assert int(idx) == int(d_all.argmin()) == 2
    torch.testing.assert_close(dist, d_all.min(), rtol=1e-10, atol=1e-12)
    # NaN entries are ignored: only h2 observed, still finds demo 2
    only_h2 = noisy.clone()
    only_h2[:, 0] = float("nan")
    assert int(nn.nearest(z, only_h2)[0]) == 2
    # values of a single DoF via dofs=
    assert int(nn.nearest(z, noisy[:, 1:], dofs=["h2"])[0]) == 2
    with pytest.raises(ValueError, match="no observed"):
        nn.nearest(z, torch.full_like(noisy, float("nan")))


def test_batch_equals_loop(nn, demos):
    g = torch.Generator().manual_seed(7)
    B1, B2, n = 3, 4, 5
    z = torch.rand(B1, B2, n, generator=g, dtype=torch.float64)
    vals = 2 * torch.randn(B1, B2, n, 2, generator=g, dtype=torch.float64)
    vals[0, 1, 2, 0] = float("nan")
    zo = torch.linspace(0, 1, 17, dtype=torch.float64)
    out = nn.predict(z, vals, zo)
    assert out.shape == (B1, B2, 17, 2)
    idx, _ = nn.nearest(z, vals)
    assert len(set(idx.flatten().tolist())) > 1  # the batch really mixes demos
    for i in range(B1):
        for j in range(B2):
            torch.testing.assert_close(out[i, j], nn.predict(z[i, j], vals[i, j], zo),
                                       rtol=0, atol=0)
    # per-query output phases (..., T_out)
    zo_b = torch.rand(B1, B2, 6, generator=g, dtype=torch.float64)
    out_b = nn.predict(z, vals, zo_b)
    assert out_b.shape == (B1, B2, 6, 2)
    torch.testing.assert_close(out_b[2, 3], nn.predict(z[2, 3], vals[2, 3], zo_b[2, 3]))


def test_ragged_demos_and_own_time_grids():
    g = torch.Generator().manual_seed(0)
    trajs, times = [], []
    for T in (40, 75, 120):
        t = torch.sort(torch.rand(T, generator=g, dtype=torch.float64) * 3)[0]
        trajs.append(torch.stack([t / t[-1], torch.cos(t) + T, torch.sin(t) * T], 1))
        times.append(t)
    d = Demonstrations(trajs, times, observed=[1])
    nn = NearestNeighbor(n_phase=300).fit(d)
    z = d.phases()[1]
    out = nn.predict(z[::7], trajs[1][::7, 1:2], z)
    assert out.shape == (75, 2)
    torch.testing.assert_close(out, trajs[1][:, [0, 2]], rtol=0, atol=2e-3 * 75)


def test_errors(nn):
    with pytest.raises(RuntimeError, match="fit"):
        NearestNeighbor().predict([0.5], [[1.0, 2.0]], [0.5])
    with pytest.raises(ValueError, match=r"\(\.\.\., n, 2\)"):
        nn.predict([0.5], [[1.0, 2.0, 3.0]], [0.5])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        nn.predict([1.5], [[1.0, 2.0]], [0.5])
    with pytest.raises(ValueError, match="unknown DoF"):
        nn.predict([0.5], [[1.0]], [0.5], dofs=["zz"])
    with pytest.raises(ValueError, match="n_phase"):
        NearestNeighbor(n_phase=1)
