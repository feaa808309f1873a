"""Task names on demonstrations and each fitted component's task (``component_labels_``).

A user who recorded "plate", "screw" and "tool" hand-overs must be able to say so, and to
read which component is which task after fitting, after saving and loading, and on every
fit route (``fit``, the sharded ``training.fit``, the subset fits of the evaluations).
"""

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.model.partition import component_labels, label_map

pytestmark = pytest.mark.usefixtures("one_thread")

KW = {"n_basis": 6, "n_init": 2, "max_iter": 50, "random_state": 3, "reg_covar": 1e-2,
      "obs_noise": 1e-3}
NAMES = ["screw", "plate"]          # not sorted: the stored order is the sorted one


@pytest.fixture(scope="module")
def named(make_two_task_demos):
    d = make_two_task_demos(seed=2)
    return tp.Demonstrations(d.trajectories, d.times, dof_names=d.dof_names,
                             observed=d.observed,
                             labels=[NAMES[k] for k in d.labels.tolist()])


@pytest.fixture(scope="module")
def fitted(named):
    return tp.InteractionProMP(n_components=2, **KW).fit(named)


def test_string_labels_are_indices_into_the_sorted_names(named, make_two_task_demos):
    ints = make_two_task_demos(seed=2).labels
    assert named.label_names == ["plate", "screw"]
    assert named.labels.dtype == torch.long
    assert [named.label_names[k] for k in named.labels.tolist()] == \
        [NAMES[k] for k in ints.tolist()]
    # a subset keeps every name, so its indices mean what the whole set's mean
    sub = named[[0, 1]]
    assert sub.label_names == ["plate", "screw"] and sub.labels.tolist() == \
        named.labels[:2].tolist()


def test_given_names_fix_the_order_and_index_integer_labels(make_two_task_demos):
    d = make_two_task_demos(seed=2)
    a = tp.Demonstrations(d.trajectories, d.times, labels=[NAMES[k] for k in d.labels.tolist()],
                          label_names=NAMES)
    assert a.label_names == NAMES and a.labels.tolist() == d.labels.tolist()
    b = tp.Demonstrations(d.trajectories, d.times, labels=d.labels, label_names=NAMES)
    assert b.labels.tolist() == d.labels.tolist() and b.label_names == NAMES
    assert tp.Demonstrations(d.trajectories, d.times, labels=d.labels).label_names is None


@pytest.mark.parametrize(("labels", "names", "error", "match"), [
    (["plate", 1], None, TypeError, "mixed.*position 1"),
    ([0, "plate"], None, TypeError, "mixed.*position 1"),
    ([0, 1, "plate"], None, TypeError, "mixed.*position 2"),
    (["plate", "cup"], ["plate", "screw"], ValueError, "'cup' is not among"),
    ([0, 2], ["plate", "screw"], ValueError, "label 2 has no name"),
    ([0, 1], ["plate", "plate"], ValueError, "duplicated"),
    ([0, 1], "plate", TypeError, "label_names"),
    ("plate", None, TypeError, "the string 'plate'"),
])
def test_bad_labels_and_names_are_named(labels, names, error, match):
    trajs = [np.zeros((5, 2)), np.ones((6, 2))]
    with pytest.raises(error, match=match):
        tp.Demonstrations(trajs, labels=labels, label_names=names)


def test_names_survive_the_npz_file(named, tmp_path):
    named.save(tmp_path / "d.npz")
    back = tp.Demonstrations.load(tmp_path / "d.npz")
    assert back.label_names == named.label_names
    assert torch.equal(back.labels, named.labels)


def test_names_from_a_csv_mapping(named, tmp_path):
    tp.data.save_csv_dir(named, tmp_path)
    files = sorted(p.name for p in tmp_path.glob("*.csv"))
    mapping = {f: named.label_names[k] for f, k in zip(files, named.labels.tolist())}
    back = tp.Demonstrations.from_csv_dir(tmp_path, observed=["h"], labels=mapping)
    assert back.label_names == named.label_names
    assert torch.equal(back.labels, named.labels)


