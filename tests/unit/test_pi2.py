"""PI^2 (torchpromp.extensions.pi2): the update against a NumPy reference, monotone descent
in expectation on a convex cost, determinism, the circular-obstacle cost against NumPy
references, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchpromp.extensions import CircularObstacleCost, path_weights, pi2_optimize

pytestmark = pytest.mark.usefixtures("one_thread")


def quadratic(target, A=None):
    """Convex cost ``(x - target)^T A (x - target)`` over a batch ``(S, d)``."""
    t = torch.as_tensor(target, dtype=torch.float64)
    A = torch.eye(t.numel(), dtype=torch.float64) if A is None else A

    def cost(x):
        d = x - t
        return torch.einsum("si,ij,sj->s", d, A, d)
    return cost


def rbf(T, N):
    z = np.linspace(0, 1, T)[:, None]
    c = np.linspace(0, 1, N)[None]
    b = np.exp(-(z - c) ** 2 / (2 * 0.02))
    return torch.as_tensor(b / b.sum(1, keepdims=True))


# ----------------------------------------------------------------------------- the update
def test_one_update_matches_numpy_reference():
    d, S, scale, lam = 4, 7, 0.5, 0.2
    rng = np.random.default_rng(0)
    A = rng.standard_normal((d, d))
    cov = A @ A.T + d * np.eye(d)
    target = rng.standard_normal(d)
    theta0 = rng.standard_normal(d)
    res = pi2_optimize(theta0, cov, quadratic(target), n_iter=1, n_samples=S,
                       noise_scale=scale, temperature=lam,
                       generator=torch.Generator().manual_seed(3))
    # independent reference: the same standard normals, NumPy Cholesky and weights
    z = torch.randn(S, d, generator=torch.Generator().manual_seed(3),
                    dtype=torch.float64).numpy()
    eps = scale * z @ np.linalg.cholesky(cov).T
    costs = ((theta0 + eps - target) ** 2).sum(1)
    p = np.exp(-(costs - costs.min()) / (lam * (costs.max() - costs.min())))
    p /= p.sum()
    expected = theta0 + p @ eps
    np.testing.assert_allclose(res.mean.numpy(), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res.sample_costs[0].numpy(), costs, rtol=1e-12)
    assert res.costs.shape == (2,) and res.means.shape == (2, d)
    np.testing.assert_allclose(float(res.costs[0]), ((theta0 - target) ** 2).sum())
    np.testing.assert_allclose(float(res.costs[1]), ((expected - target) ** 2).sum())


def test_path_weights_reference_and_equal_costs():
    c = torch.tensor([3.0, 1.0, 2.0, 5.0], dtype=torch.float64)
    w = path_weights(c, 0.1)
    ref = np.exp(-10 * (c.numpy() - 1.0) / 4.0)
    np.testing.assert_allclose(w.numpy(), ref / ref.sum(), rtol=1e-12)
    assert torch.equal(path_weights(torch.ones(5, dtype=torch.float64), 0.1),
                       torch.full((5,), 0.2, dtype=torch.float64))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=2, max_size=30),
       st.floats(0.01, 10.0))
def test_path_weights_properties(costs, temperature):
    c = torch.tensor(costs, dtype=torch.float64)
    w = path_weights(c, temperature)
    assert bool((w >= 0).all()) and abs(float(w.sum()) - 1.0) < 1e-9
    order = torch.argsort(c)
    assert bool((w[order].diff() <= 1e-12).all())       # cheaper rollouts weigh more


def test_descends_monotonically_in_expectation_on_a_convex_cost():
    d = 6
    rng = np.random.default_rng(1)
    A = rng.standard_normal((d, d))
    H = torch.as_tensor(A @ A.T / d + 0.5 * np.eye(d))             # well-conditioned SPD
    target = torch.as_tensor(rng.standard_normal(d) * 3)
    cost = quadratic(target, H)
    curves = torch.stack([
        pi2_optimize(torch.zeros(d, dtype=torch.float64), torch.eye(d, dtype=torch.float64),
                     cost, n_iter=25, n_samples=16, noise_scale=1.0, decay=0.9,
                     generator=torch.Generator().manual_seed(s)).costs
        for s in range(40)])
    # with decaying exploration the expected cost decreases at every iteration (with a
    # constant one it would level off at a floor set by the noise)
    mean = curves.mean(0)
    assert bool((mean.diff() < 0).all()), mean        # monotone in expectation
    assert float(mean[-1]) < 1e-2 * float(mean[0])
    # and from a single seed the cost is never worse than the start at the end
    assert bool((curves[:, -1] < curves[:, 0]).all())


def test_deterministic_for_a_seed_and_different_for_another():
    cost = quadratic([1.0, -2.0, 0.5])
    run = lambda s: pi2_optimize([0.0, 0.0, 0.0], torch.eye(3), cost, n_iter=5,
                                 n_samples=8, generator=torch.Generator().manual_seed(s))
    a, b, c = run(7), run(7), run(8)
    assert torch.equal(a.means, b.means) and torch.equal(a.costs, b.costs)
    assert not torch.equal(a.means, c.means)
    # the default generator is seeded too
    d1 = pi2_optimize([0.0, 0.0, 0.0], torch.eye(3), cost, n_iter=3)
    d2 = pi2_optimize([0.0, 0.0, 0.0], torch.eye(3), cost, n_iter=3)
    assert torch.equal(d1.mean, d2.mean)


def test_does_not_mutate_inputs():
    mean = torch.zeros(3, dtype=torch.float64)
    cov = torch.eye(3, dtype=torch.float64)
    pi2_optimize(mean, cov, quadratic([1.0, 1.0, 1.0]), n_iter=3)
    assert torch.equal(mean, torch.zeros(3, dtype=torch.float64))
    assert torch.equal(cov, torch.eye(3, dtype=torch.float64))


def test_exploration_covariance_zero_singular_or_indefinite():
    from torchpromp.extensions.pi2 import exploration_factor
    cost = quadratic([1.0, -2.0, 0.5])
    with pytest.raises(ValueError, match="no positive variance"):
        pi2_optimize([0.0, 0.0, 0.0], torch.zeros(3, 3, dtype=torch.float64), cost, n_iter=2)
    with pytest.raises(ValueError, match="not positive semidefinite: smallest eigenvalue -1"):
        pi2_optimize([0.0, 0.0, 0.0], torch.diag(torch.tensor([1.0, -1.0, 1.0],
                                                              dtype=torch.float64)),
                     cost, n_iter=2)
    # a singular (rank-1) covariance explores only along its direction
    u = torch.tensor([1.0, 2.0, -1.0], dtype=torch.float64)
    S = torch.outer(u, u)
    L = exploration_factor(S)
    torch.testing.assert_close(L @ L.T, S, atol=1e-12, rtol=0)
    res = pi2_optimize([0.0, 0.0, 0.0], S, cost, n_iter=4, n_samples=8)
    step = res.mean - 0.0
    assert float(step.abs().max()) > 0
    torch.testing.assert_close(step, (step @ u) / (u @ u) * u, atol=1e-10, rtol=0)


# ----------------------------------------------------------------------------- obstacle
def test_collision_term_against_numpy_reference():
    T, N = 60, 8
    phi = rbf(T, N)
    x = torch.linspace(-1, 1, T, dtype=torch.float64)
    fixed = torch.stack([x, torch.zeros(T, dtype=torch.float64)], -1)
    cost = CircularObstacleCost((0.1, 0.05), 0.3, phi, fixed=fixed, robot_dims=[1])
    w = torch.as_tensor(np.random.default_rng(2).normal(0, 0.2, (5, N)))
    y = (phi @ w.T).T.numpy()                                         # (5, T)
    dist = np.sqrt((x.numpy() - 0.1) ** 2 + (y - 0.05) ** 2)
    ref = np.maximum(0, 1 - dist / 0.3).mean(1)
    np.testing.assert_allclose(cost(w).numpy(), ref, rtol=1e-12)
    p = cost.path(w)
    assert p.shape == (5, T, 2)
    assert torch.equal(p[..., 0], x.expand(5, T))
    # far away: no collision
    assert float(cost(torch.full((1, N), 10.0, dtype=torch.float64))[0]) == 0.0


def test_robot_fills_all_coordinates_without_fixed():
    T, N = 20, 5
    phi = rbf(T, N)
    w = torch.randn(2 * N, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    cost = CircularObstacleCost((0.0, 0.0), 1.0, phi, robot_dims=[1, 0])
    p = cost.path(w)
    np.testing.assert_allclose(p[:, 1].numpy(), (phi @ w[:N]).numpy())   # DoF 0 -> coord 1
    np.testing.assert_allclose(p[:, 0].numpy(), (phi @ w[N:]).numpy())


@pytest.mark.parametrize("deviation", ["mahalanobis", "euclidean"])
def test_deviation_term_against_numpy_reference(deviation):
    T, N = 30, 6
    rng = np.random.default_rng(4)
    A = rng.standard_normal((N, N))
    S = A @ A.T + 0.1 * np.eye(N)
    mu = rng.standard_normal(N)
    w = rng.standard_normal((3, N))
    cost = CircularObstacleCost((5.0,), 0.1, rbf(T, N), reference_mean=mu, reference_cov=S,
                                deviation=deviation, collision_weight=2.0,
                                deviation_weight=0.5)
    diff = w - mu
    ref = (np.einsum("si,ij,sj->s", diff, np.linalg.inv(S), diff) if deviation == "mahalanobis"
           else (diff ** 2).sum(1))
    t = cost.terms(torch.as_tensor(w))
    np.testing.assert_allclose(t["deviation"].numpy(), ref, rtol=1e-9)
    np.testing.assert_allclose(cost(torch.as_tensor(w)).numpy(),
                               2.0 * t["collision"].numpy() + 0.5 * ref, rtol=1e-12)


def test_pi2_removes_a_collision():
    T, N = 50, 8
    phi = rbf(T, N)
    x = torch.linspace(-1, 1, T, dtype=torch.float64)
    fixed = torch.stack([x, torch.zeros(T, dtype=torch.float64)], -1)
    mu = torch.zeros(N, dtype=torch.float64)
    cov = 0.05 * torch.eye(N, dtype=torch.float64)
    cost = CircularObstacleCost((0.0, 0.0), 0.2, phi, fixed=fixed, robot_dims=[1],
                                reference_mean=mu, reference_cov=cov,
                                collision_weight=100.0, deviation_weight=0.1)
    res = pi2_optimize(mu, cov, cost, n_iter=30, n_samples=20, noise_scale=0.5,
                       generator=torch.Generator().manual_seed(0))
    before = cost.terms(mu[None])["collision"]
    after = cost.terms(res.mean[None])["collision"]
    assert float(before) > 0.05 and float(after) < 0.1 * float(before)
    assert float(res.costs[-1]) < 0.2 * float(res.costs[0])


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("radius", [-0.1, 0.0, float("nan"), float("inf")])
def test_bad_radius(radius):
    with pytest.raises(ValueError, match="radius"):
        CircularObstacleCost((0.0, 0.0), radius, rbf(10, 4))


def test_bad_obstacle_arguments():
    phi = rbf(10, 4)
    with pytest.raises(TypeError, match="radius"):
        CircularObstacleCost((0.0, 0.0), "1", phi)
    with pytest.raises(ValueError, match="deviation"):
        CircularObstacleCost((0.0,), 1.0, phi, deviation="l1")
    with pytest.raises(ValueError, match="collision_weight"):
        CircularObstacleCost((0.0,), 1.0, phi, collision_weight=-1.0)
    with pytest.raises(ValueError, match="fixed"):
        CircularObstacleCost((0.0, 0.0), 1.0, phi, fixed=torch.zeros(9, 2))
    with pytest.raises(ValueError, match="robot_dims"):
        CircularObstacleCost((0.0, 0.0), 1.0, phi, fixed=torch.zeros(10, 2), robot_dims=[2])
    with pytest.raises(ValueError, match="reference_cov"):
        CircularObstacleCost((0.0,), 1.0, phi, reference_mean=torch.zeros(4))
    with pytest.raises(ValueError, match="reference_mean"):
        CircularObstacleCost((0.0,), 1.0, phi, reference_mean=torch.zeros(5),
                             deviation="euclidean")
    with pytest.raises(ValueError, match="weights"):
        CircularObstacleCost((0.0,), 1.0, phi)(torch.zeros(3, 5))


def test_bad_pi2_arguments():
    cost = quadratic([0.0, 0.0])
    eye = torch.eye(2)
    with pytest.raises(ValueError, match="n_iter"):
        pi2_optimize([0.0, 0.0], eye, cost, n_iter=0)
    with pytest.raises(TypeError, match="n_samples"):
        pi2_optimize([0.0, 0.0], eye, cost, n_samples=2.5)
    with pytest.raises(ValueError, match="temperature"):
        pi2_optimize([0.0, 0.0], eye, cost, temperature=0.0)
    with pytest.raises(ValueError, match="decay"):
        pi2_optimize([0.0, 0.0], eye, cost, decay=1.5)
    with pytest.raises(ValueError, match="cov"):
        pi2_optimize([0.0, 0.0], torch.eye(3), cost)
    with pytest.raises(ValueError, match="mean"):
        pi2_optimize([[0.0, 0.0]], eye, cost)
    with pytest.raises(TypeError, match="callable"):
        pi2_optimize([0.0, 0.0], eye, "cost")
    with pytest.raises(ValueError, match="cost_fn"):
        pi2_optimize([0.0, 0.0], eye, lambda x: x.sum())               # not (S,)
    with pytest.raises(ValueError, match="non-finite"):
        pi2_optimize([0.0, 0.0], eye, lambda x: x[:, 0] * float("nan"))
