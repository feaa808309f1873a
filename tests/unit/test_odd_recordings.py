"""fit leaves a recording in other units out (odd_demos="leave_out", the default) and names
it; odd_demos="keep" fits it as before."""

from __future__ import annotations

import math
import warnings

import pytest
import torch

import torchpromp as tp
from torchpromp.model.odd_recordings import leave_out_odd

pytestmark = pytest.mark.usefixtures("one_thread")


def _scaled(demos, i, factor=1000.0, sources=True):
    ys = list(demos.trajectories)
    ys[i] = factor * ys[i]
    return tp.Demonstrations(ys, demos.times, dof_names=demos.dof_names,
                             observed=demos.observed, labels=demos.labels,
                             sources=[f"rec_{j:03d}.csv" for j in range(len(ys))]
                             if sources else None)


def _fit(demos, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = tp.InteractionProMP(n_components=3, n_basis=8, random_state=0).fit(demos, **kw)
    return model, [str(w.message) for w in caught]


def test_a_file_in_millimetres_is_left_out_and_the_fit_equals_the_fit_without_it():
    demos = tp.sim.handover_realistic(seed=0)
    odd = _scaled(demos, 7)
    model, texts = _fit(odd, labels=True)
    named = [t for t in texts if t.startswith("demo 7 (rec_007.csv): its values are")]
    assert len(named) == 1 and "left out of this fit" in named[0]
    assert "odd_demos='keep'" in named[0] and "in other units" in named[0]
    keep = [i for i in range(len(demos)) if i != 7]
    clean, _ = _fit(_scaled(demos, 7, factor=1.0)[keep], labels=True)
    torch.testing.assert_close(model.means_, clean.means_, rtol=0, atol=0)
    torch.testing.assert_close(model.covariances_, clean.covariances_, rtol=0, atol=0)
    assert model.selected_values() == clean.selected_values()
    assert model.component_labels_ == clean.component_labels_


def test_keep_fits_it_and_it_distorts_the_model():
    demos = tp.sim.handover_realistic(seed=0)
    odd = _scaled(demos, 7)
    left, _ = _fit(odd, labels=True)
    kept, texts = _fit(odd, labels=True, odd_demos="keep")
    msg = [t for t in texts if t.startswith("demo 7 (rec_007.csv)")]
    assert msg and "left out" not in msg[0] and "component of its own" in msg[0]
    # the millimetre demo's values set the regularizer's scale of every DoF
    assert not torch.allclose(left.means_, kept.means_)
    assert float(kept.reg_.max()) > 100 * float(left.reg_.max())


def test_messages_after_leaving_out_keep_the_given_numbering():
    demos = tp.sim.handover_realistic(seed=0)
    odd = _scaled(demos, 2, sources=False)
    labels = odd.labels.clone()
    with pytest.warns(UserWarning, match=r"^demo 2: its values are"):
        sub, lab = leave_out_odd(odd, labels, None, "leave_out")
    assert len(sub) == len(odd) - 1 and lab.tolist() == labels.tolist()[:2] + labels.tolist()[3:]
    assert sub.describe(2) == "demo 2 (demo 3 of those given)"
    assert sub.describe(0) == "demo 0 (demo 0 of those given)"
    same, none = leave_out_odd(demos, None, None, "leave_out")       # nothing odd: as given
    assert same is demos and none is None
    assert leave_out_odd(odd, labels, None, "keep")[0] is odd


def test_a_task_whose_every_demo_is_odd_and_a_bad_option_are_refused():
    demos = tp.sim.handover_realistic(seed=0)
    ys = list(demos.trajectories)
    task = (demos.labels == int(demos.labels[0])).nonzero().flatten().tolist()[:1]
    lone = [i for i in range(len(ys)) if i not in task]
    sub = demos[lone + task]                             # one demo of its task ...
    labels = torch.arange(len(sub)) * 0
    labels[-1] = 1                                        # ... alone in task 1
    ys = list(sub.trajectories)
    ys[-1] = 1000 * ys[-1]
    odd = tp.Demonstrations(ys, sub.times, dof_names=sub.dof_names, observed=sub.observed)
    with pytest.raises(ValueError, match=r"every demo of task\(s\) \['tool'\]"):
        leave_out_odd(odd, labels, ["plate", "tool"], "leave_out")
    model = tp.InteractionProMP(n_components=2, n_basis=8)
    with pytest.raises(ValueError, match="odd_demos must be one of"):
        model.fit(demos, odd_demos="drop")
    assert "not fitted" in repr(model)


def test_some_dofs_in_other_units_are_named_and_kept_a_clock_in_ms_is_left_out():
    """A few columns 30x off can be an agent that moves in this demo only: named, kept. A
    duration 1000x the others' (a clock in milliseconds) is the whole recording: left out."""
    demos = tp.sim.handover_realistic(seed=0)
    ys = list(demos.trajectories)
    ys[4] = ys[4].clone()
    ys[4][:, demos.inferred] *= 1000.0
    ts = list(demos.times)
    ts[9] = 1000.0 * ts[9]
    odd = tp.Demonstrations(ys, ts, dof_names=demos.dof_names, observed=demos.observed)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sub, _ = leave_out_odd(odd, None, None, "leave_out")
    texts = [str(w.message) for w in caught]
    assert len(sub) == len(odd) - 1 and sub.describe(4) == "demo 4 (demo 4 of those given)"
    assert sub.describe(9) == "demo 9 (demo 10 of those given)"
    (clock,) = texts
    assert clock.startswith("demo 9 lasts") and "left out of this fit" in clock
    _, fit_texts = _fit(odd)
    kept = [t for t in fit_texts if t.startswith("demo 4 (demo 4 of those given): its values")]
    assert kept and "left out" not in kept[0]                  # named at fit, and fitted


def test_train_py_leaves_it_out_as_fit_does():
    from torchpromp.pipeline.training import fit as train_fit

    demos = tp.sim.handover_realistic(seed=0)
    odd = _scaled(demos, 7)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        trained = train_fit(tp.InteractionProMP(n_components=3, n_basis=8, random_state=0), odd,
                            progress=False, labels=True)
    assert any("left out of this fit" in str(w.message) for w in caught)
    direct, _ = _fit(odd, labels=True)
    torch.testing.assert_close(trained.means_, direct.means_)
    torch.testing.assert_close(trained.covariances_, direct.covariances_)


def test_select_n_components_leaves_it_out_of_every_fit():
    demos = tp.sim.handover_realistic(seed=0)
    odd = _scaled(demos, 7)
    keep = [i for i in range(len(demos)) if i != 7]
    kw = {"n_basis": 8, "reg_covar": 1e-2, "obs_noise": 1e-4}          # fast folds
    with pytest.warns(UserWarning, match="left out of this fit"):
        sel = tp.select_n_components(odd, [2, 3], model_kwargs=kw, progress=False)
    clean = tp.select_n_components(_scaled(demos, 7, factor=1.0)[keep], [2, 3],
                                   model_kwargs=kw, progress=False)
    assert sel.scores == clean.scores and sel.n_components == clean.n_components


def test_fit_subsets_and_loocv_leave_it_out_as_fit_does():
    """A batched subset fit trains on the others only (it equals fit, which leaves the file
    out); leave-one-out neither trains on it nor predicts it."""
    from torchpromp.pipeline.evaluation import fit_subsets, loocv

    demos = tp.sim.handover_realistic(seed=0)
    odd = _scaled(demos, 7)
    kw = {"n_basis": 8, "random_state": 0}
    with pytest.warns(UserWarning, match="demo 7 .rec_007.csv.*left out"):
        fits = fit_subsets(odd, torch.ones(1, len(odd)), 3, kw)
    assert fits.left_out == (7,) and float(fits.masks[0, 7]) == 0.0
    model, _ = _fit(odd)
    torch.testing.assert_close(fits.models[0].means_, model.means_, rtol=1e-9, atol=1e-9)
    # numeric regularization (no fit on all the demos): fit_subsets warns itself
    with pytest.warns(UserWarning, match="left out of every subset's fit"):
        fit_subsets(odd, torch.ones(1, len(odd)), 3, {**kw, "reg_covar": 1e-2,
                                                      "obs_noise": 1e-3})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = loocv(odd, [3], kw, fraction=0.5, progress=False, warm_start=True)
        keep = [i for i in range(len(demos)) if i != 7]
        clean = loocv(demos[keep], [3], kw, fraction=0.5, progress=False, warm_start=True)
    per = res["rms_per_fold"][0]
    assert res["n_failed"] == [1] and math.isnan(per[7])
    # the other folds trained on the same demos as the clean folds
    assert [per[i] for i in keep] == pytest.approx(clean["rms_per_fold"][0], rel=1e-6)