def test_each_component_gets_the_majority_task_of_its_demos(fitted, named):
    assert sorted(fitted.component_labels_) == ["plate", "screw"]
    # the same map, counted independently: the tasks of the demos each component owns
    comp = torch.stack([fitted.recognize(z, y[:, named.observed]).argmax()
                        for z, y in zip(named.phases(), named.trajectories)])
    for k, name in enumerate(fitted.component_labels_):
        tasks = [named.label_names[t] for t in named.labels[comp == k].tolist()]
        assert max(set(tasks), key=tasks.count) == name


def test_without_labels_there_is_no_map(make_two_task_demos):
    d = make_two_task_demos(seed=2)
    bare = tp.Demonstrations(d.trajectories, d.times, dof_names=d.dof_names,
                             observed=d.observed)
    assert tp.InteractionProMP(n_components=2, **KW).fit(bare).component_labels_ is None
    ints = tp.InteractionProMP(n_components=2, **KW).fit(d).component_labels_
    assert sorted(ints) == [0, 1] and all(type(k) is int for k in ints)


def test_the_map_survives_save_load_and_state_dict(fitted, tmp_path):
    fitted.save(tmp_path / "m.pt")
    assert tp.InteractionProMP.load(tmp_path / "m.pt").component_labels_ == \
        fitted.component_labels_
    other = tp.InteractionProMP(n_components=2, **KW)
    other.load_state_dict(fitted.state_dict())
    assert other.component_labels_ == fitted.component_labels_


def test_a_damaged_map_is_never_saved(fitted, tmp_path):
    fitted.component_labels_, good = ["plate"], fitted.component_labels_
    try:
        with pytest.raises(ValueError, match="component_labels_ must be None or a list of 2"):
            fitted.save(tmp_path / "m.pt")
        assert not (tmp_path / "m.pt").exists()
    finally:
        fitted.component_labels_ = good


def test_a_component_with_no_demos_has_no_label():
    resp = torch.tensor([[1.0, 0.0, 0.0], [0.9, 0.1, 0.0], [0.0, 1.0, 0.0]])
    assert label_map(resp, torch.tensor([1, 1, 0]), ["plate", "screw"]) == \
        ["screw", "plate", None]
    assert label_map(resp, torch.tensor([1, 1, 0])) == [1, 0, None]
    assert label_map(resp, None) is None


def test_subset_fits_carry_the_evaluations_map(named):
    from torchpromp.pipeline.crossval import fit_subsets

    masks = torch.ones(2, len(named), dtype=torch.bool)
    masks[1, :3] = False
    fits = fit_subsets(named, masks, 2, KW)
    want = component_labels(fits.log_resp, fits.masks, named.labels)
    for b, mdl in enumerate(fits.models):
        assert mdl.component_labels_ == [named.label_names[k] for k in want[b].tolist()]


def test_quality_compares_named_tasks_by_name(named):
    """A test set without the first task has other sorted names (indices) than its
    training set; recognition is scored by name, as with integer labels."""
    from torchpromp.pipeline.quality import evaluate_quality

    test_idx = [i for i in range(len(named)) if i % 3 == 0]
    train = named[[i for i in range(len(named)) if i % 3]]
    test = named[test_idx]
    only_screw = [i for i, k in enumerate(test.labels.tolist()) if named.label_names[k] ==
                  "screw"]
    alone = tp.Demonstrations([test.trajectories[i] for i in only_screw],
                              [test.times[i] for i in only_screw], dof_names=test.dof_names,
                              observed=test.observed, labels=["screw"] * len(only_screw))
    assert alone.labels.tolist() == [0] * len(only_screw)      # "screw" is 0 here, 1 there
    ints = tp.Demonstrations(alone.trajectories, alone.times, dof_names=alone.dof_names,
                             observed=alone.observed, labels=[1] * len(only_screw))
    train_ints = tp.Demonstrations(train.trajectories, train.times, dof_names=train.dof_names,
                                   observed=train.observed, labels=train.labels)
    make = lambda: tp.InteractionProMP(n_components=2, **KW)
    by_name = evaluate_quality(train, alone, make)["recognition_accuracy"]
    by_int = evaluate_quality(train_ints, ints, make)["recognition_accuracy"]
    assert by_name == by_int == 1.0
    # named against numbered tasks cannot be compared: refused before any fit
    for a, b, named_set in ((train, ints, "training"), (train_ints, alone, "test")):
        with pytest.raises(ValueError, match=f"the {named_set} demos name their tasks"):
            evaluate_quality(a, b, make)


