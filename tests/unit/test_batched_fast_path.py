"""The batched fast path of conditioning equals its reference (1e-10, relative).

* :func:`condition_observed_rows` (many queries on few distinct phases) gathers each
  query's bordered innovation matrix ``[[S, r], [r^T, c]]`` from the table of
  :func:`row_table` and factors it once (``L`` and ``z = L^{-1} r``, eq. 18); ``alpha``
  (eq. 5) is formed lazily, for the MAP component only when that is all a caller needs.
  Float64 CPU queries with every entry observed and a diagonal noise are factored by the
  compiled kernel (:mod:`torchpromp.core.rows_kernel`), the others by torch operators;
  both must equal the per-query :func:`condition_observed` (and the model-level generic
  path) with NaN entries, non-diagonal and per-query noise, one query, several batch
  dims, K = 1, float32, the exact-noise error and the jitter fallback.
* :func:`select_component` picks by advanced indexing when the query dims match; it
  must equal the gather.
"""

from __future__ import annotations

import copy
import dataclasses
import re

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import torchpromp as tp
from torchpromp.core import rows_factor
from torchpromp.core.conditioning import (
    Conditioned,
    back_solve,
    condition_observed,
    condition_observed_rows,
    innovation_cov,
)
from torchpromp.core.observation_rows import h_rows, h_times, h_vec, observed_blocks, row_table
from torchpromp.core.posterior_update import component_mean_rows, posterior_mean_rows
from torchpromp.core.trajectory import select_component
from torchpromp.model.posterior import condition_mixture, posterior_trajectory_var

F64 = torch.float64
pytestmark = pytest.mark.usefixtures("one_thread")
RTOL = 1e-10


def assert_rel(got, ref, rtol=RTOL):
    """``max |got - ref| <= rtol * max |ref|`` (relative to the tensor's scale)."""
    got, ref = torch.as_tensor(got), torch.as_tensor(ref)
    assert got.shape == ref.shape, (got.shape, ref.shape)
    scale = max(float(ref.abs().max()), 1e-300)
    err = float((got.double() - ref.double()).abs().max())
    assert err <= rtol * scale, (err, scale)


def _demos(seed, D=5):
    """Three tasks; the DoFs of a demo share its amplitude and offset, so the observed DoFs
    inform the others (the gain of eq. 5 matters)."""
    rng = np.random.default_rng(seed)
    trajs = []
    for task in range(3):
        for _ in range(10):
            T = int(rng.integers(40, 70))
            t = np.linspace(0, 1, T)
            a, off = 1 + 0.3 * rng.normal(), 0.3 * rng.normal()
            x = np.stack([a * np.sin((task + 1) * np.pi * t + j) + off * (j + 1)
                          for j in range(D)], 1)
            trajs.append(x + 0.01 * rng.normal(size=(T, D)))
    return tp.Demonstrations(trajs, observed=[0, 1, 2])


@pytest.fixture(scope="module", params=[1, 3], ids=["K1", "K3"])
def fitted(request):
    demos = _demos(5)
    return tp.InteractionProMP(n_components=request.param, n_basis=8).fit(demos), demos


def _queries(model, demos, batch, n, dofs, seed=0):
    """Queries at phases of a shared grid, small enough that the table path runs
    (:func:`~torchpromp.core.observations.shared_phases`): ``(*batch, n)`` phases and
    ``(*batch, n, P)`` values near the demos."""
    rng = np.random.default_rng(seed)
    B = int(np.prod(batch))
    grid = max(n, min(25, int(np.sqrt(B) * n)))
    steps = np.sort([rng.choice(grid, n, replace=False) for _ in range(B)], -1)
    z = np.linspace(0, 1, grid)[steps]
    y = np.empty((B, n, len(dofs)))
    for q in range(B):
        tr = demos.trajectories[q % len(demos)].numpy()
        for p, d in enumerate(dofs):
            y[q, :, p] = np.interp(z[q], np.linspace(0, 1, len(tr)), tr[:, d])
    y = y + 0.02 * rng.normal(size=y.shape)
    return (torch.tensor(z.reshape(*batch, n), dtype=model.dtype),
            torch.tensor(y.reshape(*batch, n, len(dofs)), dtype=model.dtype))


