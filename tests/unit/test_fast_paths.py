"""Fast paths of issue 12 equal their references (1e-10).

* ``model.condition`` conditions on the cached observed blocks of the prior
  (:class:`PriorBlocks` + :func:`condition_observed`); it must equal the generic
  :func:`condition_gaussians` path and a dense numpy reference (explicit ``H``), with NaN
  entries, K = 1 and several DoFs, and the cache must follow changes of the parameters.
* :class:`OnlineConditioner` runs one block-diagonal LAPACK factorization for all K; it
  must equal a dense numpy Kalman reference.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.core.conditioning import condition_gaussians, condition_observed, cov_block
from torchpromp.model.posterior import condition_mixture
from torchpromp.model.prior_blocks import PriorBlocks

F64 = torch.float64
pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module", params=[1, 3], ids=["K1", "K3"])
def fitted(request, make_sine_demos):
    demos = make_sine_demos(3)
    return tp.InteractionProMP(n_components=request.param, n_basis=8).fit(demos), demos


def dense_reference(model, z, y, dofs, noise):
    """numpy: explicit H over the observed entries, eq. (5) and (18), per query."""
    mu = model.means_.numpy()
    S = model.covariances_.numpy()
    D, N, K = model.n_dofs, model.n_basis, model.n_components
    phi = model.basis(torch.as_tensor(z)).numpy()                    # (..., n, N)
    lls, means = [], []
    for q in range(z.shape[0]):
        rows, vals = [], []
        for i in range(z.shape[1]):
            for p, d in enumerate(dofs):
                if np.isnan(y[q, i, p]):
                    continue
                h = np.zeros(D * N)
                h[d * N:(d + 1) * N] = phi[q, i]
                rows.append(h)
                vals.append(y[q, i, p])
        H, v = np.array(rows), np.array(vals)
        ll_q, m_q = [], []
        for k in range(K):
            Sy = H @ S[k] @ H.T + noise * np.eye(len(v))
            r = v - H @ mu[k]
            sol = np.linalg.solve(Sy, r)
            _, logdet = np.linalg.slogdet(Sy)
            ll_q.append(-0.5 * (r @ sol + logdet + len(v) * np.log(2 * np.pi)))
            m_q.append(mu[k] + S[k] @ H.T @ sol)
        lls.append(ll_q)
        means.append(m_q)
    return np.array(lls), np.array(means)                            # (B, K), (B, K, D*N)


@pytest.mark.parametrize("dofs", [None, [3, 0], [0, 1, 4]], ids=["default", "unsorted", "3dofs"])
def test_model_condition_equals_generic_and_dense(fitted, dofs):
    model, demos = fitted
    lay = model.layout()
    obs_dofs = lay.resolve(dofs, lay.observed)
    rng = np.random.default_rng(0)
    B, n = 4, 5
    z = np.sort(rng.uniform(0, 1, size=(B, n)), -1)
    y = np.stack([demos.trajectories[q].numpy()[(z[q] * (len(demos.trajectories[q]) - 1))
                                                .astype(int)][:, obs_dofs] for q in range(B)])
    y = y + 0.01 * rng.normal(size=y.shape)
    y[0, 1, 0] = np.nan                                                # missing entries
    y[2, :, -1] = np.nan
    noise = 1e-3
    zt, yt = torch.tensor(z), torch.tensor(y)
    post = model.condition(zt, yt, dofs=dofs, noise=noise)
    assert post.prior_blocks is not None                              # the cached path ran
    ref = condition_mixture(lay, torch.log(model.weights_), model.means_, model.covariances_,
                            torch.zeros(model.n_components, dtype=F64), zt, yt, dofs, noise)
    assert ref.prior_blocks is None                                   # the generic path
    ll_d, means_d = dense_reference(model, z, y, obs_dofs, noise)
    torch.testing.assert_close(post.log_likelihood, ref.log_likelihood, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(post.log_likelihood.numpy(), ll_d, rtol=1e-10, atol=1e-8)
    torch.testing.assert_close(post.probs, ref.probs, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(post.means.numpy(), means_d, rtol=1e-10, atol=1e-10)
    phase_out = torch.linspace(0, 1, 17, dtype=F64)
    out = [d for d in range(model.n_dofs) if d not in obs_dofs]
    for mode in ("map", "mixture"):
        a, b = post.trajectory(phase_out, out, mode=mode), ref.trajectory(phase_out, out, mode=mode)
        torch.testing.assert_close(a.mean, b.mean, rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(a.std, b.std, rtol=1e-10, atol=1e-10)
    # dense: the MAP component's mean trajectory from the dense posterior weights
    C = post.component.numpy()
    phi = model.basis(phase_out).numpy()
    w = means_d[np.arange(B), C].reshape(B, model.n_dofs, -1)[:, out]
    np.testing.assert_allclose(post.trajectory(phase_out, out).mean.numpy(),
                               np.einsum("tn,bqn->btq", phi, w), rtol=1e-10, atol=1e-10)


def test_single_query_and_recursive_condition(fitted):
    model, demos = fitted
    z, y = demos.phases()[2], demos.trajectories[2][:, :2]
    post = model.condition(z[[4]], y[[4]])                              # no batch dims
    again = post.condition(z[[20, 30]], y[[20, 30]])                    # generic path
    both = model.condition(z[[4, 20, 30]], y[[4, 20, 30]])
    torch.testing.assert_close(again.log_likelihood, both.log_likelihood, rtol=1e-9, atol=1e-8)
    torch.testing.assert_close(again.trajectory(z, [2, 3]).mean, both.trajectory(z, [2, 3]).mean,
                               rtol=1e-8, atol=1e-9)


def test_prior_blocks_follow_parameter_changes(fitted):
    model, demos = fitted
    z, y = demos.phases()[1][[10, 40]], demos.trajectories[1][[10, 40]][:, :2]
    phase_out = torch.linspace(0, 1, 9, dtype=F64)
    first = model.prior_blocks()
    assert model.prior_blocks() is first                                 # cached
    saved = model.means_.clone()
    try:
        with torch.no_grad():
            model.means_.add_(0.05)                                      # in place
        assert not first.matches(model.means_, model.covariances_)
        post = model.condition(z, y)
        lay = model.layout()
        ref = condition_mixture(lay, torch.log(model.weights_), model.means_.clone(),
                                model.covariances_, torch.zeros(model.n_components, dtype=F64),
                                z, y)
        torch.testing.assert_close(post.log_likelihood, ref.log_likelihood, rtol=1e-10,
                                   atol=1e-10)
        torch.testing.assert_close(post.trajectory(phase_out, [3]).mean,
                                   ref.trajectory(phase_out, [3]).mean, rtol=1e-10, atol=1e-10)
    finally:
        with torch.no_grad():
            model.means_.copy_(saved)
    assert model.prior_blocks() is not first


def test_condition_observed_equals_condition_gaussians_irregular_entries():
    g = torch.Generator().manual_seed(0)
    K, D, N, m = 2, 4, 6, 7
    A = torch.randn(K, D * N, D * N, generator=g, dtype=F64)
    cov = A @ A.mT / (D * N) + 1e-3 * torch.eye(D * N, dtype=F64)
    mean = torch.randn(3, K, D * N, generator=g, dtype=F64)                 # batched means
    dof_idx = torch.tensor([2, 0, 2, 3, 0, 0, 3])                            # not time-major
    phi = torch.rand(3, m, N, generator=g, dtype=F64)
    y = torch.randn(3, m, generator=g, dtype=F64)
    mask = torch.rand(3, m, generator=g) > 0.2
    noise = 1e-2 * torch.eye(m, dtype=F64)
    ref = condition_gaussians(mean, cov, phi, dof_idx, y, mask, noise, D, N)
    blocks = torch.tensor([0, 2, 3])
    mo = mean.reshape(3, K, D, N)[:, :, blocks].flatten(-2)
    got = condition_observed(mo, cov_block(cov, blocks, blocks, D, N), phi, dof_idx, y, mask,
                             noise, N)
    torch.testing.assert_close(got.log_likelihood, ref.log_likelihood, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(got.alpha, ref.alpha, rtol=1e-12, atol=1e-12)
    pb = PriorBlocks(mean[0], cov, D, N)
    torch.testing.assert_close(pb.cov_rows(torch.tensor([1]), blocks),
                               cov.reshape(K, D, N, D, N)[:, 1][:, :, blocks].reshape(K, N, -1))


def test_online_equals_dense_kalman(fitted):
    model, demos = fitted
    dofs, out = [0, 2, 4], [1, 3]
    phase_out = torch.linspace(0, 1, 11, dtype=F64)
    online = tp.OnlineConditioner(model, dofs=dofs, out_dofs=out, phase_out=phase_out, noise=2e-3)
    z, y = demos.phases()[5], demos.trajectories[5][:, dofs]
    steps = [3, 11, 12, 25, 33]
    for i in steps:
        probs, mean = online.update(float(z[i]), y[i])
    ll_d, means_d = dense_reference(model, z[steps].numpy()[None], y[steps].numpy()[None], dofs,
                                    2e-3)
    np.testing.assert_allclose(online.log_likelihood.numpy(), ll_d[0], rtol=1e-10, atol=1e-8)
    a = ll_d[0] + np.log(model.weights_.numpy())
    np.testing.assert_allclose(probs.numpy(), np.exp(a - np.logaddexp.reduce(a)), rtol=1e-9,
                               atol=1e-12)
    phi = model.basis(phase_out).numpy()
    w = means_d[0].reshape(model.n_components, model.n_dofs, -1)[:, out]
    np.testing.assert_allclose(online.mean.numpy(), np.einsum("tn,kqn->ktq", phi, w),
                               rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(mean.numpy(), np.einsum("tn,kqn->ktq", phi, w)[online.component],
                               rtol=1e-10, atol=1e-10)


# --------------------------------------------------------------- issue 12, second round
def _grid_queries(model, demos, dofs, B=80, n=4, seed=1, nan=True):
    """B queries observed at phases of one shared 30-step grid (few distinct phases)."""
    rng = np.random.default_rng(seed)
    grid = np.linspace(0, 1, 30)
    steps = np.sort(rng.choice(30, size=(B, n)), -1)
    z = grid[steps]
    y = np.stack([np.interp(z[q], np.linspace(0, 1, len(demos.trajectories[q % 24])),
                            demos.trajectories[q % 24].numpy()[:, d])
                  for q in range(B) for d in dofs]).reshape(B, len(dofs), n).transpose(0, 2, 1)
    y = y + 0.01 * rng.normal(size=y.shape)
    if nan:
        y[0, 1, 0] = np.nan
        y[5, :, -1] = np.nan
        y[7, 2] = np.nan
    return z, y


@pytest.mark.parametrize("dofs", [None, [3, 0], [0, 1, 4]], ids=["default", "unsorted", "3dofs"])
def test_shared_phase_table_equals_generic_and_dense(fitted, dofs):
    model, demos = fitted
    lay = model.layout()
    obs_dofs = lay.resolve(dofs, lay.observed)
    z, y = _grid_queries(model, demos, obs_dofs)
    zt, yt = torch.tensor(z), torch.tensor(y)
    _, obs = lay.observations(zt, yt, dofs)
    assert obs.rows is not None and obs.rows.shape[0] <= 30            # the table path runs
    torch.testing.assert_close(obs.phi, model.basis(zt).repeat_interleave(len(obs_dofs), -2),
                               rtol=0, atol=1e-15)
    noise = 1e-3
    post = model.condition(zt, yt, dofs=dofs, noise=noise)
    ref = condition_mixture(lay, torch.log(model.weights_), model.means_, model.covariances_,
                            torch.zeros(model.n_components, dtype=F64), zt, yt, dofs, noise)
    ll_d, means_d = dense_reference(model, z, y, obs_dofs, noise)
    torch.testing.assert_close(post.log_likelihood, ref.log_likelihood, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(post.log_likelihood.numpy(), ll_d, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(post.means.numpy(), means_d, rtol=1e-10, atol=1e-10)
    phase_out = torch.linspace(0, 1, 13, dtype=F64)
    out = [d for d in range(model.n_dofs) if d not in obs_dofs]
    for mode in ("map", "mixture"):
        a, b = post.trajectory(phase_out, out, mode=mode), ref.trajectory(phase_out, out, mode=mode)
        torch.testing.assert_close(a.mean, b.mean, rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(a.std, b.std, rtol=1e-10, atol=1e-10)


def test_shared_phase_table_with_velocities(fitted):
    model, demos = fitted
    lay = model.layout()
    z, y = _grid_queries(model, demos, [0, 1], nan=False)
    v = 0.1 * np.random.default_rng(4).normal(size=y.shape)
    zt, yt, vt = torch.tensor(z), torch.tensor(y), torch.tensor(v)
    _, obs = lay.observations(zt, yt, velocities=vt)
    assert obs.rows is not None
    post = model.condition(zt, yt, velocities=vt)
    ref = condition_mixture(lay, torch.log(model.weights_), model.means_, model.covariances_,
                            torch.zeros(model.n_components, dtype=F64), zt, yt, velocities=vt)
    torch.testing.assert_close(post.log_likelihood, ref.log_likelihood, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(post.means, ref.means, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("nan", [False, True])
def test_one_observation_equals_dense(fitted, nan):
    model, demos = fitted
    z = np.array([[0.37]])
    y = demos.trajectories[3].numpy()[[20], :2][None].copy()
    if nan:
        y[0, 0, 1] = np.nan
    post = model.condition(torch.tensor(z[0]), torch.tensor(y[0]), noise=2e-3)
    ll_d, means_d = dense_reference(model, z, y, [0, 1], 2e-3)
    np.testing.assert_allclose(post.log_likelihood.numpy(), ll_d[0], rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(post.means.numpy(), means_d[0], rtol=1e-10, atol=1e-10)
    phase_out = torch.linspace(0, 1, 21, dtype=F64)
    C = int(post.component)
    w = means_d[0, C].reshape(model.n_dofs, -1)[[2, 3, 4]]
    np.testing.assert_allclose(post.trajectory(phase_out, [2, 3, 4]).mean.numpy(),
                               model.basis(phase_out).numpy() @ w.T, rtol=1e-10, atol=1e-10)


def test_output_basis_cache_follows_changes_and_keeps_errors(fitted):
    model, demos = fitted
    post = model.condition(demos.phases()[0][[5]], demos.trajectories[0][[5], :2])
    phase_out = torch.linspace(0, 1, 9, dtype=F64)
    first = post.trajectory(phase_out, [2]).mean
    again = post.trajectory(phase_out, [2]).mean
    torch.testing.assert_close(first, again, rtol=0, atol=0)
    with torch.no_grad():
        phase_out.mul_(0.5)                                                # in place
    moved = post.trajectory(phase_out, [2]).mean
    fresh = post.trajectory(phase_out.clone(), [2]).mean
    torch.testing.assert_close(moved, fresh, rtol=0, atol=0)
    assert not torch.allclose(moved, first)
    bad = phase_out.clone()
    bad[3] = float("nan")
    with pytest.raises(ValueError, match="phase_out: contains NaN"):
        post.trajectory(bad, [2])
    bad[3] = 1.5
    with pytest.raises(ValueError, match=r"phase_out: phase must lie in \[0, 1\]"):
        post.trajectory(bad, [2])
    with torch.no_grad():
        phase_out[0] = float("inf")                                        # cached tensor
    with pytest.raises(ValueError, match="phase_out: contains inf"):
        post.trajectory(phase_out, [2])


@pytest.mark.parametrize("z,msg", [([0.2, float("nan")], "phase: contains NaN at index"),
                                   ([0.2, 1.2], r"phase: phase must lie in \[0, 1\]"),
                                   ([float("inf"), 0.1], "phase: contains inf"),
                                   ([-0.1, 0.1], r"phase: phase must lie in \[0, 1\]")])
def test_observation_phase_errors_unchanged(fitted, z, msg):
    model, demos = fitted
    y = demos.trajectories[0][[3, 9], :2]
    with pytest.raises(ValueError, match=msg):
        model.condition(torch.tensor(z, dtype=F64), y)
    with pytest.raises(ValueError, match=msg):                            # batched
        model.condition(torch.tensor([z] * 3, dtype=F64), y.expand(3, 2, 2))
    y_inf = y.clone()
    y_inf[1, 0] = float("inf")
    with pytest.raises(ValueError, match="values: inf at index"):
        model.condition(torch.tensor([0.2, 0.3], dtype=F64), y_inf)


@pytest.mark.parametrize("B", [1, 6, 80], ids=["one", "few", "grouped"])
def test_component_mean_rows_equals_all_components_then_select(fitted, B):
    """The MAP path forms the posterior mean of the chosen component only (per query, one
    GEMM per component for large batches); it equals all K means then the selection."""
    from torchpromp.core.observation_rows import (
        observed_blocks,
    )
    from torchpromp.core.posterior_update import component_mean_rows, posterior_mean_rows
    from torchpromp.core.trajectory import (
        select_component,
    )
    model, demos = fitted
    z, y = _grid_queries(model, demos, [0, 1], B=max(B, 8))
    zt, yt = torch.tensor(z[:B]), torch.tensor(y[:B])
    if B == 1:
        zt, yt = zt[0], yt[0]
    post = model.condition(zt, yt)
    blocks, c = model.prior_blocks(), post.conditioned
    rows = torch.tensor([2, 4])
    mr, cr = blocks.mean_rows(rows), blocks.cov_rows(rows, c.blocks)
    for comp in (post.component, torch.full_like(post.component, model.n_components - 1)):
        ref = select_component(comp, posterior_mean_rows(mr, cr, c))
        torch.testing.assert_close(component_mean_rows(mr, cr, c, comp), ref,
                                   rtol=1e-12, atol=1e-12)
    assert observed_blocks(c.dof_idx)[0].tolist() == [0, 1]


@pytest.mark.parametrize("n", [1, 2])
def test_one_query_dense_path_equals_block_path(fitted, n):
    """One query (dense ``H`` on the observed blocks, one-phase inputs) equals the same
    query as a batch of one (per-block gathers, generic inputs) to 1e-12."""
    model, demos = fitted
    P = len(model.observed)
    z = torch.linspace(0.2, 0.6, n, dtype=F64)
    v = demos.trajectories[0][5:5 + n, :P].clone()
    one = model.condition(z, v)
    ref = model.condition(z[None], v[None])
    torch.testing.assert_close(one.log_likelihood, ref.log_likelihood[0], rtol=1e-12,
                               atol=1e-12)
    torch.testing.assert_close(one.conditioned.phi, ref.conditioned.phi[0], rtol=1e-12, atol=1e-12)
    out = torch.linspace(0, 1, 11, dtype=F64)
    torch.testing.assert_close(one.trajectory(out).mean, ref.trajectory(out).mean[0],
                               rtol=1e-12, atol=1e-12)
    # a missing entry and an inf keep their meaning / error on the one-phase inputs
    v[0, 0] = float("nan")
    miss = model.condition(z, v)
    assert torch.isfinite(miss.log_likelihood).all()
    v[0, 0] = float("inf")
    with pytest.raises(ValueError, match="inf at index"):
        model.condition(z, v)


@pytest.mark.parametrize("shape", [(7, 20), (1, 7, 20), (4, 7, 20), (5, 7, 20), (300, 7, 20),
                                   (2, 3, 7, 20)])
def test_basis_product_paths_equal_a_dense_reference(shape):
    """The broadcast matmul (few leading rows) and the einsum (many, one folded GEMM) give
    ``psi(z)^T w_q`` of eq. (10) as a plain numpy reference does."""
    from torchpromp.core.trajectory import basis_product
    g = torch.Generator().manual_seed(3)
    phi = torch.rand(50, 20, generator=g, dtype=torch.float64)
    w = torch.randn(*shape, generator=g, dtype=torch.float64)
    ref = np.einsum("tn,...qn->...tq", phi.numpy(), w.numpy())
    out = basis_product(phi, w)
    assert out.shape == ref.shape
    np.testing.assert_allclose(out.numpy(), ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("m,T", [(3, 10), (40, 60), (200, 7)], ids=["few", "many", "tall"])
@pytest.mark.parametrize("with_prior", [True, False])
def test_trajectory_var_both_forms_equal_a_dense_reference(m, T, with_prior):
    """``diag(Phi_q (Sigma_qq - V^T V) Phi_q^T)`` (eq. 19) by the per-entry products and by
    the ``V_q^T V_q`` blocks (taken when ``m T > N (m + T)``) against numpy."""
    from torchpromp.core.trajectory import trajectory_var

    rng = np.random.default_rng(m * 1000 + T)
    K, D, N = 2, 3, 6
    dofs = torch.tensor([2, 0])
    A = rng.normal(size=(K, D * N, D * N))
    cov = torch.tensor(A @ A.transpose(0, 2, 1) / (D * N))
    V = torch.tensor(rng.normal(size=(K, m, 2 * N)) * 0.1)
    phi = torch.tensor(rng.uniform(size=(T, N)))
    got = trajectory_var(cov if with_prior else None, V, phi, dofs, D, N)
    for k in range(K):
        for j, d in enumerate(dofs.tolist()):
            C = cov[k, d * N:(d + 1) * N, d * N:(d + 1) * N].numpy() if with_prior else 0.0
            Vq = V[k][:, j * N:(j + 1) * N].numpy()
            ref = np.einsum("tn,np,tp->t", phi.numpy(), C - Vq.T @ Vq, phi.numpy())
            np.testing.assert_allclose(got[k, :, j].numpy(), ref, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("order", [[0, 1, 2], [2, 0], [1]], ids=["all", "unsorted", "one"])
@pytest.mark.parametrize("lead", [(), (4,), (2, 3)], ids=["shared", "B", "BxC"])
def test_times_h_t_equals_the_one_hot_rows(order, lead):
    """``A H^T`` by one GEMM per observed block (time-major entries) equals the product
    with the one-hot rows of ``H`` (:func:`h_rows`) that it replaces; entries that are not
    time-major fall back (None)."""
    from torchpromp.core.observation_rows import h_rows, observed_blocks, times_h_t
    g = torch.Generator().manual_seed(5)
    N, n, K = 6, 4, 3
    dof_idx = torch.tensor(order * n)
    blocks, pos = observed_blocks(dof_idx)
    phi = torch.rand(*lead, n * len(order), N, generator=g, dtype=F64)
    A = torch.randn(*lead, K, 7, blocks.shape[0] * N, generator=g, dtype=F64)
    ref = np.einsum("...kif,...jf->...kij", A.numpy(),
                    h_rows(phi, pos, blocks.shape[0]).numpy())
    out = times_h_t(A, phi, pos, blocks.shape[0], N)
    np.testing.assert_allclose(out.numpy(), ref, rtol=0, atol=1e-12)
    if len(order) > 1:
        ragged = torch.tensor(order * n + order[:1])
        assert times_h_t(A, torch.rand(*lead, ragged.shape[0], N, dtype=F64),
                         observed_blocks(ragged)[1], blocks.shape[0], N) is None


@pytest.mark.parametrize("batched", [False, True], ids=["one query", "batch"])
def test_kept_products_give_the_same_covariance_update(fitted, batched):
    """``keep_products=True`` keeps ``H Sigma[:, O]`` on the factors, and
    :func:`update_factor` then uses it instead of a second product: equal to forming it
    again (all DoFs observed, as in the phase-estimating conditioner's local state)."""
    from torchpromp.core.observation_rows import h_times
    from torchpromp.core.posterior_update import update_factor
    model, _ = fitted
    D, N = model.n_dofs, model.n_basis
    g = torch.Generator().manual_seed(4)
    z = torch.rand(*((6,) if batched else ()), 3, generator=g, dtype=F64)
    phi = model.basis(z).repeat_interleave(D, -2)                       # (..., 3 D, N)
    dof_idx = torch.arange(D).repeat(3)
    y = torch.randn(*z.shape[:-1], 3 * D, generator=g, dtype=F64)
    mask = torch.ones_like(y, dtype=torch.bool)
    noise = 1e-2 * torch.eye(3 * D, dtype=F64)
    args = (model.means_, model.covariances_, phi, dof_idx, y, mask, noise, D, N)
    kept, plain = condition_gaussians(*args, keep_products=True), condition_gaussians(*args)
    assert plain.h_cov is None
    torch.testing.assert_close(kept.h_cov, h_times(phi, model.covariances_, dof_idx, D, N),
                               rtol=0, atol=1e-12)
    torch.testing.assert_close(update_factor(model.covariances_, kept, None, D, N),
                               update_factor(model.covariances_, plain, None, D, N),
                               rtol=0, atol=1e-12)
