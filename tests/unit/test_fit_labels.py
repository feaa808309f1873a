"""fit(demos, labels=...): EM starts from the given task partition instead of k-means."""

import numpy as np
import pytest
import torch

import torchpromp as tp


def _swaying(seed=0):
    """3 tasks told apart by one hand DoF; 12 other DoFs only sway (random phase)."""
    rng = np.random.default_rng(seed)
    goals = {0: 0.9, 1: 1.35, 2: 1.15}
    trajs, labels = [], []
    for task in (0, 1, 2):
        for _ in range(6):
            n = int(rng.integers(60, 90))
            t = np.linspace(0, 1, n)
            s = np.clip((t - 0.05) / 0.5, 0, 1)
            reach = 10 * s**3 - 15 * s**4 + 6 * s**5
            hand = 0.95 + reach * (goals[task] + rng.normal(0, 0.03) - 0.95)
            sway = 0.01 * np.sin(2 * np.pi * (1.5 * t + rng.uniform()))
            others = [sway * (1 + 0.1 * j) + rng.normal(0, 2e-3, n) for j in range(12)]
            robot = 0.5 * reach * (1 + task) + rng.normal(0, 5e-3, n)
            trajs.append(np.stack([hand, *others, robot], -1))
            labels.append(task)
    return tp.Demonstrations(trajs, observed=list(range(13)), labels=labels)


def _components(model, demos):
    return [int(model.condition(z, y[:, demos.observed]).component)
            for z, y in zip(demos.phases(), demos.trajectories)]


def test_labels_start_keeps_the_tasks_and_their_numbers():
    demos = _swaying()
    model = tp.InteractionProMP(n_components=3, n_basis=10).fit(demos, labels=True)
    assert _components(model, demos) == demos.labels.tolist()
    again = tp.InteractionProMP(n_components=3, n_basis=10).fit(demos,
                                                               labels=demos.labels.tolist())
    assert torch.equal(model.means_, again.means_)