def _both(model, z, y, dofs=None, noise=None, **kw):
    """The fast table path and the reference per-query path on the same entries."""
    lay = model.layout()
    _, obs = lay.observations(z, y, dofs, noise, **kw)
    assert obs.rows is not None                                  # the table path applies
    blocks = model.prior_blocks()
    o, _ = observed_blocks(obs.dof_idx)
    mo, co = blocks.mean_rows(o), blocks.cov_rows(o, o)
    fast = condition_observed_rows(mo, co, obs.phi, obs.rows, obs.row_idx, obs.dof_idx, obs.y,
                                   obs.mask, obs.noise, lay.n_basis)
    ref = condition_observed(mo, co, obs.phi, obs.dof_idx, obs.y, obs.mask, obs.noise,
                             lay.n_basis)
    return fast, ref, obs


def _assert_conditioned_equal(fast: Conditioned, ref: Conditioned, rtol=RTOL):
    assert_rel(fast.log_likelihood, ref.log_likelihood, rtol)
    assert_rel(fast.chol, ref.chol, rtol)
    assert_rel(fast.z, ref.z, rtol)
    assert_rel(fast.phi, ref.phi, rtol)
    comp = torch.randint(0, fast.chol.shape[-3], fast.log_likelihood.shape[:-1],
                         generator=torch.Generator().manual_seed(0))
    assert_rel(fast.component_alpha(comp), select_component(comp, ref.alpha), rtol)
    assert_rel(fast.alpha, ref.alpha, rtol)                      # all components, lazily
    assert_rel(fast.component_alpha(comp), select_component(comp, ref.alpha), rtol)


# --------------------------------------------------------------------------- the kernel
@pytest.fixture(params=[True, False], ids=["compiled", "torch"])
def compiled(request, monkeypatch):
    """Both factorizations of the table path: the compiled kernel (float64 CPU, every
    entry observed, diagonal noise) and the torch operators."""
    monkeypatch.setattr(rows_factor, "COMPILED_ROWS", request.param)
    monkeypatch.setattr(rows_factor, "MIN_MATRICES", 1)             # small test batches too
    return request.param


@pytest.mark.parametrize("batch, n", [((40,), 4), ((3, 5), 2), ((2, 3, 4), 3)],
                         ids=["B40", "2dims", "3dims"])
def test_table_path_equals_per_query_path(fitted, batch, n, compiled):
    model, demos = fitted
    z, y = _queries(model, demos, batch, n, [0, 1, 2], seed=n)
    fast, ref, _ = _both(model, z, y)
    # the kernel gives alpha of every component with the factors; torch forms it lazily
    assert ("alpha" in fast.__dict__) == compiled
    assert fast.chol.shape == (*batch, model.n_components, 3 * n, 3 * n)
    assert bool((fast.chol.triu(1) == 0).all())                  # a lower factor
    _assert_conditioned_equal(fast, ref)


def test_compiled_factors_only_where_they_equal_the_torch_path(fitted, monkeypatch):
    """The kernel runs for float64 CPU queries (also under ``no_grad``) from
    ``MIN_MATRICES`` matrices of at most ``MAX_ENTRIES`` entries on, not with NaN entries (the torch path then gives alpha
    lazily; float32: ``test_float32_table_path``)."""
    model, demos = fitted
    K = model.n_components
    z, y = _queries(model, demos, (12,), 3, [0, 1, 2], seed=21)
    monkeypatch.setattr(rows_factor, "MIN_MATRICES", 12 * K + 1)
    assert "alpha" not in _both(model, z, y)[0].__dict__
    monkeypatch.setattr(rows_factor, "MIN_MATRICES", 12 * K)
    assert "alpha" in _both(model, z, y)[0].__dict__
    monkeypatch.setattr(rows_factor, "MAX_ENTRIES", 3 * 3 - 1)      # 3 steps x 3 DoFs
    assert "alpha" not in _both(model, z, y)[0].__dict__
    monkeypatch.setattr(rows_factor, "MAX_ENTRIES", 3 * 3)
    y_nan = y.clone()
    y_nan[0, 1, 2] = float("nan")
    assert "alpha" not in _both(model, z, y_nan)[0].__dict__
    with torch.no_grad():
        assert "alpha" in _both(model, z, y.clone().requires_grad_(True))[0].__dict__


