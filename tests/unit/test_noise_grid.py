"""Conditioning at a grid of noise scales (core.noise_grid) equals one Cholesky
conditioning per scale, and the batched auto-selection equals its per-candidate loop."""

import functools
import math

import pytest
import torch

import torchpromp as tp
from tests.conftest import human_robot_traces
from torchpromp.core.basis import RBFBasis
from torchpromp.core.conditioning import condition_gaussians
from torchpromp.core.interpolation import interpolate
from torchpromp.core.noise_grid import condition_noise_grid
from torchpromp.core.observation_rows import (
    h_rows,
    h_times,
    h_vec,
    observed_blocks,
)
from torchpromp.core.posterior_update import posterior_mean, update_factor
from torchpromp.core.trajectory import (
    trajectory_mean,
    trajectory_var,
)
from torchpromp.model import selection

F64 = torch.float64


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    yield


def random_gaussians(K, d, generator):
    A = torch.randn(K, d, d + 3, generator=generator, dtype=F64)
    return torch.randn(K, d, generator=generator, dtype=F64), A @ A.transpose(-1, -2) / d


@pytest.mark.parametrize("K,P,Q,missing", [(1, 1, 1, False), (3, 2, 2, True), (2, 3, 1, True)])
def test_noise_grid_equals_cholesky_per_scale(K, P, Q, missing):
    g = torch.Generator().manual_seed(K * 10 + P)
    N, n, T, B = 6, 7, 5, 4
    D = P + Q
    basis = RBFBasis(N).to(F64)
    mean, cov = random_gaussians(K, D * N, g)
    z = torch.rand(B, n, generator=g, dtype=F64)
    phi = basis(z).unsqueeze(-2).expand(B, n, P, N).reshape(B, n * P, N)
    dof_idx = torch.arange(P).repeat(n)
    y = torch.randn(B, n * P, generator=g, dtype=F64)
    mask = torch.ones(B, n * P, dtype=torch.bool)
    if missing:
        mask[0, :3] = False
        mask[2, -P:] = False
    w = 0.05 + torch.rand(P, generator=g, dtype=F64)
    unit = w.repeat(n)
    out_dofs = torch.arange(P, D)
    phi_out = basis(torch.linspace(0, 1, T, dtype=F64))
    scales = [0.5, 1.0, 7.0]
    # the grid form, built from the public H products
    ph = phi * mask.to(F64)[..., None]
    blocks, pos = observed_blocks(dof_idx)
    A = torch.einsum("...kif,...jf->...kij", h_times(ph, cov, dof_idx, D, N, blocks),
                     h_rows(ph, pos, blocks.shape[0]))
    X = h_times(ph, cov, dof_idx, D, N, out_dofs)
    X = torch.einsum("bkmqn,tn->bkmtq", X.reshape(B, K, n * P, Q, N), phi_out).flatten(-2)
    r = torch.where(mask[:, None], y[:, None] - h_vec(ph, mean, dof_idx, D, N),
                    torch.zeros((), dtype=F64))
    res = condition_noise_grid(A, X, r, unit, mask[:, None].expand(B, K, n * P), scales)
    prior_mean = trajectory_mean(mean, phi_out, out_dofs, D, N)            # (K, T, Q)
    prior_var = trajectory_var(cov, None, phi_out, out_dofs, D, N)
    for i, v in enumerate(scales):
        c = condition_gaussians(mean, cov, phi, dof_idx, y, mask, torch.diag(v * unit), D, N)
        ref_mean = trajectory_mean(posterior_mean(mean, cov, c, out_dofs, D, N), phi_out,
                                   torch.arange(Q), Q, N)
        ref_var = trajectory_var(cov, update_factor(cov, c, out_dofs, D, N), phi_out,
                                 out_dofs, D, N)
        assert torch.allclose(res.log_likelihood[i], c.log_likelihood, rtol=1e-10, atol=1e-10)
        got_mean = prior_mean + res.gain[i].reshape(B, K, T, Q)
        got_var = prior_var - res.reduction[i].reshape(B, K, T, Q)
        assert torch.allclose(got_mean, ref_mean, rtol=1e-10, atol=1e-10)
        assert torch.allclose(got_var, ref_var, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("bad", [[], [0.0], [-1.0], [math.inf], [math.nan]])
def test_noise_grid_rejects_bad_scales(bad):
    A = torch.eye(2, dtype=F64)[None]
    with pytest.raises(ValueError, match="scales"):
        condition_noise_grid(A, torch.zeros(1, 2, 1, dtype=F64), torch.zeros(1, 2, dtype=F64),
                             torch.ones(2, dtype=F64), torch.ones(1, 2, dtype=torch.bool), bad)


def ragged_demos():
    """Two tasks, demos of different lengths (so the folds' queries are padded)."""
    return human_robot_traces(11, seed=3, first=60, step=9)


@pytest.mark.parametrize("kw", [{"n_components": 1}, {"n_components": 2},
                                {"n_components": 2, "covariance_type": "ppca", "n_factors": "auto"}])
def test_batched_selection_equals_the_per_candidate_loop(kw, monkeypatch):
    """Every score of the batched selection equals the candidate-by-candidate loop. The
    whole (reg, shrinkage) grid; three noise multiples and two variance scales of theirs
    (the loop's cost is per combination, and each is scored by the same code); no
    temperature calibration (it reads the chosen values only)."""
    from torchpromp.model import regularization_choice
    demos = ragged_demos()
    kw = {**kw, "timing_temperature": 1.0}
    noise, scale = (1.0, 5.0, 50.0), (1.0, 2.0)
    assert set(noise) < set(selection.NOISE_GRID) and set(scale) < set(selection.SCALE_GRID)
    monkeypatch.setattr(regularization_choice, "select_regularization", functools.partial(
        selection.select_regularization, noise_grid=noise, scale_grid=scale))
    batched = tp.InteractionProMP(n_basis=8, random_state=0, **kw).fit(demos, observed=[0, 1])

    def fail(*a, **k):
        raise torch.linalg.LinAlgError("forced: score one candidate at a time")

    monkeypatch.setattr(selection, "batched_scores", fail)
    loop = tp.InteractionProMP(n_basis=8, random_state=0, **kw).fit(demos, observed=[0, 1])
    a, b = batched.selection_.scores, loop.selection_.scores
    assert a.keys() == b.keys()
    assert len(a) >= len(selection.REG_GRID) * len(selection.SHRINKAGE_GRID) * 3 * 2
    for key in a:
        assert a[key] == pytest.approx(b[key], rel=1e-9, abs=1e-9), key
    assert batched.selected_values() == loop.selected_values()


def test_interpolation_is_exact_at_samples_and_linear_between():
    z = torch.tensor([0.0, 0.3, 0.5, 1.0], dtype=F64)
    y = torch.tensor([[0.0, 1.0], [3.0, 1.0], [1.0, 2.0], [6.0, 0.0]], dtype=F64)
    got = interpolate(z, y, torch.tensor([0.0, 0.15, 0.3, 0.75, 1.0], dtype=F64))
    want = torch.tensor([[0.0, 1.0], [1.5, 1.0], [3.0, 1.0], [3.5, 1.0], [6.0, 0.0]],
                        dtype=F64)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-15)
    single = interpolate(z[:1], y[:1], torch.tensor([0.0, 0.0], dtype=F64))
    torch.testing.assert_close(single, y[:1].expand(2, -1), rtol=0, atol=0)
