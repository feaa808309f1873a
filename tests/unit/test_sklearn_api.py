"""scikit-learn-style conveniences of InteractionProMP against GaussianMixture itself."""

import numpy as np
import pytest
import torch
from sklearn.mixture import GaussianMixture

import torchpromp as tp


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 3, 50)
    demos = [np.stack([np.sin(t + a), np.cos(t) * a], 1) + 0.01 * rng.standard_normal((50, 2))
             for a in rng.uniform(0.5, 2, 20)]
    model = tp.InteractionProMP(2, n_basis=5, reg_covar=1e-6, scaling="none",
                                obs_noise=1e-4).fit(demos, observed=[0])
    return model, demos


def _sklearn_twin(model):
    g = GaussianMixture(model.n_components, covariance_type="full")
    g.weights_ = model.weights_.numpy()
    g.means_ = model.means_.numpy()
    g.covariances_ = model.covariances_.numpy()
    # scikit-learn's "full" precision factor: inv(cholesky(cov)).T
    g.precisions_cholesky_ = np.stack([np.linalg.inv(np.linalg.cholesky(c)).T
                                       for c in g.covariances_])
    return g


def test_scores_equal_sklearn(fitted):
    model, demos = fitted
    g, W = _sklearn_twin(model), model.project(demos).numpy()
    np.testing.assert_allclose(model.score_samples(demos).numpy(), g.score_samples(W),
                               rtol=1e-10, atol=1e-9)
    assert model.score(demos) == pytest.approx(g.score(W), rel=1e-10)
    assert model.bic(demos) == pytest.approx(g.bic(W), rel=1e-10)
    assert model.aic(demos) == pytest.approx(g.aic(W), rel=1e-10)


def test_predict_proba_is_recognize(fitted):
    model, _ = fitted
    z, y = torch.linspace(0, 0.5, 5), torch.zeros(5, 1, dtype=torch.float64)
    p = model.predict_proba(z, y)
    assert torch.equal(p, model.recognize(z, y))
    assert p.shape == (2,) and torch.isclose(p.sum(), torch.tensor(1.0, dtype=p.dtype))


def test_diag_has_fewer_parameters(fitted):
    model, demos = fitted
    diag = tp.InteractionProMP(2, n_basis=5, covariance_type="diag", reg_covar=1e-3,
                               obs_noise=1e-4).fit(demos, observed=[0])
    assert diag.n_parameters() == 2 * (10 + 2 * 15) + 1
    assert model.n_parameters() == 2 * (10 + 55) + 1


def test_repr_shows_fit_status(fitted):
    model, _ = fitted
    r = repr(model)
    assert "observed ['dof0']" in r and "inferred ['dof1']" in r and "converged" in r
    assert f"variance_scale_={model.variance_scale_:.3g}" in r
    assert f"obs_noise={model.obs_noise!r}" in r               # a numeric noise is shown as given
    auto = tp.InteractionProMP(n_components=2, n_basis=5).fit(fitted[1], observed=[0])
    assert f"noise {auto.noise_scale_:.3g}x the residual variance" in repr(auto)
    assert "not fitted" in repr(tp.InteractionProMP(3))
    with pytest.raises(RuntimeError, match="not fitted"):
        tp.InteractionProMP(3).score_samples([np.zeros((5, 2))])


def test_help_starts_with_our_docstring():
    assert tp.InteractionProMP.__doc__.startswith("Mixture of Interaction ProMPs")