@pytest.mark.parametrize("where", ["entries", "whole steps", "a whole query but one"])
def test_table_path_with_nan_entries(fitted, where):
    model, demos = fitted
    z, y = _queries(model, demos, (30,), 4, [0, 1, 2], seed=2)
    if where == "entries":
        y[0, 1, 0] = y[3, 2, 2] = y[7, 0, 1] = float("nan")
    elif where == "whole steps":
        y[1, 0] = y[4, 3] = float("nan")
    else:
        y[2] = float("nan")
        y[2, 1, 1] = 0.3
    fast, ref, obs = _both(model, z, y)
    assert not bool(obs.mask.all())
    _assert_conditioned_equal(fast, ref)


@pytest.mark.parametrize("kind", ["per DoF", "per time step, correlated",
                                  "per time step, not symmetric", "whole sequence",
                                  "per query sequence", "per query with NaN"])
def test_table_path_with_noise_matrices(fitted, kind):
    model, demos = fitted
    B, n, P = 12, 3, 3
    z, y = _queries(model, demos, (B,), n, [0, 1, 2], seed=3)
    rng = np.random.default_rng(7)
    A = rng.normal(size=(P, P))
    step = 1e-3 * (A @ A.T / P + np.eye(P))
    if kind == "per DoF":
        noise = [1e-3, 2e-3, 5e-4]
    elif kind == "per time step, correlated":
        noise = step
    elif kind == "per time step, not symmetric":
        noise = step + 1e-4 * np.triu(np.ones((P, P)), 1)
    elif kind == "whole sequence":
        M = rng.normal(size=(n * P, n * P))
        noise = 1e-3 * (M @ M.T / (n * P) + np.eye(n * P))
    else:
        M = rng.normal(size=(B, n * P, n * P))
        noise = 1e-3 * (M @ M.transpose(0, 2, 1) / (n * P) + np.eye(n * P))
        if kind == "per query with NaN":
            y[0, 1, 2] = y[5, 0, 0] = float("nan")
    fast, ref, _ = _both(model, z, y, noise=torch.tensor(noise, dtype=F64))
    _assert_conditioned_equal(fast, ref)


def test_table_path_single_query_and_batch_of_one(fitted):
    model, demos = fitted
    z, y = _queries(model, demos, (8,), 3, [0, 1, 2], seed=4)
    lay = model.layout()
    _, obs = lay.observations(z, y)
    blocks = model.prior_blocks()
    o, _ = observed_blocks(obs.dof_idx)
    mo, co, N = blocks.mean_rows(o), blocks.cov_rows(o, o), lay.n_basis
    for sl in (0, slice(0, 1)):                        # no batch dims, and a batch of 1
        args = (obs.phi[sl], obs.dof_idx, obs.y[sl], obs.mask[sl], obs.noise, N)
        fast = condition_observed_rows(mo, co, obs.phi[sl], obs.rows, obs.row_idx[sl],
                                       *args[1:])
        ref = condition_observed(mo, co, *args)
        assert fast.log_likelihood.shape == ref.log_likelihood.shape
        _assert_conditioned_equal(fast, ref)


def test_table_path_velocities(fitted):
    model, demos = fitted
    z, y = _queries(model, demos, (15,), 3, [0, 1, 2], seed=5)
    v = 0.1 * torch.randn(y.shape, generator=torch.Generator().manual_seed(1), dtype=F64)
    fast, ref, _ = _both(model, z, y, velocities=v)
    _assert_conditioned_equal(fast, ref)


def test_float32_table_path(fitted):
    model, demos = fitted
    m32 = copy.deepcopy(model).to(torch.float32)
    z, y = _queries(model, demos, (20,), 4, [0, 1, 2], seed=6)
    fast, ref, _ = _both(m32, z.float(), y.float())
    fast64, _, _ = _both(model, z, y)
    assert fast.chol.dtype == fast.z.dtype == fast.log_likelihood.dtype == torch.float32
    assert "alpha" not in fast.__dict__                          # the torch operators
    # float32 rounding: both float32 paths as close to each other as to float64
    for a, b, c in ((fast.log_likelihood, ref.log_likelihood, fast64.log_likelihood),
                    (fast.z, ref.z, fast64.z), (fast.alpha, ref.alpha, fast64.alpha)):
        assert_rel(a, b, 1e-3)
        assert_rel(a, c, 1e-3)
        assert_rel(b, c, 1e-3)
    post = m32.condition(z.float(), y.float())
    assert post.trajectory(torch.linspace(0, 1, 7), [3, 4]).mean.dtype == torch.float32


