"""Low-rank-plus-diagonal covariances (mixtures of PPCA / factor analysers) against
scikit-learn's PCA and FactorAnalysis, EM monotonicity, and the model's handling."""

import itertools

import numpy as np
import pytest
import torch
from sklearn.decomposition import PCA, FactorAnalysis

import torchpromp as tp
from torchpromp.core.factor import (
    LowRankStructure,
    factor_analysis_covariance,
    ppca_covariance,
)

pytestmark = pytest.mark.usefixtures("one_thread")


def low_rank_data(seed=0, M=60, d=12, q=3):
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((M, q)) @ rng.standard_normal((q, d))
    return X + rng.standard_normal((M, d)) * rng.uniform(0.2, 1.0, d)


def sample_cov(X):
    Xc = X - X.mean(0)
    return Xc.T @ Xc / X.shape[0]


@pytest.mark.parametrize("seed, q", [(0, 1), (1, 3), (2, 6)])
def test_ppca_equals_sklearn_pca(seed, q):
    X = low_rank_data(seed)
    M = X.shape[0]
    ours = ppca_covariance(torch.tensor(sample_cov(X)), q).numpy()
    ref = PCA(q).fit(X).get_covariance()            # normalized by M - 1
    np.testing.assert_allclose(ours * M / (M - 1), ref, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("seed, q", [(0, 2), (3, 3)])
def test_factor_analysis_equals_sklearn(seed, q):
    X = low_rank_data(seed, q=q)
    ours = factor_analysis_covariance(torch.tensor(sample_cov(X)), q, n_iter=5000).numpy()
    ref = FactorAnalysis(q, tol=1e-12, max_iter=100000).fit(X).get_covariance()
    assert np.abs(ours - ref).max() < 1e-5 * np.abs(ref).max()


def test_fa_iterations_increase_the_likelihood():
    X = low_rank_data(4)
    S = torch.tensor(sample_cov(X))

    def ll(C):
        return float(-0.5 * (torch.logdet(C) + torch.trace(torch.linalg.solve(C, S))))

    values = [ll(factor_analysis_covariance(S, 3, n_iter=n)) for n in (0, 1, 5, 25, 125)]
    assert all(b >= a - 1e-12 for a, b in itertools.pairwise(values)), values
    assert values[-1] > values[0]


def weight_demos(seed=0, M=40, q=2):
    """Demos whose weights (D=2 DoFs x N=6) are low rank plus noise."""
    rng = np.random.default_rng(seed)
    N, D = 6, 2
    W = rng.standard_normal((M, q)) @ rng.standard_normal((q, D * N)) + \
        0.05 * rng.standard_normal((M, D * N))
    basis = tp.RBFBasis(N).double()
    z = torch.linspace(0, 1, 60, dtype=torch.float64)
    phi = basis(z).numpy()
    return [phi @ w.reshape(D, N).T for w in W]


def test_one_component_ppca_model_equals_sklearn():
    demos = weight_demos()
    model = tp.InteractionProMP(1, n_basis=6, covariance_type="ppca", n_factors=2,
                                reg_covar=0.0, scaling="none", obs_noise=1e-4,
                                n_init=1).fit(demos, observed=[0])
    W = model.project(demos).numpy()
    M = W.shape[0]
    ref = PCA(2).fit(W).get_covariance() * (M - 1) / M
    np.testing.assert_allclose(model.covariances_[0].numpy(), ref, rtol=1e-8, atol=1e-12)
    assert model.n_parameters() == 12 + (12 * 2 - 1 + 1)


@pytest.mark.parametrize("kind", ["ppca", "factor"])
def test_mixture_em_is_monotone_and_conditions(kind, make_two_task_demos):
    demos = make_two_task_demos(seed=2, n_per_task=(8, 8))
    model = tp.InteractionProMP(2, n_basis=6, covariance_type=kind, n_factors=3,
                                reg_covar=1e-4, obs_noise=1e-3, max_iter=60).fit(demos)
    lb = model.lower_bounds_.numpy()
    assert np.all(np.diff(lb) >= -1e-9 * np.abs(lb).max()), lb
    evals = torch.linalg.eigvalsh(model.covariances_)
    assert bool((evals > 0).all())
    d = demos[0]
    post = model.condition(d.phases()[0][:10], d.trajectories[0][:10, :1])
    assert torch.isclose(post.probs.sum(), torch.tensor(1.0, dtype=torch.float64))
    assert bool(torch.isfinite(post.trajectory(torch.linspace(0, 1, 5)).std).all())


def test_auto_regularization_with_low_rank(make_two_task_demos):
    demos = make_two_task_demos(seed=3, n_per_task=(8, 8))
    model = tp.InteractionProMP(2, n_basis=6, covariance_type="ppca", n_factors=2).fit(demos)
    assert model.coupling_shrinkage_ == 0.0 and model.reg_covar_ is not None


def test_save_load_keeps_the_structure(tmp_path, make_two_task_demos):
    demos = make_two_task_demos(seed=4)
    model = tp.InteractionProMP(2, n_basis=6, covariance_type="factor", n_factors=2,
                                reg_covar=1e-3, obs_noise=1e-3).fit(demos)
    model.save(tmp_path / "m.pt")
    back = tp.InteractionProMP.load(tmp_path / "m.pt")
    assert back.covariance_type == "factor" and back.n_factors == 2
    assert torch.equal(back.covariances_, model.covariances_)


@pytest.mark.parametrize("kwargs, match", [
    ({"covariance_type": "ppca"}, "needs n_factors"),
    ({"covariance_type": "full", "n_factors": 2}, "n_factors is for"),
    ({"covariance_type": "factor", "n_factors": 1.5}, "integer"),
    ({"covariance_type": "lowrank", "n_factors": 2}, "covariance_type must be"),
])
def test_bad_arguments(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        tp.InteractionProMP(2, **kwargs)


def test_too_many_factors(make_two_task_demos):
    demos = make_two_task_demos(seed=5)
    with pytest.raises(ValueError, match="smaller than the weight dimension"):
        tp.InteractionProMP(1, n_basis=3, covariance_type="ppca", n_factors=9,
                            reg_covar=1e-3, obs_noise=1e-3).fit(demos)
    with pytest.raises(ValueError, match="kind must be"):
        LowRankStructure("pca", 2)


def test_auto_rank_is_chosen_and_stored(tmp_path, make_two_task_demos):
    demos = make_two_task_demos(seed=6, n_per_task=(8, 8))
    model = tp.InteractionProMP(2, n_basis=6, covariance_type="ppca",
                                n_factors="auto").fit(demos)
    assert model.n_factors_ in (1, 2, 4, 8)
    assert {key[3] for key in model.selection_.scores} == {1, 2, 4, 8}
    # covariances_ = W W^T + sigma^2 I + diag(reg_): q eigenvalues above the noise floor
    ev = torch.linalg.eigvalsh(model.covariances_ - torch.diag(model.reg_))
    above = (ev > ev[:, :1] * (1 + 1e-8) + 1e-12).sum(-1)
    assert int(above.max()) <= model.n_factors_
    model.save(tmp_path / "m.pt")
    assert tp.InteractionProMP.load(tmp_path / "m.pt").n_factors_ == model.n_factors_


def test_low_rank_with_coupling_shrinkage_recovers_the_prior():
    """Independent agents: the auto selection may shrink the low-rank coupling away."""
    train = tp.sim.weak_coupling(seed=0, split="train", coupling=0.0)
    model = tp.InteractionProMP(1, n_basis=8, covariance_type="ppca", n_factors=2).fit(train)
    assert (1e-3, 1.0, 1.0, 2, 1.0) in model.selection_.scores  # fully decoupled was a candidate
    assert model.coupling_shrinkage_ == 1.0                  # and it is chosen here
    test = tp.sim.weak_coupling(seed=0, split="test", coupling=0.0)[0]
    z = test.phases()[0]
    half = z <= 0.5
    post = model.condition(z[half], test.trajectories[0][half][:, :2])
    prior = model.trajectory(z, dofs=model.inferred).mean[0]
    cond = post.trajectory(z, dofs=model.inferred).mean
    assert float((cond - prior).abs().max()) < 1e-9          # decoupled: prior returned
