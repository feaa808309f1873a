"""The timing likelihood in information form (``torchpromp.core.information_form``) equals
the innovation form and a dense numpy density (eq. 18), and steps aside where it must.

``grid_log_likelihood`` scores every candidate phase row in information form where the
noise is independent across entries; the module switch ``INFORMATION_FORM = False`` gives
the innovation form (compressed or not) that it replaced. Both, and a numpy
``N(y; H mu, H Sigma H^T + R)`` written here, must agree for long and short sequences,
missing entries, observed DoFs in any order, per-entry noise and float32 models.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchpromp.core import information_form
from torchpromp.core.basis import RBFBasis
from torchpromp.core.compression import predicted_var_bound
from torchpromp.core.information_form import grid_information_log_likelihood
from torchpromp.core.phase import grid_log_likelihood

F64 = torch.float64
pytestmark = pytest.mark.usefixtures("one_thread")


def _problem(seed, K=2, D=4, N=6, n=15, C=7, dtype=F64):
    g = torch.Generator().manual_seed(seed)
    d = D * N
    A = torch.randn(K, d, d + 3, generator=g, dtype=F64)
    cov = A @ A.transpose(-1, -2) / d + 0.05 * torch.eye(d, dtype=F64)
    means = torch.randn(K, d, generator=g, dtype=F64)
    phases = torch.rand(C, n, generator=g, dtype=F64).sort(-1).values
    return RBFBasis(N).to(dtype), means.to(dtype), cov.to(dtype), phases.to(dtype), g


def _innovation(monkeypatch, *args, **kw):
    with monkeypatch.context() as m:
        m.setattr(information_form, "INFORMATION_FORM", False)
        return grid_log_likelihood(*args, **kw)


def _dense(basis, means, cov, phases, values, dofs, var):
    """numpy ``log N(y; H mu_k, H Sigma_k H^T + R)`` over the observed entries (eq. 18)."""
    N = basis.n_basis
    vals, var = values.numpy(), np.broadcast_to(var.numpy(), values.shape)
    out = np.zeros((phases.shape[0], means.shape[0]))
    for c in range(phases.shape[0]):
        phi = basis(phases[c]).double().numpy()
        rows, ys, vs = [], [], []
        for t in range(phi.shape[0]):
            for p, dof in enumerate(dofs):
                if not np.isnan(vals[t, p]):
                    h = np.zeros(means.shape[1])
                    h[dof * N:(dof + 1) * N] = phi[t]
                    rows.append(h)
                    ys.append(vals[t, p])
                    vs.append(var[t, p])
        H, y = np.array(rows), np.array(ys)
        for k in range(means.shape[0]):
            S = H @ cov[k].double().numpy() @ H.T + np.diag(vs)
            r = y - H @ means[k].double().numpy()
            _, logdet = np.linalg.slogdet(S)
            out[c, k] = -0.5 * (r @ np.linalg.solve(S, r) + logdet + len(y) * math.log(2 * math.pi))
    return torch.from_numpy(out)


def _close(a, b, tol=1e-9):
    scale = max(1.0, float(b.abs().max()))
    assert float((a.double() - b.double()).abs().max()) <= tol * scale


@pytest.mark.parametrize("n", [4, 15, 40], ids=["n<N", "n>N", "long"])
@pytest.mark.parametrize("dofs", [[0, 2], [3, 1, 0]], ids=["sorted", "unsorted"])
def test_equals_the_innovation_form_and_a_dense_density(monkeypatch, n, dofs):
    basis, means, cov, phases, g = _problem(n + len(dofs), n=n)
    values = torch.randn(n, len(dofs), generator=g, dtype=F64)
    values[1, 0] = math.nan                                          # a missing entry
    var = torch.tensor([0.02, 0.05, 0.03][:len(dofs)], dtype=F64)
    names = [f"q{i}" for i in range(4)]
    info = grid_log_likelihood(basis, means, cov, phases, values, dofs, names, var)
    _close(info, _innovation(monkeypatch, basis, means, cov, phases, values, dofs, names, var))
    _close(info, _dense(basis, means, cov, phases, values, dofs, var))
    # the information form itself at any n (grid_log_likelihood takes it for n > N only)
    direct = grid_information_log_likelihood(basis, means, cov, phases, values,
                                             var.expand(n, len(dofs)), dofs,
                                             predicted_var_bound(basis, cov), 1 << 26)
    _close(direct, _dense(basis, means, cov, phases, values, dofs, var))


def test_whole_sequence_diagonal_noise_is_per_entry(monkeypatch):
    n, dofs = 12, [1, 3]
    basis, means, cov, phases, g = _problem(3, n=n)
    values = torch.randn(n, 2, generator=g, dtype=F64)
    var = 0.01 + 0.05 * torch.rand(n, 2, generator=g, dtype=F64)
    names = [f"q{i}" for i in range(4)]
    whole = torch.diag(var.reshape(-1))                                   # time-major
    info = grid_log_likelihood(basis, means, cov, phases, values, dofs, names,
                               torch.full((2,), 9.0, dtype=F64), whole)
    _close(info, _innovation(monkeypatch, basis, means, cov, phases, values, dofs, names,
                             torch.full((2,), 9.0, dtype=F64), whole))
    _close(info, _dense(basis, means, cov, phases, values, dofs, var))


def test_float32_model(monkeypatch):
    basis, means, cov, phases, g = _problem(4, n=30, dtype=torch.float32)
    values = torch.randn(30, 2, generator=g).float()
    var = torch.tensor([0.02, 0.04])
    names = [f"q{i}" for i in range(4)]
    info = grid_log_likelihood(basis, means, cov, phases, values, [0, 1], names, var)
    assert info.dtype == torch.float32
    dense = _dense(basis, means.double(), cov.double(), phases.double(), values.double(),
                   [0, 1], var.double())
    _close(info, dense, 1e-6)


def test_steps_aside_for_correlated_exact_or_singular(monkeypatch):
    basis, means, cov, phases, g = _problem(5)
    values = torch.randn(15, 2, generator=g, dtype=F64)
    var = torch.full((15, 2), 0.02, dtype=F64)
    bound = predicted_var_bound(basis, cov)
    args = (basis, means, cov, phases, values)
    assert grid_information_log_likelihood(*args, var, [0, 1], bound, 1 << 26) is not None
    exact = var.clone()
    exact[3, 1] = 0.0
    assert grid_information_log_likelihood(*args, exact, [0, 1], bound, 1 << 26) is None
    singular = cov.clone()
    singular[:, :6, :6] = 0.0
    assert grid_information_log_likelihood(basis, means, singular, phases, values, var,
                                           [0, 1], bound, 1 << 26) is None
    # correlated noise per step: the innovation form scores it (equal to the dense density)
    R = torch.tensor([[0.02, 0.01], [0.01, 0.03]], dtype=F64)
    names = [f"q{i}" for i in range(4)]
    out = grid_log_likelihood(basis, means, cov, phases, values, [0, 1], names,
                              torch.full((2,), 0.02, dtype=F64), R)
    assert torch.isfinite(out).all()


def test_chunks_do_not_change_the_result():
    basis, means, cov, phases, g = _problem(6, C=9)
    values = torch.randn(15, 2, generator=g, dtype=F64)
    var = torch.full((15, 2), 0.02, dtype=F64)
    bound = predicted_var_bound(basis, cov)
    one = grid_information_log_likelihood(basis, means, cov, phases, values, var, [0, 2],
                                          bound, 1)
    all_ = grid_information_log_likelihood(basis, means, cov, phases, values, var, [0, 2],
                                           bound, 1 << 30)
    assert torch.equal(one, all_) or float((one - all_).abs().max()) < 1e-12


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6), K=st.integers(1, 3), n=st.integers(1, 12),
       P=st.integers(1, 3), N=st.integers(2, 6))
def test_property_equals_the_dense_density(seed, K, n, P, N):
    D = 3
    basis, means, cov, phases, g = _problem(seed, K=K, D=D, N=N, n=n, C=3)
    dofs = torch.randperm(D, generator=g)[:P].tolist()
    values = torch.randn(n, P, generator=g, dtype=F64)
    var = 0.01 + 0.1 * torch.rand(P, generator=g, dtype=F64)
    names = [f"q{i}" for i in range(D)]
    info = grid_information_log_likelihood(basis, means, cov, phases, values,
                                           var.expand(n, P), dofs,
                                           predicted_var_bound(basis, cov), 1 << 26)
    _close(info, _dense(basis, means, cov, phases, values, dofs, var), 1e-8)
    assert grid_log_likelihood(basis, means, cov, phases, values, dofs, names, var).shape == (3, K)


def test_an_ill_conditioned_covariance_takes_the_innovation_form(monkeypatch):
    """A nearly singular observed block (condition ~1e14, as a numeric reg_covar of 1e-14
    gives) would cost the information form whole nats; it steps aside, and the grid equals
    the innovation form."""
    basis, means, cov, phases, g = _problem(8, n=15)
    A = torch.randn(2, 24, 3, generator=g, dtype=F64)
    cov = A @ A.transpose(-1, -2) + 1e-13 * torch.eye(24, dtype=F64)       # rank 3 + tiny
    values = torch.randn(15, 2, generator=g, dtype=F64)
    var = torch.full((15, 2), 0.02, dtype=F64)
    bound = predicted_var_bound(basis, cov)
    assert grid_information_log_likelihood(basis, means, cov, phases, values, var, [0, 1],
                                           bound, 1 << 26) is None
    names = [f"q{i}" for i in range(4)]
    out = grid_log_likelihood(basis, means, cov, phases, values, [0, 1], names, var[0])
    assert torch.equal(out, _innovation(monkeypatch, basis, means, cov, phases, values,
                                        [0, 1], names, var[0]))
