"""The "auto" regularization (torchpromp.model.selection): known noise recovered, the prior
recovered without coupling, coupling used when it is there, deterministic and reported."""

import math

import pytest
import torch

import torchpromp as tp
from torchpromp.pipeline.quality import evaluate_quality

F64 = torch.float64


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    yield


def noisy_demos(sigma, M=12, T=200, seed=0):
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 1, T, dtype=F64)
    out = []
    for _ in range(M):
        a, b = torch.randn(2, generator=g, dtype=F64)
        clean = torch.stack([torch.sin(2 * math.pi * t) * (1 + 0.2 * a),
                             torch.cos(2 * math.pi * t) * (1 + 0.2 * b) + 0.5 * a], -1)
        out.append(clean + sigma * torch.randn(T, 2, generator=g, dtype=F64))
    return out


def test_residual_variance_recovers_known_noise():
    sigma = 0.01
    m = tp.InteractionProMP(n_components=1, n_basis=20, reg_covar=1e-2, obs_noise="auto")
    m.preset_selection((1e-2, 0.0, 1.0)).fit(noisy_demos(sigma), observed=[0])
    ratio = m.residual_var_ / sigma ** 2
    # ridge regression on N=20 bases from T=200 samples leaves (1 - N/T) of the noise
    assert torch.all((ratio > 0.75) & (ratio < 1.1)), ratio
    assert torch.allclose(m.obs_noise_, m.residual_var_)


def test_scaling_reads_each_given_number_on_its_own():
    """scaling="none" makes a numeric obs_noise absolute also when reg_covar is "auto"
    (whose grid is always relative); before, the "auto" reg_covar made it a fraction."""
    demos = noisy_demos(0.01, M=8)
    kw = {"n_components": 1, "n_basis": 10, "obs_noise": 1e-4}
    absolute = tp.InteractionProMP(**kw, scaling="none").fit(demos, observed=[0])
    relative = tp.InteractionProMP(**kw).fit(demos, observed=[0])
    assert torch.allclose(absolute.obs_noise_, torch.full((2,), 1e-4, dtype=F64))
    assert not torch.allclose(relative.obs_noise_, absolute.obs_noise_)
    assert absolute.reg_covar_ is not None              # the "auto" choice still ran
    both = tp.InteractionProMP(**kw, reg_covar=1e-3, scaling="none").fit(demos, observed=[0])
    assert torch.allclose(both.obs_noise_, absolute.obs_noise_)


def test_no_coupling_returns_the_prior():
    train = tp.sim.weak_coupling(seed=0, demos_per_task=(40, 40), coupling=0.0)
    test = tp.sim.weak_coupling(seed=0, split="test", demos_per_task=(40, 40), coupling=0.0)
    r = evaluate_quality(train, test, lambda: tp.InteractionProMP(n_components=1))
    assert abs(r["ratio_prior"] - 1.0) < 0.05, r["ratio_prior"]


def test_coupling_is_used_when_present():
    train = tp.sim.weak_coupling(seed=0, demos_per_task=(20, 20), coupling=1.0)
    test = tp.sim.weak_coupling(seed=0, split="test", demos_per_task=(20, 20), coupling=1.0)
    r = evaluate_quality(train, test, lambda: tp.InteractionProMP(n_components=1))
    assert r["ratio_prior"] < 0.85, r["ratio_prior"]     # 0.74 measured; 1.0 = prior
    assert 0.85 < r["coverage"][0.95] <= 1.0


def test_auto_is_deterministic_and_reported():
    demos = tp.sim.handover_realistic(seed=1)
    a = tp.InteractionProMP(n_components=3).fit(demos)
    b = tp.InteractionProMP(n_components=3).fit(demos)
    assert a.selected_values() == b.selected_values()
    assert torch.equal(a.covariances_, b.covariances_)
    assert a.reg_covar_ in (1e-3, 1e-2, 1e-1, 1.0)
    assert a.coupling_shrinkage_ in (0.0, 0.5, 0.9, 1.0)
    best = max(a.selection_.scores.values())
    reg, s, noise, q, c, pooling, band = a.selected_values()
    assert a.selection_.grid_best[:4] == (reg, s, noise, q)
    assert a.selection_.scores[a.selection_.grid_best] == best
    # with the pooled prior kept, the bands' noise and c are the best of the default band
    # on the folds' pooled covariances (band_choice.choose_band); the observation noise is
    # the grid's
    assert pooling and band is not None
    assert a.selection_.band_scores[(band, c)] == max(a.selection_.band_scores.values())
    assert torch.allclose(a.residual_var_, band / noise * a.obs_noise_)
    # the chosen values survive a save/load round trip
    import pathlib
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        p = pathlib.Path(d) / "m.pt"
        a.save(p)
        c = tp.InteractionProMP.load(p)
    assert (c.reg_covar_, c.coupling_shrinkage_) == (a.reg_covar_, a.coupling_shrinkage_)