def test_a_subset_without_a_task_fits_the_tasks_it_has(named):
    """A subset keeps every name; ``labels=True`` or names number the tasks present, and
    the fit's map names them (it once asked for labels 0 .. K-1 and got [1, 2])."""
    three = tp.Demonstrations(named.trajectories, named.times, dof_names=named.dof_names,
                              observed=named.observed, label_names=["cup", *named.label_names],
                              labels=[named.label_names[k] for k in named.labels.tolist()])
    assert three.label_names == ["cup", "plate", "screw"] and 0 not in three.labels.tolist()
    for labels in (True, [three.label_names[k] for k in three.labels.tolist()]):
        model = tp.InteractionProMP(n_components=2, **KW).fit(three, labels=labels)
        assert model.component_labels_ == ["plate", "screw"]
    with pytest.raises(ValueError, match=r"the demos hold 2 tasks \['plate', 'screw'\], "
                                         r"n_components=3"):
        tp.InteractionProMP(n_components=3, **KW).fit(three, labels=True)
    # integer labels keep their strict meaning: components 0 .. K-1, every one present
    with pytest.raises(ValueError, match=r"one of 0 \.\. 1 per demo"):
        tp.InteractionProMP(n_components=2, **KW).fit(three, labels=(three.labels + 1).tolist())


def test_names_given_to_fit_name_the_components(named):
    """On unlabeled demos (or a list of arrays), ``fit(labels=[names])`` starts EM from
    the names and its map names the components from them."""
    bare = tp.Demonstrations(named.trajectories, named.times, dof_names=named.dof_names,
                             observed=named.observed)
    names = [named.label_names[k] for k in named.labels.tolist()]
    model = tp.InteractionProMP(n_components=2, **KW).fit(bare, labels=names)
    assert model.component_labels_ == ["plate", "screw"]
    arrays = tp.InteractionProMP(n_components=2, **KW).fit(
        [y.numpy() for y in named.trajectories], observed=named.observed, labels=names,
        times=[t.numpy() for t in named.times])
    assert arrays.component_labels_ == ["plate", "screw"]
    assert tp.InteractionProMP(n_components=2, **KW).fit(bare).component_labels_ is None


def test_label_names_alone_a_generator_of_names_and_a_file_without_labels(named, tmp_path):
    trajs = [np.zeros((5, 2)), np.ones((6, 2))]
    with pytest.raises(ValueError, match="label_names .* given without labels"):
        tp.Demonstrations(trajs, label_names=["a", "b"])
    d = tp.Demonstrations(trajs, labels=[1, 0], label_names=(s for s in "ab"))
    assert d.label_names == ["a", "b"]
    with pytest.raises(TypeError, match=r"mixed \(position 0: 0\)"):
        tp.Demonstrations(trajs + [np.ones((4, 2))], labels=[0, "a", "a"])
    import json
    named.save(tmp_path / "n.npz")
    with np.load(tmp_path / "n.npz") as z:
        entries = {k: z[k] for k in z.files if k != "labels"}
    meta = json.loads(bytes(entries["meta"]).decode())
    assert meta["label_names"] == named.label_names
    np.savez(tmp_path / "bad.npz", **entries)
    with pytest.raises(ValueError, match="'label_names' is .* but the file holds no 'labels'"):
        tp.Demonstrations.load(tmp_path / "bad.npz")


def test_look_alike_task_names_are_warned_of():
    trajs = [np.zeros((5, 2)), np.ones((6, 2)), np.ones((4, 2))]
    with pytest.warns(UserWarning, match="'Plate ' and 'plate' differ only in case"):
        d = tp.Demonstrations(trajs, labels=["plate", "Plate ", "screw"])
    assert d.label_names == ["Plate ", "plate", "screw"]          # still two tasks
    with pytest.warns(UserWarning, match="Unicode form"):
        tp.Demonstrations(trajs, labels=["caf\u00e9", "cafe\u0301", "x"])