def test_row_table_equals_reference_kernels(fitted):
    model, _ = fitted
    lay = model.layout()
    o = torch.tensor([0, 2, 4])
    blocks = model.prior_blocks()
    mo, co, N = blocks.mean_rows(o), blocks.cov_rows(o, o), lay.n_basis
    rows = model.basis(torch.tensor([0.0, 0.13, 0.5, 0.77, 1.0], dtype=F64))   # (U, N)
    U, C = rows.shape[0], 3
    G, hm = row_table(rows, co, mo, C)
    # the same table by the per-entry kernels: entry c * U + u is row u on block c
    pos = torch.arange(C).repeat_interleave(U)
    phi = rows.repeat(C, 1)
    ref = innovation_cov(h_times(phi, co, pos, C, N), h_rows(phi, pos, C))
    assert_rel(G, ref)
    assert_rel(hm, h_vec(phi, mo, pos, C, N))


def test_exact_noise_error_unchanged(compiled):
    """Zero noise with a repeated phase: the same clear error from both paths, with the
    same (query..., component) index."""
    demos = _demos(5)
    model = tp.InteractionProMP(n_components=2, n_basis=8).fit(demos)
    z, y = _queries(model, demos, (2, 3), 3, [0, 1, 2], seed=8)
    z[1, 2, 1] = z[1, 2, 0]                              # query (1, 2) repeats a phase
    lay = model.layout()
    _, obs = lay.observations(z, y, None, 0.0)
    assert obs.rows is not None
    blocks = model.prior_blocks()
    o, _ = observed_blocks(obs.dof_idx)
    mo, co, N = blocks.mean_rows(o), blocks.cov_rows(o, o), lay.n_basis
    with pytest.raises(ValueError, match="zero noise") as fast:
        condition_observed_rows(mo, co, obs.phi, obs.rows, obs.row_idx, obs.dof_idx, obs.y,
                                obs.mask, obs.noise, N)
    with pytest.raises(ValueError, match="zero noise") as ref:
        condition_observed(mo, co, obs.phi, obs.dof_idx, obs.y, obs.mask, obs.noise, N)
    assert str(fast.value) == str(ref.value)
    # the index names the query dims (2, 3) and the component, not a flat query index
    assert re.search(r"query \(1, 2\), component \d\)", str(fast.value))
    with pytest.raises(ValueError, match="zero noise"):
        model.condition(z, y, noise=0.0)
    # exact observations that keep S positive definite are conditioned on exactly
    z2, y2 = _queries(model, demos, (6,), 2, [0, 1, 2], seed=9)
    fast2, ref2, _ = _both(model, z2, y2, noise=0.0)
    _assert_conditioned_equal(fast2, ref2)


def test_jitter_fallback_equals_reference():
    """A singular innovation covariance with non-zero noise variances (a zero prior and a
    rank-deficient noise matrix) factors with jitter, the same in both paths."""
    C, N, K, U, n = 2, 4, 2, 6, 3
    rows = torch.rand(U, N, generator=torch.Generator().manual_seed(0), dtype=F64)
    mo = torch.randn(K, C * N, generator=torch.Generator().manual_seed(1), dtype=F64)
    co = torch.zeros(K, C * N, C * N, dtype=F64)
    B, m = 5, n * C
    gen = torch.Generator().manual_seed(2)
    row_idx = torch.stack([torch.randperm(U, generator=gen)[:n] for _ in range(B)])
    row_idx = row_idx.repeat_interleave(C, -1)                          # (B, m) time-major
    dof_idx = torch.tensor([0, 1] * n)
    phi = rows[row_idx]
    y = torch.randn(B, m, generator=gen, dtype=F64)
    mask = torch.ones(B, m, dtype=torch.bool)
    noise = torch.block_diag(*[torch.ones(C, C, dtype=F64)] * n)        # PSD, singular
    assert bool(torch.linalg.cholesky_ex(noise)[1] > 0)
    fast = condition_observed_rows(mo, co, phi, rows, row_idx, dof_idx, y, mask, noise, N)
    ref = condition_observed(mo, co, phi, dof_idx, y, mask, noise, N)
    _assert_conditioned_equal(fast, ref)