def test_diag_type_has_no_cross_dof_coupling():
    demos = tp.sim.handover_realistic(seed=1)
    m = tp.InteractionProMP(n_components=3, covariance_type="diag").fit(demos)
    D, N = m.n_dofs, m.n_basis
    c = m.covariances_.reshape(-1, D, N, D, N)
    for i in range(D):
        for j in range(D):
            if i != j:
                assert float(c[:, i, :, j].abs().max()) == 0.0
    assert m.coupling_shrinkage_ == 1.0


@pytest.mark.parametrize("bad", [2.5, True, "3", 0])
def test_integer_parameters_are_not_coerced(bad):
    with pytest.raises((TypeError, ValueError), match="n_components"):
        tp.InteractionProMP(n_components=bad)


@pytest.mark.parametrize("name,bad", [("reg_covar", "automatic"), ("obs_noise", float("inf")),
                                      ("obs_noise", -1.0), ("coupling_shrinkage", 1.5)])
def test_regularization_parameters_checked(name, bad):
    with pytest.raises((TypeError, ValueError), match=name):
        tp.InteractionProMP(**{name: bad})


def test_degenerate_component_warning_on_planar_arm():
    demos = tp.sim.planar_arm(seed=0)
    with pytest.warns(tp.DegenerateComponentWarning, match=r"component \d is responsible"):
        tp.InteractionProMP(n_components=3).fit(demos)


def test_variance_scale_corrects_only_conditioned_variances(tmp_path):
    """c changes no covariance, mean or recognition; conditioned variances become
    min(prior, c * posterior), the prior band stays."""
    demos = tp.sim.handover_realistic(seed=2)
    z = demos.phases()[0]
    y = demos.trajectories[0][:, demos.observed]
    out = {}
    for c in (1.0, 2.0):
        m = tp.InteractionProMP(n_components=3, n_basis=10)
        m.preset_selection((0.1, 0.5, 5.0, None, c)).fit(demos)
        assert m.variance_scale_ == c and m.selected_values()[4] == c
        post = m.condition(z[:40], y[:40])
        out[c] = (m, post, post.trajectory(z, dofs=m.inferred, predictive=False))
    (m1, p1, d1), (m2, p2, d2) = out[1.0], out[2.0]
    torch.testing.assert_close(m2.covariances_, m1.covariances_, rtol=0, atol=0)
    torch.testing.assert_close(p2.probs, p1.probs, rtol=0, atol=0)
    torch.testing.assert_close(d2.mean, d1.mean, rtol=0, atol=0)
    prior = m1.trajectory(z, dofs=m1.inferred, predictive=False).var[p1.component]
    torch.testing.assert_close(d2.var, torch.minimum(prior, 2.0 * d1.var), rtol=1e-12,
                               atol=1e-18)
    assert bool((d2.var > d1.var).any()) and bool((d2.var <= prior * (1 + 1e-12)).all())
    torch.testing.assert_close(m2.trajectory(z).var, m1.trajectory(z).var, rtol=0, atol=0)
    m2.save(tmp_path / "m.pt")
    back = tp.InteractionProMP.load(tmp_path / "m.pt")
    assert back.variance_scale_ == 2.0 and back.selected_values() == m2.selected_values()
    torch.testing.assert_close(back.condition(z[:40], y[:40]).trajectory(
        z, dofs=m1.inferred, predictive=False).var, d2.var, rtol=1e-12, atol=0)


def test_variance_scale_is_chosen_only_for_auto():
    demos = tp.sim.handover_realistic(seed=2)
    auto = tp.InteractionProMP(n_components=3, n_basis=10).fit(demos)
    assert {k[4] for k in auto.selection_.scores} == set(tp.model.selection.SCALE_GRID)
    fixed = tp.InteractionProMP(n_components=3, n_basis=10, obs_noise=1e-4).fit(demos)
    assert {k[4] for k in fixed.selection_.scores} == {1.0} and fixed.variance_scale_ == 1.0


def test_choice_is_invariant_to_the_units_of_a_dof():
    """A DoF recorded in other units (mm instead of m, degrees instead of radians) gives
    the same folds, the same score table and the same choice; the prediction scales with
    the units (it failed before the folds were drawn from standardized weights: the
    random projection that deals the demos into folds read the raw weights)."""
    demos = noisy_demos(0.02, M=12)
    scale = torch.tensor([1000.0, 57.3], dtype=F64)
    fits = [tp.InteractionProMP(n_components=1, n_basis=10).fit(
        [y * s for y in demos], observed=[0]) for s in (torch.ones(2, dtype=F64), scale)]
    a, b = (m.selection_ for m in fits)
    assert (a.reg, a.shrinkage, a.noise, a.variance_scale) == \
        (b.reg, b.shrinkage, b.noise, b.variance_scale)
    for key, value in a.scores.items():
        # the inferred DoF's log-density shifts by -log(57.3) per scored entry
        assert math.isclose(value - math.log(57.3), b.scores[key], rel_tol=0, abs_tol=1e-8)
    z, y = torch.linspace(0, 0.5, 8, dtype=F64), demos[0][:100:14, :1]
    pa = fits[0].condition(z, y).trajectory(torch.linspace(0, 1, 20, dtype=F64), [1])
    pb = fits[1].condition(z, y * 1000.0).trajectory(torch.linspace(0, 1, 20, dtype=F64), [1])
    assert torch.allclose(pa.mean * 57.3, pb.mean, rtol=1e-9, atol=1e-9)
    assert torch.allclose(pa.std * 57.3, pb.std, rtol=1e-9, atol=1e-9)


