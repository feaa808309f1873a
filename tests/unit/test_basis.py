"""Normalized RBF basis (eq. 1-3) and the per-demo weight regression (eq. 8)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.core.projection import project_trajectories

F64 = torch.float64


@pytest.mark.parametrize("N", [1, 2, 5, 20, 35])
def test_rows_sum_to_one_and_shapes(N):
    b = tp.RBFBasis(N)
    z = torch.linspace(0, 1, 101, dtype=F64)
    phi = b(z)
    assert phi.shape == (101, N) and phi.dtype == F64
    torch.testing.assert_close(phi.sum(-1), torch.ones(101, dtype=F64), rtol=0, atol=1e-14)
    assert bool((phi >= 0).all())
    # leading dims broadcast
    assert b(z.reshape(1, 101).expand(3, 101)).shape == (3, 101, N)
    # derivative rows sum to zero (the sum is constant)
    torch.testing.assert_close(b.derivative(z).sum(-1), torch.zeros(101, dtype=F64),
                               rtol=0, atol=1e-9 * N * N)


def test_default_width_and_centres():
    N = 20
    b = tp.RBFBasis(N)
    assert b.width == pytest.approx(-1.0 / (8 * N ** 2 * math.log(0.7)), rel=1e-15)
    torch.testing.assert_close(b.centers, torch.linspace(0, 1, N, dtype=F64))
    # neighbouring unnormalized Gaussians overlap by 0.7 at the midpoint
    u = tp.RBFBasis(N, normalize=False)
    mid = torch.tensor([0.5 / (N - 1)], dtype=F64)
    g = u(mid)[0]
    assert float(g[0]) == pytest.approx(float(g[1]))
    assert float(g[0]) == pytest.approx(math.exp(-1 / (8 * (N - 1) ** 2 * b.width)), rel=1e-12)


def test_far_from_centres_stays_finite():
    b = tp.RBFBasis(30, width=1e-5)
    phi = b(torch.tensor([0.0, 0.0171, 0.5, 1.0], dtype=F64))
    assert torch.isfinite(phi).all()
    torch.testing.assert_close(phi.sum(-1), torch.ones(4, dtype=F64))
    assert torch.isfinite(b.derivative(torch.tensor([0.0171], dtype=F64))).all()


@pytest.mark.parametrize("N,normalize", [(5, True), (20, True), (20, False), (8, True)])
def test_derivative_vs_finite_differences(N, normalize):
    b = tp.RBFBasis(N, normalize=normalize)
    z = torch.linspace(0.0, 1.0, 57, dtype=F64)
    h = 1e-6
    fd = (b(z + h) - b(z - h)) / (2 * h)
    d = b.derivative(z)
    scale = float(d.abs().max())
    assert float((d - fd).abs().max()) <= 1e-6 * scale
    # and it is not trivially small
    assert scale > 1.0


@pytest.mark.parametrize("N", [3, 10, 20])
def test_matches_movement_primitives(N):
    from movement_primitives.promp import ProMP

    T = np.linspace(0.0, 2.5, 83)
    promp = ProMP(n_dims=2, n_weights_per_dim=N)
    theirs = promp._rbfs_1d_sequence(T.copy())              # (N, T); it rescales T in place
    ours = tp.RBFBasis(N)(torch.tensor(T / T.max())).numpy()
    np.testing.assert_allclose(ours, theirs.T, rtol=1e-12, atol=1e-15)
    # unnormalized too, and a single point
    raw = promp._rbfs_1d_sequence(T.copy(), normalize=False)
    np.testing.assert_allclose(tp.RBFBasis(N, normalize=False)(torch.tensor(T / T.max())).numpy(),
                               raw.T, rtol=1e-12, atol=1e-15)
    pt = promp._rbfs_1d_point(0.8, t_max=2.0)
    np.testing.assert_allclose(tp.RBFBasis(N)(torch.tensor([0.4], dtype=F64)).numpy()[0], pt,
                               rtol=1e-12, atol=1e-15)
    # its block-diagonal multi-DoF layout is our DoF-major weight layout
    W = np.random.default_rng(0).normal(size=2 * N)
    Y = promp.trajectory_from_weights(T.copy(), W)
    ours_y = ours @ W.reshape(2, N).T
    np.testing.assert_allclose(ours_y, Y, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("N,width,normalize", [(1, None, True), (2, None, True),
                                                (20, None, True), (35, None, True),
                                                (20, None, False), (30, 1e-5, True),
                                                (4, 1e-5, True), (4, 1e-5, False)])
def test_numpy_row_equals_forward(N, width, normalize):
    """``row_numpy`` / ``row`` (the streaming hot path) equal ``forward`` at any phase in
    [0, 1], incl. 0, 1, centres and midpoints; with a width so small that the unshifted
    exponent would underflow (N=4, h=1e-5), the row-max shift keeps them finite."""
    b = tp.RBFBasis(N, width=width, normalize=normalize)
    z = np.concatenate([[0.0, 1.0, 1e-300, 1 - 1e-16], np.linspace(0, 1, 1001),
                        np.random.default_rng(3).random(500)])
    ref = b(torch.tensor(z, dtype=F64)).numpy()
    rows = np.stack([b.row_numpy(float(zi)) for zi in z])
    assert rows.dtype == np.float64 and rows.shape == (z.shape[0], N)
    np.testing.assert_allclose(rows, ref, rtol=1e-12, atol=1e-12)
    assert np.isfinite(rows).all()
    np.testing.assert_array_equal(b.row(0.3).numpy(), b.row_numpy(0.3))
    # each call returns a new array (callers may keep it)
    r1 = b.row_numpy(0.25)
    b.row_numpy(0.75)
    np.testing.assert_allclose(r1, b(torch.tensor([0.25], dtype=F64))[0].numpy(), rtol=1e-12,
                               atol=1e-12)
    # outside [0, 1] (no check here: the callers check) it stays the shifted formula
    np.testing.assert_allclose(b.row_numpy(1.2), b(torch.tensor([1.2], dtype=F64))[0].numpy(),
                               rtol=1e-12, atol=1e-12)
    assert np.isnan(b.row_numpy(float("nan"))).all()
    with pytest.raises(TypeError):
        b.row_numpy(None)


def test_model_basis_and_phase_check():
    m = tp.InteractionProMP(n_basis=9)
    phi = m.basis(torch.tensor([0.0, 0.5, 1.0], dtype=F64))
    assert phi.shape == (3, 9)
    with pytest.raises(ValueError, match=r"phase must lie in \[0, 1\]"):
        m.basis(torch.tensor([1.5], dtype=F64))


@pytest.mark.parametrize("ridge,tol", [(0.0, 1e-9), (1e-8, 1e-4)])
def test_projection_recovers_known_weights(ridge, tol, make_demos_from_weights):
    M, D, N = 7, 3, 10
    W = torch.tensor(np.random.default_rng(1).normal(size=(M, D * N)))
    trajs, phases, times = make_demos_from_weights(W, D, N, seed=2)
    assert len({t.shape[0] for t in trajs}) > 3                # ragged
    got = project_trajectories(tp.RBFBasis(N), trajs, phases, ridge=ridge)
    assert got.shape == (M, D * N)
    err = float((got - W).abs().max())
    assert err <= tol * float(W.abs().max()), err
    # through the model (phases from the demos' own times), DoF-major layout
    model = tp.InteractionProMP(n_basis=N, ridge=ridge)
    demos = tp.Demonstrations(trajs, times=times)
    via_model = model.project(demos)
    torch.testing.assert_close(via_model, got, rtol=1e-10, atol=1e-12)
    # DoF-major: swapping two DoFs of the data swaps the weight blocks
    swapped = [t[:, [1, 0, 2]] for t in trajs]
    ws = project_trajectories(tp.RBFBasis(N), swapped, phases, ridge=ridge)
    torch.testing.assert_close(ws[:, :N], got[:, N:2 * N], rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(ws[:, N:2 * N], got[:, :N], rtol=1e-10, atol=1e-12)


def test_projection_reconstructs_trajectories_and_does_not_mutate():
    rng = np.random.default_rng(3)
    trajs = [torch.tensor(np.cumsum(rng.normal(size=(T, 2)), 0) * 0.01)
             for T in (40, 61, 77)]
    copies = [t.clone() for t in trajs]
    phases = [torch.linspace(0, 1, t.shape[0], dtype=F64) for t in trajs]
    W = project_trajectories(tp.RBFBasis(15), trajs, phases)
    for t, c in zip(trajs, copies):
        assert torch.equal(t, c)
    # the regression minimizes the residual: reconstruction is no worse than a perturbed fit
    b = tp.RBFBasis(15)
    for i, (y, z) in enumerate(zip(trajs, phases)):
        rec = b(z) @ W[i].reshape(2, 15).T
        res = float((rec - y).pow(2).sum())
        pert = b(z) @ (W[i] + 1e-3 * torch.randn(30, dtype=F64,
                                                 generator=torch.Generator().manual_seed(i))
                       ).reshape(2, 15).T
        assert res < float((pert - y).pow(2).sum())