# --------------------------------------------------------------------------- the model
@pytest.mark.parametrize("nan", [False, True])
def test_model_condition_and_trajectory_equal_generic_path(fitted, nan):
    model, demos = fitted
    z, y = _queries(model, demos, (4, 10), 5, [0, 1, 2], seed=10)
    if nan:
        y[0, 3, 1, 2] = y[2, 2, 4] = float("nan")
    lay = model.layout()
    post = model.condition(z, y)
    assert post.log_likelihood.shape == (4, 10, model.n_components)
    ref = condition_mixture(lay, torch.log(model.weights_), model.means_, model.covariances_,
                            None, z, y)                  # no cached blocks: the generic path
    assert_rel(post.log_likelihood, ref.log_likelihood)
    assert_rel(post.probs, ref.probs)
    assert torch.equal(post.component, ref.component)
    phase_out = torch.linspace(0, 1, 17, dtype=F64)
    for mode in ("map", "mixture"):
        a = post.trajectory(phase_out, model.inferred, mode=mode)
        b = ref.trajectory(phase_out, model.inferred, mode=mode)
        assert a.mean.stride() == b.mean.stride()
        assert_rel(a.mean, b.mean)
        assert_rel(a.std, b.std, 1e-9)
    assert_rel(post.means, ref.means)
    assert_rel(post.covariances, ref.covariances, 1e-9)


def test_component_mean_rows_lazy_alpha_equals_all_components(fitted, monkeypatch):
    model, demos = fitted
    monkeypatch.setattr(rows_factor, "COMPILED_ROWS", False)       # alpha formed lazily
    z, y = _queries(model, demos, (50,), 4, [0, 1, 2], seed=11)
    c, _, _ = _both(model, z, y)
    blocks, idx = model.prior_blocks(), torch.tensor(model.inferred)
    mr, cr = blocks.mean_rows(idx), blocks.cov_rows(idx, c.blocks)
    comp = (c.log_likelihood + torch.log(model.weights_)).argmax(-1)
    lazy = component_mean_rows(mr, cr, c, comp)                      # alpha of C only
    assert "alpha" not in c.__dict__
    full = select_component(comp, posterior_mean_rows(mr, cr, c))    # every alpha
    assert "alpha" in c.__dict__
    assert_rel(lazy, full)
    assert_rel(component_mean_rows(mr, cr, c, comp), full)          # cached alpha now
    assert_rel(c.alpha, back_solve(c.chol, c.z))


def test_trajectory_var_in_chunks_of_the_fast_factors(fitted):
    model, demos = fitted
    z, y = _queries(model, demos, (9,), 3, [0, 1, 2], seed=12)
    c, _, _ = _both(model, z, y)
    phi_out = model.basis(torch.linspace(0, 1, 6, dtype=F64))
    dofs = torch.tensor(model.inferred)
    D, N = model.n_dofs, model.n_basis
    whole = posterior_trajectory_var(model.covariances_, c, phi_out, dofs, D, N)
    chunks = posterior_trajectory_var(model.covariances_, c, phi_out, dofs, D, N,
                                      max_bytes=1)
    assert_rel(chunks, whole)
    sub = dataclasses.replace(c, z=None, log_likelihood=None)
    assert sub.chol is c.chol


def test_log_density_leaves_the_factor_alone(fitted):
    """One observed entry: the diagonal of the (K, 1, 1) factor is a dense view of it."""
    model, _ = fitted
    lay = model.layout()
    _, obs = lay.observations(torch.tensor([0.4], dtype=F64), torch.tensor([[0.1]], dtype=F64),
                              [1])
    blocks = model.prior_blocks()
    o, _ = observed_blocks(obs.dof_idx)
    c = condition_observed(blocks.mean_rows(o), blocks.cov_rows(o, o), obs.phi, obs.dof_idx,
                           obs.y, obs.mask, obs.noise, lay.n_basis)
    assert c.chol.shape == (model.n_components, 1, 1) and bool((c.chol > 0).all())
    S = c.chol @ c.chol.mT
    assert_rel(c.log_likelihood,
               -0.5 * (c.z.pow(2).sum(-1) + torch.logdet(S) + np.log(2 * np.pi)))