def test_fold_ids_standardize_the_weights():
    from torchpromp.model.selection import fold_ids
    g = torch.Generator().manual_seed(0)
    W = torch.randn(20, 6, generator=g, dtype=F64)
    var = torch.tensor([1.0, 1.0, 1.0, 4.0, 4.0, 4.0], dtype=F64)
    folds = [fold_ids(W * var.sqrt() ** k, 4, torch.Generator().manual_seed(1), var ** k)
             for k in (0, 1)]
    assert torch.equal(folds[0], folds[1])
    assert sorted(torch.bincount(folds[0]).tolist()) == [5, 5, 5, 5]
    perm = torch.randperm(20, generator=g)
    assert torch.equal(fold_ids(W[perm], 4, torch.Generator().manual_seed(1)),
                       fold_ids(W, 4, torch.Generator().manual_seed(1))[perm])


def test_choice_is_logged_and_a_value_at_the_top_of_its_grid_is_named(caplog):
    """The held-out choice is logged (DEBUG); a chosen value at the largest of its grid is
    named, at INFO (the score may still rise there), a fixed one never."""
    import logging
    from types import SimpleNamespace

    from torchpromp.model.regularization_choice import log_choice
    from torchpromp.model.selection import NOISE_GRID, REG_GRID
    name = "torchpromp.model.regularization_choice"
    sel = SimpleNamespace(reg=max(REG_GRID), shrinkage=0.5, noise=max(NOISE_GRID),
                          variance_scale=1.0)
    with caplog.at_level(logging.DEBUG, logger=name):
        log_choice(sel, {})
        log_choice(sel, {"noise": 1.0})
        log_choice(SimpleNamespace(reg=1e-2, shrinkage=0.5, noise=2.0, variance_scale=1.0), {})
    msgs = [r.getMessage() for r in caplog.records if r.name == name]
    assert msgs[0].endswith("(at the top of its grid: reg_covar, obs_noise)"), msgs[0]
    assert msgs[1].endswith("(at the top of its grid: reg_covar)"), msgs[1]
    assert "top of its grid" not in msgs[2] and "reg_covar_=0.01" in msgs[2]
    assert [r.levelno for r in caplog.records if r.name == name] == [logging.INFO,
                                                                    logging.INFO,
                                                                    logging.DEBUG]
    caplog.clear()
    with caplog.at_level(logging.DEBUG, logger=name):
        m = tp.InteractionProMP(n_components=2, n_basis=8).fit(tp.sim.handover_realistic(seed=1))
    msgs = [r.getMessage() for r in caplog.records if r.name == name]
    assert len(msgs) == 1 and f"reg_covar_={m.reg_covar_:g}" in msgs[0], msgs


def test_a_choice_without_coupling_is_a_warning_unless_fixed(caplog):
    """``coupling_shrinkage_=1`` chosen: the human no longer moves the robot's prediction
    within a task; a user probe saw that only as equal numbers. Said at WARNING, once per
    fit, never for a value the user gave (nor in repeated fits)."""
    import logging
    from types import SimpleNamespace

    from torchpromp.model.regularization_choice import log_choice, repeated_choice
    name = "torchpromp.model.regularization_choice"
    sel = SimpleNamespace(reg=1e-2, shrinkage=1.0, noise=2.0, variance_scale=1.0)
    with caplog.at_level(logging.DEBUG, logger=name):
        log_choice(sel, {})
        log_choice(sel, {"shrinkage": 1.0})
        with repeated_choice():
            log_choice(sel, {})
        log_choice(SimpleNamespace(reg=1e-2, shrinkage=0.9, noise=2.0, variance_scale=1.0), {})
    warned = [r.getMessage() for r in caplog.records
              if r.name == name and r.levelno == logging.WARNING]
    assert len(warned) == 1 and warned[0].startswith("coupling_shrinkage_=1 chosen"), warned
    assert "coupling_shrinkage=0.5" in warned[0]
    # a fit on data whose robot does not depend on the human says it
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger=name):
        m = tp.InteractionProMP(n_components=1, n_basis=20).fit(
            tp.sim.weak_coupling(seed=1, split="train"))
    assert m.coupling_shrinkage_ == 1.0
    assert [r.getMessage()[:30] for r in caplog.records if r.name == name] == \
        ["coupling_shrinkage_=1 chosen: "]
