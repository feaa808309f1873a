"""tp.select_n_components: LOOCV and BIC curves over K, the rule, and bad input."""

import math

import numpy as np
import pytest

import torchpromp as tp
from torchpromp.pipeline.model_selection import smallest_within_tolerance

pytestmark = pytest.mark.usefixtures("one_thread")

KW = {"n_basis": 6, "n_init": 2, "max_iter": 50, "reg_covar": 1e-2, "obs_noise": 1e-3}


@pytest.fixture(scope="module")
def demos(one_thread):
    from tests.conftest import three_task_demos

    return three_task_demos(seed=1, n_per_task=6)


def test_loocv_finds_the_three_tasks(demos):
    sel = tp.select_n_components(demos, [1, 2, 3, 4], model_kwargs=KW, progress=False)
    assert sel.method == "loocv" and sel.candidates == [1, 2, 3, 4]
    assert len(sel.scores) == 4 and all(math.isfinite(s) for s in sel.scores)
    assert sel.n_components == 3
    # one task model predicts clearly worse than the three-task one
    assert sel.scores[0] > 1.5 * sel.scores[2]
    assert "<- chosen" in sel.table().splitlines()[3]
    par = tp.select_n_components(demos, [1, 2, 3, 4], model_kwargs=KW, progress=False,
                                 n_jobs=2)
    assert par.n_components == 3 and par.scores == sel.scores


def test_loocv_score_of_a_model_is_the_selection_score(demos):
    """loocv_score (what train.py records as loocv_rms) refits the model's own
    configuration: the score select_n_components gives that K, with the same fraction."""
    from torchpromp.pipeline.model_selection import loocv_score

    model = tp.InteractionProMP(3, **KW, random_state=4).fit(demos)
    got = loocv_score(model, demos, fraction=0.5, progress=False)
    sel = tp.select_n_components(demos, [3], model_kwargs={**KW, "random_state": 4},
                                 fraction=0.5, progress=False)
    assert got == {"rms": sel.scores[0], "rms_std": sel.scores_std[0]}
    other = loocv_score(tp.InteractionProMP(1, **KW).fit(demos), demos, 0.5, False)
    assert other["rms"] > 1.5 * got["rms"]            # K=1 predicts three tasks worse
    with pytest.raises(ValueError, match="at least 2 demos"):
        loocv_score(model, demos[:1], progress=False)


def test_bic_matches_the_model_bic(demos):
    sel = tp.select_n_components(demos, [1, 3], method="bic", model_kwargs=KW)
    m3 = tp.InteractionProMP(3, **KW).fit(demos)
    assert sel.scores[1] == pytest.approx(m3.bic(demos), rel=1e-9)
    assert sel.n_components == [1, 3][int(np.nanargmin(sel.scores))]
    assert sel.scores_std is None


def test_default_candidates_fit_the_number_of_demos(demos):
    from torchpromp.pipeline.model_selection import default_candidates

    # two demos per component on average in each fitted subset, at most 8, at least 1
    assert default_candidates(7) == [1, 2, 3]           # LOOCV folds of 6 demos
    assert default_candidates(7, "bic") == [1, 2, 3]
    assert default_candidates(48) == list(range(1, 9))
    assert default_candidates(2) == [1] and default_candidates(1, "bic") == [1]
    # without candidates, 6 demos (5 per fold) try K = 1, 2 instead of failing on K = 8
    few = demos[[0, 1, 6, 7, 12, 13]]
    sel = tp.select_n_components(few, model_kwargs=KW, progress=False)
    assert sel.candidates == [1, 2]