def test_labels_on_well_separated_data_match_the_unlabeled_fit():
    demos = tp.sim.toolbox(seed=0)
    free = tp.InteractionProMP(n_components=3).fit(demos)
    given = tp.InteractionProMP(n_components=3).fit(demos, labels=True)
    assert _components(given, demos) == demos.labels.tolist()
    # the same mixture, numbered by the labels
    order = [int(np.argmin([float((free.means_[j] - given.means_[k]).abs().max())
                            for j in range(3)])) for k in range(3)]
    assert sorted(order) == [0, 1, 2]
    torch.testing.assert_close(free.means_[order], given.means_, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("labels, error, match", [
    ([0, 1], ValueError, "2 labels for"),
    ("three", TypeError, None),
    (np.full(48, 3), ValueError, "one of 0 .. 2"),
    (np.r_[np.zeros(47), 1].astype(int), ValueError, "every component present"),
    (np.linspace(0, 2, 48), TypeError, "integers"),
    (np.ones(48, dtype=bool), TypeError, "integers"),
    (["a"] * 48, ValueError, r"the demos hold 1 tasks \['a'\], n_components=3"),
    ([b"a"] * 48, TypeError, "integers"),
    (np.full(48, np.inf), TypeError, "integers"),
])
def test_bad_labels_are_refused_and_the_model_is_unchanged(labels, error, match):
    demos = tp.sim.toolbox(seed=0)
    model = tp.InteractionProMP(n_components=3).fit(demos)
    before = model.means_.clone()
    with pytest.raises(error, match=match):
        model.fit(demos, labels=labels)
    assert torch.equal(model.means_, before)


def test_labels_true_needs_labels_and_dof_names_need_a_list():
    demos = tp.sim.toolbox(seed=0)
    bare = tp.Demonstrations(demos.trajectories, demos.times, demos.dof_names,
                             observed=demos.observed)
    with pytest.raises(ValueError, match="have no labels"):
        tp.InteractionProMP(n_components=3).fit(bare, labels=True)
    model = tp.InteractionProMP(n_components=3).fit(demos)
    init = tp.InteractionProMP(n_components=3, weights_init=model.weights_.numpy(),
                               means_init=model.means_.numpy(),
                               covariances_init=model.covariances_.numpy())
    with pytest.raises(ValueError, match="two starts of EM"):
        init.fit(demos, labels=True)
    with pytest.raises(TypeError, match="Demonstrations carry their own"):
        tp.InteractionProMP(n_components=3).fit(demos, dof_names=demos.dof_names)


def test_train_py_fit_uses_the_labels_like_the_model():
    from torchpromp.pipeline.config_schema import TrainConfig
    from torchpromp.pipeline.training import fit

    demos = _swaying(1)
    ref = tp.InteractionProMP(n_components=3, n_basis=10).fit(demos, labels=True)
    got = fit(tp.InteractionProMP(n_components=3, n_basis=10), demos, progress=False,
              labels=True)
    assert _components(got, demos) == demos.labels.tolist()
    torch.testing.assert_close(got.means_, ref.means_, rtol=1e-9, atol=1e-12)
    assert TrainConfig().use_labels is False                 # the default: unlabeled


def test_train_py_use_labels_skips_the_unlabeled_loocv_and_names_the_split(caplog):
    import logging

    from torchpromp.pipeline.model_selection import training_loocv
    from torchpromp.pipeline.training import fit

    demos = _swaying(2)
    model = tp.InteractionProMP(n_components=3, n_basis=10).fit(demos, labels=True)
    with caplog.at_level(logging.INFO, logger="torchpromp.pipeline.model_selection"):
        assert training_loocv(model, demos, 1.0, True, 200, True, False) is None
    assert "use_labels=true" in caplog.text
    with pytest.raises(ValueError, match="use_labels: .*validation split"):
        fit(tp.InteractionProMP(n_components=3, n_basis=10), demos[list(range(12))],
            progress=False, labels=True)                  # task 2 not among these demos


def test_adjusted_rand_index_equals_scikit_learn():
    from sklearn.metrics import adjusted_rand_score

    from torchpromp.model.fit_warnings import adjusted_rand_index

    rng = np.random.default_rng(0)
    for M, ka, kb in [(30, 4, 3), (12, 2, 2), (50, 5, 5), (7, 1, 3)]:
        a, b = rng.integers(0, ka, M), rng.integers(0, kb, M)
        assert adjusted_rand_index(torch.tensor(a), torch.tensor(b)) == \
            pytest.approx(adjusted_rand_score(a, b), abs=1e-12)
    same = torch.tensor([0, 0, 1, 1, 2])
    assert adjusted_rand_index(same, torch.tensor([2, 2, 0, 0, 1])) == 1.0


def test_fit_warns_when_its_components_disagree_with_the_demos_labels():
    import warnings

    demos = _swaying()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = tp.InteractionProMP(n_components=3, n_basis=10).fit(demos)
    mixed = [w for w in caught if "unlike their labels" in str(w.message)]
    agree = _components(model, demos)
    from torchpromp.model.fit_warnings import adjusted_rand_index
    ari = adjusted_rand_index(torch.tensor(agree), demos.labels)
    assert bool(mixed) == (ari < 0.8)                  # warned exactly when they disagree
    assert not mixed or mixed[0].filename == __file__  # pointing at the user's call
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tp.InteractionProMP(n_components=3, n_basis=10).fit(demos, labels=True)
        tp.InteractionProMP(n_components=3).fit(tp.sim.toolbox(seed=0))
    assert not [w for w in caught if "unlike their labels" in str(w.message)]


def test_one_component_for_several_labelled_tasks_is_said():
    import warnings

    demos = tp.sim.toolbox(seed=0)                                   # 3 labelled tasks
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tp.InteractionProMP(n_basis=10).fit(demos)                 # n_components left at 1
        tp.InteractionProMP(n_basis=10).fit(demos[demos.labels == 0])  # one task: fine
    said = [w for w in caught if issubclass(w.category, tp.LabelDisagreementWarning)]
    assert len(said) == 1 and "3 labelled tasks" in str(said[0].message)
    assert "n_components=3" in str(said[0].message) and said[0].filename == __file__


def test_a_selection_says_only_the_chosen_candidates_label_disagreement(caplog):
    import logging
    import warnings

    demos = tp.sim.toolbox(seed=0)
    with warnings.catch_warnings(record=True) as caught, \
            caplog.at_level(logging.INFO, logger="torchpromp"):
        warnings.simplefilter("always")
        sel = tp.select_n_components(demos, [1, 3], method="bic",
                                     model_kwargs={"n_basis": 10}, progress=False)
    said = [str(w.message) for w in caught
            if issubclass(w.category, tp.LabelDisagreementWarning)]
    if sel.n_components == 1:
        assert len(said) == 1 and "chose K=1 for demos of 3 labelled tasks" in said[0]
    else:                                     # the K=1 candidate's message is a log record
        assert not said
        assert any("candidate K=1" in r.getMessage() for r in caplog.records)


def test_a_labelled_task_that_owns_no_component_is_said():
    import warnings

    from torchpromp.model.fit_warnings import adjusted_rand_index, warn_label_disagreement

    rng = np.random.default_rng(0)
    names = ["plate"] * 20 + ["screw"] * 20 + ["tool"] * 2
    demos = tp.Demonstrations([rng.normal(size=(12, 2)) for _ in names], observed=[0],
                              labels=names)
    # "tool" went into the plate component; a component of its own holds one odd screw
    owner = torch.tensor([0] * 20 + [1] * 19 + [2] + [0, 0])
    assert adjusted_rand_index(owner, demos.labels) >= 0.8        # the index does not see it
    with pytest.warns(tp.LabelDisagreementWarning, match=r"'tool' \(2 demos\)"):
        warn_label_disagreement(owner, demos, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_label_disagreement(torch.tensor([0] * 20 + [1] * 20 + [2, 2]), demos, 3)
    # a mixed partition (index below 0.8) in which "screw" owns no component: both said
    names = ["plate"] * 10 + ["screw"] * 10 + ["tool"] * 10
    demos = tp.Demonstrations([rng.normal(size=(12, 2)) for _ in names], observed=[0],
                              labels=names)
    mixed = torch.tensor([0] * 6 + [2] * 4 + [0] * 5 + [1] * 5 + [1] * 6 + [2] * 4)
    assert adjusted_rand_index(mixed, demos.labels) < 0.8
    with pytest.warns(tp.LabelDisagreementWarning) as said:
        warn_label_disagreement(mixed, demos, 3)
    (text,) = [str(w.message) for w in said]
    assert "adjusted Rand index" in text and "'screw' (10 demos) are the majority of none" in text


def test_a_demo_in_another_tasks_component_is_named():
    """A recording labelled wrongly: the partition follows the labels but for it."""
    import warnings

    from torchpromp.model.fit_warnings import warn_label_disagreement

    rng = np.random.default_rng(0)
    names = ["plate"] * 10 + ["screw"] * 10 + ["tool"] * 10
    demos = tp.Demonstrations([rng.normal(size=(12, 2)) for _ in names], observed=[0],
                              labels=names)
    owner = torch.tensor([0] * 10 + [1] * 9 + [2] + [2] * 10)     # demo 19 with the tools
    with pytest.warns(tp.LabelDisagreementWarning,
                      match=r"1 demo\(s\) lie in the fitted component of another labelled "
                            r"task.*demo 19 \(labelled 'screw', with the demos of 'tool'\)"):
        warn_label_disagreement(owner, demos, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_label_disagreement(torch.tensor([1] * 10 + [2] * 10 + [0] * 10), demos, 3)
    # on a fit: one demo of two_agent given another task's label
    train = tp.sim.two_agent(seed=0, split="train")
    labels = train.labels.clone()
    labels[0] = 1 - labels[0] if int(labels[0]) in (0, 1) else 0
    wrong = tp.Demonstrations(train.trajectories, train.times, dof_names=train.dof_names,
                              observed=train.observed, labels=labels)
    with pytest.warns(tp.LabelDisagreementWarning, match=r"demo 0 \(labelled"):
        tp.InteractionProMP(n_components=4, n_basis=10, n_init=1).fit(wrong)