# --------------------------------------------------------------------------- helpers
@pytest.mark.parametrize("shape", [(7,), (3, 4)])
def test_select_component_indexing_equals_gather(shape):
    gen = torch.Generator().manual_seed(0)
    K = 3
    x = torch.randn(K, *shape, 5, 4, generator=gen, dtype=F64).movedim(0, len(shape))
    assert not x.is_contiguous()                                        # a strided view
    comp = torch.randint(0, K, shape, generator=gen)
    got = select_component(comp, x)
    idx = comp.reshape(*shape, 1, 1, 1).expand(*shape, 1, 5, 4)
    assert torch.equal(got, x.gather(len(shape), idx).squeeze(len(shape)))
    # a 0-d component and broadcast query dims keep the gather
    assert torch.equal(select_component(torch.tensor(1), x[(0,) * len(shape)]),
                       x[(0,) * len(shape)][1])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_table_path_on_cuda_equals_cpu(fitted):
    model, demos = fitted
    z, y = _queries(model, demos, (64,), 5, [0, 1, 2], seed=13)
    mc = copy.deepcopy(model).to("cuda")
    a = model.condition(z, y)
    b = mc.condition(z.cuda(), y.cuda())
    assert b.log_likelihood.is_cuda and b.probs.is_cuda
    assert_rel(b.log_likelihood.cpu(), a.log_likelihood, 1e-9)
    phase_out = torch.linspace(0, 1, 11, dtype=F64)
    assert_rel(b.trajectory(phase_out.cuda(), model.inferred).mean.cpu(),
               a.trajectory(phase_out, model.inferred).mean, 1e-9)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 70), st.integers(1, 4), st.integers(1, 12), st.integers(1, 9),
       st.floats(1e-6, 10.0), st.integers(0, 2 ** 31 - 1))
def test_compiled_kernel_equals_a_dense_reference(B, K, m, W, noise_scale, seed):
    """:func:`rows_kernel.factor_rows` on random tables (repeated entries allowed, chunks
    of 32 with a partial last one): ``U^T U = S``, ``z``, ``alpha`` and ``log N(r; 0, S)``
    equal a dense torch reference (1e-10 relative)."""
    from torchpromp.core import rows_kernel
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(K, W, W + 2, generator=g, dtype=F64)
    G = A @ A.mT / (W + 2)                                           # (K, W, W), PSD
    hm = torch.randn(K, W, generator=g, dtype=F64)
    ap = torch.randint(0, W, (B, m), generator=g)
    y = torch.randn(B, m, generator=g, dtype=F64)
    noise = noise_scale * (0.5 + torch.rand(m, generator=g, dtype=F64))
    U, z, alpha, ll = (torch.empty(B, K, m, m, dtype=F64), torch.empty(B, K, m, dtype=F64),
                       torch.empty(B, K, m, dtype=F64), torch.empty(B, K, dtype=F64))
    bad = rows_kernel.factor_rows(G.numpy(), hm.numpy(), ap.numpy(), y.numpy(), noise.numpy(),
                                  U.numpy(), z.numpy(), alpha.numpy(), ll.numpy())
    assert bad == -1
    S = G[:, ap[:, :, None], ap[:, None, :]].transpose(0, 1) + torch.diag(noise)  # (B, K, m, m)
    r = y[:, None, :] - hm[:, ap].transpose(0, 1)                   # (B, K, m)
    L = torch.linalg.cholesky(S)
    assert bool((U.tril(-1) == 0).all())
    assert_rel(U.mT, L)
    assert_rel(z, torch.linalg.solve_triangular(L, r[..., None], upper=False)[..., 0])
    assert_rel(alpha, torch.linalg.solve(S, r[..., None])[..., 0], 1e-8)
    ref = torch.distributions.MultivariateNormal(torch.zeros(m, dtype=F64), S).log_prob(r)
    assert_rel(ll, ref)