def test_only_one_default_candidate_is_said(demos, caplog):
    """Four demos (three per LOOCV fold) leave only K=1 to try: said at INFO, not chosen
    silently."""
    import logging

    with caplog.at_level(logging.INFO, logger="torchpromp.pipeline.model_selection"):
        sel = tp.select_n_components(demos[[0, 1, 6, 7]], model_kwargs=KW, progress=False)
    assert sel.candidates == [1] and sel.n_components == 1
    assert "with 4 demos only K=1 was tried" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="torchpromp.pipeline.model_selection"):
        tp.select_n_components(demos[[0, 1, 6, 7]], candidates=[1], model_kwargs=KW,
                               progress=False)
    assert "only K=1 was tried" not in caplog.text               # asked for: nothing to say


def test_rule_prefers_fewer_components():
    assert smallest_within_tolerance([1, 2, 3], [1.0, 0.52, 0.5]) == 2
    assert smallest_within_tolerance([1, 2, 3], [1.0, 0.52, 0.5], tolerance=0.0) == 3
    with pytest.raises(ValueError, match="every candidate failed"):
        smallest_within_tolerance([1, 2], [math.nan, math.nan])


@pytest.mark.parametrize("kwargs, match", [
    ({"method": "aic"}, "method must be"),
    ({"candidates": []}, "empty"),
    ({"candidates": [2.5]}, "integer"),
    ({"candidates": [40]}, "too large"),
])
def test_bad_input(demos, kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        tp.select_n_components(demos, **{"candidates": [1, 2], **kwargs})


def test_nothing_to_infer(demos):
    all_observed = tp.Demonstrations(demos.trajectories, demos.times, demos.dof_names,
                                     observed=list(range(demos.n_dofs)))
    with pytest.raises(ValueError, match="every DoF is observed"):
        tp.select_n_components(all_observed, [1, 2])


def test_thin_candidates_are_logged_not_warned(demos, caplog):
    """A candidate K with components of too few demos is logged and counted in the table
    (``thin``); only the chosen K's are a DegenerateComponentWarning (a user probe saw a
    warning about a K = 8 the selection did not choose)."""
    import logging
    import warnings

    kw = {"n_basis": 6, "n_init": 2, "max_iter": 50}          # "auto": a full-data fit
    for method, jobs in (("loocv", 1), ("loocv", 2), ("bic", 1)):
        caplog.clear()
        with warnings.catch_warnings(record=True) as caught, \
                caplog.at_level(logging.INFO, "torchpromp"):
            warnings.simplefilter("always")
            sel = tp.select_n_components(demos, [3, 12], method=method, model_kwargs=kw,
                                         progress=False, n_jobs=jobs)
            warnings.warn("still shown", UserWarning)      # nothing left collecting
        assert [str(w.message) for w in caught][-1:] == ["still shown"]
        assert sel.n_components == 3, method
        thin = sel.details["degenerate"]
        assert thin[0] == [] and len(thin[1]) >= 1, (method, thin)
        assert not [w for w in caught if issubclass(w.category,
                                                    tp.DegenerateComponentWarning)]
        assert "K=12: mixture component" in caplog.text
        rows = sel.table().splitlines()
        assert rows[0].endswith("thin") and rows[2].split()[-1] == str(len(thin[1]))
    with pytest.warns(tp.DegenerateComponentWarning, match=r"^select_n_components chose "
                                                            r"K=12: mixture component"):
        tp.select_n_components(demos, [12], method="bic", model_kwargs=kw, progress=False)


def test_thin_components_of_the_chosen_k_with_numeric_regularization(demos):
    """With numeric regularization no fold fit on all the demos runs: the table shows
    ``-`` for the candidates, and the chosen K is fitted once to count (and warn about)
    its thin components."""
    kw = {**KW, "coupling_shrinkage": 0.0}
    with pytest.warns(tp.DegenerateComponentWarning, match="chose K=12"):
        sel = tp.select_n_components(demos, [12], model_kwargs=kw, progress=False)
    assert len(sel.details["degenerate"][0]) >= 1
    sel = tp.select_n_components(demos, [1, 3], model_kwargs=kw, progress=False)
    assert sel.n_components == 3 and sel.details["degenerate"] == [None, []]
    assert sel.table().splitlines()[1].split()[-1] == "-"
