"""plot_prior / plot_posterior draw what the model computes (line data checked)."""

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.pipeline.plotting import plot_posterior, plot_prior, pyplot

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def fitted(one_thread):
    from tests.conftest import two_task_demos

    demos = two_task_demos(seed=3)
    return tp.InteractionProMP(2, n_basis=6, reg_covar=1e-2, obs_noise=1e-3).fit(demos), demos


def test_plot_prior_draws_the_component_means(fitted):
    model, demos = fitted
    fig = plot_prior(model, dofs=["r1", "r2"], demos=demos, n_points=50)
    axes = [ax for ax in fig.axes if ax.get_title()]
    assert [ax.get_title() for ax in axes] == ["r1", "r2"]
    mean = model.trajectory(torch.linspace(0, 1, 50, dtype=torch.float64),
                            dofs=["r1", "r2"]).mean
    lines = [ln for ln in axes[1].get_lines() if ln.get_label().startswith("component")]
    for k, ln in enumerate(lines):
        np.testing.assert_allclose(ln.get_ydata(), mean[k, :, 1].numpy(), rtol=1e-12)
    pyplot().close(fig)


def test_plot_posterior_draws_the_posterior_mean(fitted):
    model, demos = fitted
    d = demos[0]
    z, y = d.phases()[0], d.trajectories[0]
    post = model.condition(z[:8], y[:8, :1])
    fig = plot_posterior(model, post, dofs=["r1"], truth=(z, y[:, 1:2]), n_points=40)
    ax = next(ax for ax in fig.axes if ax.get_title() == "r1")
    line = next(ln for ln in ax.get_lines() if ln.get_label() == "posterior")
    want = post.trajectory(torch.linspace(0, 1, 40, dtype=torch.float64), dofs=["r1"]).mean
    np.testing.assert_allclose(line.get_ydata(), want[:, 0].numpy(), rtol=1e-12)
    assert f"component {int(post.component)}" in fig.get_suptitle()
    pyplot().close(fig)
    # the task of the recognized component and its probability, when the fit knew them
    k = int(post.component)
    assert model.component_labels_ is not None
    fig = plot_posterior(model, post, dofs=["r1"], n_points=10)
    assert f"({model.component_labels_[k]}, p = {float(post.probs[k]):.2f})" in \
        fig.get_suptitle()
    pyplot().close(fig)


def test_plot_posterior_observed_without_names_marks_the_models_observed_dofs(fitted):
    model, demos = fitted
    d = demos[0]
    z, y = d.phases()[0], d.trajectories[0]
    obs = y[:8][:, model.observed]
    post = model.condition(z[:8], obs)
    name = model.dof_names[model.observed[0]]
    fig = plot_posterior(model, post, observed=(z[:8], obs))
    ax = next(ax for ax in fig.axes if ax.get_title() == name)
    (dots,) = [ln for ln in ax.get_lines() if ln.get_label() == "observed"]
    np.testing.assert_allclose(dots.get_ydata(), obs[:, 0].numpy())
    pyplot().close(fig)
    with pytest.raises(ValueError, match="observed: give"):
        plot_posterior(model, post, observed=(z[:8],))


def test_plot_posterior_truth_of_all_dofs_is_read_by_name(fitted):
    model, demos = fitted
    d = demos[0]
    z, y = d.phases()[0], d.trajectories[0]
    post = model.condition(z[:8], y[:8, :1])
    name = model.dof_names[2]
    fig = plot_posterior(model, post, dofs=[name], truth=(z, y))      # all D columns
    ax = next(ax for ax in fig.axes if ax.get_title() == name)
    (line,) = [ln for ln in ax.get_lines() if ln.get_label() == "truth"]
    np.testing.assert_allclose(line.get_ydata(), y[:, 2].numpy())
    pyplot().close(fig)
    with pytest.raises(ValueError, match="truth: values with 2 columns"):
        plot_posterior(model, post, dofs=[name], truth=(z, y[:, :2]))
