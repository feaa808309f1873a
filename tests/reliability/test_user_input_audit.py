"""Regression tests of the hostile-input audit of 2026-12-24 (README "Reliability").

Each case was found by probing the public API with inputs a user plausibly gives: one
demonstration, exact observations streamed twice at one phase, a model refitted under a
conditioner, integer DoF names, a demo given as a nested list, a collapsing candidate K,
time stamps in milliseconds, values whose square overflows, saving an unfitted model,
spreadsheet CSV exports.
"""

from __future__ import annotations

import logging
import warnings

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.data.csv import read_csv_dir
from torchpromp.model.phase_estimation import condition_with_phase

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def demos(one_thread, make_two_task_demos):
    return make_two_task_demos(seed=0)


@pytest.fixture(scope="module")
def model(demos):
    return tp.InteractionProMP(n_components=2, n_basis=8).fit(demos)


def one_demo():
    z = np.linspace(0, 3, 50)
    return tp.Demonstrations([np.stack([np.sin(z), np.cos(z)], 1)], observed=[0])


# ------------------------------------------------------------------ one demonstration
@pytest.mark.parametrize("kwargs", [{}, {"reg_covar": "ledoit_wolf"}, {"reg_covar": 1e-3},
                                    {"covariance_type": "diag"}])
def test_one_demo_fits_with_the_provisional_values_and_says_so(kwargs):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = tp.InteractionProMP(n_components=1, n_basis=6, **kwargs).fit(one_demo())
    msgs = [str(w.message) for w in caught if issubclass(w.category,
                                                         tp.DegenerateComponentWarning)]
    assert any(msg.startswith("one demonstration") for msg in msgs)
    assert m.reg_covar_ == kwargs.get("reg_covar", 1e-2) or kwargs.get("reg_covar") == \
        "ledoit_wolf" and m.reg_covar_ == 1e-2
    post = m.condition([0.1, 0.2], [[0.1], [0.2]])
    traj = post.trajectory([0.5, 0.9], dofs=[1])
    assert torch.isfinite(traj.mean).all() and (traj.std > 0).all()
    # the mean of one demo is that demo's fit: the prior passes through it
    prior = m.trajectory(torch.tensor([0.5]), dofs=[1]).mean[0, 0, 0]
    assert abs(float(prior) - np.cos(1.5)) < 0.05


def test_bic_selection_of_one_demo_returns_one_component():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", tp.DegenerateComponentWarning)
        sel = tp.select_n_components(one_demo(), [1], method="bic",
                                     model_kwargs={"n_basis": 6}, progress=False)
    assert sel.n_components == 1


# ------------------------------------------------------------------ streaming
def test_online_exact_observation_repeated_at_one_phase_is_refused(model):
    o = tp.OnlineConditioner(model, noise=0.0)
    o.update(0.5, [0.3])
    ll = o.log_likelihood.clone()
    with pytest.raises(ValueError, match="zero noise.*round-off|not positive definite"):
        o.update(0.5, [0.4])
    assert torch.equal(o.log_likelihood, ll)                        # state unchanged
    with pytest.raises(ValueError, match="zero noise"):
        model.condition(torch.tensor([0.5, 0.5]), torch.tensor([[0.3], [0.4]]), noise=0.0)


def test_online_exact_observations_at_distinct_phases_equal_batch(model):
    o = tp.OnlineConditioner(model, noise=0.0)
    z, y = [0.2, 0.5], [[0.1], [0.3]]
    for zi, yi in zip(z, y):
        o.update(zi, yi)
    post = model.condition(torch.tensor(z, dtype=torch.float64),
                           torch.tensor(y, dtype=torch.float64), noise=0.0)
    torch.testing.assert_close(o.log_likelihood, post.log_likelihood, rtol=1e-8, atol=1e-8)


def test_conditioner_of_a_refitted_model_refuses_to_run(demos):
    m = tp.InteractionProMP(n_components=1, n_basis=5).fit(demos)
    o = tp.OnlineConditioner(m)
    o.update(0.2, [0.1])
    m.fit(demos)
    with pytest.raises(RuntimeError, match="refitted"):
        o.update(0.3, [0.1])
    with pytest.raises(RuntimeError, match="refitted"):
        o.reset()
    tp.OnlineConditioner(m).update(0.3, [0.1])                     # a new one works


# ------------------------------------------------------------------ overflow
def test_values_whose_square_overflows_are_refused(model):
    z = torch.tensor([0.1, 0.2], dtype=torch.float64)
    for v in ([[1e200], [0.3]], [[1e200]]):
        with pytest.raises(ValueError, match="too large"):
            model.condition(z[:len(v)], torch.tensor(v, dtype=torch.float64))
    with pytest.raises(ValueError, match="too large"):
        tp.OnlineConditioner(model).update(0.1, [1e200])
    with pytest.warns(UserWarning, match="far outside what the model learned"):
        post = model.condition(z, torch.tensor([[1e6], [0.3]], dtype=torch.float64))
    assert torch.isfinite(post.probs).all()                         # large but fine


# ------------------------------------------------------------------ names and shapes
def test_integer_dof_names_become_strings_and_files_load(tmp_path):
    rng = np.random.default_rng(0)
    d = tp.Demonstrations([rng.random((20, 2)) for _ in range(4)], dof_names=[0, 1],
                          observed=[0])
    assert d.dof_names == ["0", "1"]
    d.save(tmp_path / "d.npz")
    assert tp.Demonstrations.load(tmp_path / "d.npz").dof_names == ["0", "1"]
    m = tp.InteractionProMP(n_components=1, n_basis=5).fit(d)
    m.save(tmp_path / "m.pt")
    assert tp.InteractionProMP.load(tmp_path / "m.pt").dof_names == ["0", "1"]
    with pytest.raises(TypeError, match="list of D names"):
        tp.Demonstrations([rng.random((20, 3))], dof_names="xyz")


def test_one_demo_as_a_nested_list_is_ambiguous():
    rows = [[0.0, 1.0], [1.0, 2.0], [2.0, 3.0]]
    with pytest.raises(ValueError, match="ambiguous"):
        tp.Demonstrations(rows)
    one = tp.Demonstrations(np.asarray(rows))
    assert len(one) == 1 and one.n_dofs == 2
    several = tp.Demonstrations([np.asarray(r) for r in rows])
    assert len(several) == 3 and several.n_dofs == 1


def test_clear_errors_for_wrong_argument_types(demos):
    with pytest.raises(TypeError, match="basis_width"):
        tp.InteractionProMP(basis_width="wide")
    with pytest.raises(TypeError, match="dtype"):
        tp.InteractionProMP(dtype="int64")
    assert tp.InteractionProMP(dtype="float32").dtype == torch.float32
    with pytest.raises(TypeError, match="demos: expected Demonstrations"):
        tp.InteractionProMP().fit(None)
    with pytest.raises(TypeError, match="candidates must be a list"):
        tp.select_n_components(demos, 2)
    with pytest.raises(ValueError, match="tolerance"):
        tp.select_n_components(demos, [1], tolerance=-1)
    with pytest.raises(ValueError, match="n_obs"):
        tp.select_n_components(demos, [1], n_obs=0)


# ------------------------------------------------------------------ model selection
def test_loocv_selection_survives_a_collapsing_candidate(caplog):
    z = np.linspace(0, 3, 40)
    same = tp.Demonstrations([np.stack([np.sin(z), np.cos(z)], 1)] * 6, observed=[0])
    with caplog.at_level(logging.WARNING, logger="torchpromp"):
        sel = tp.select_n_components(same, [1, 2], model_kwargs={"n_basis": 5},
                                     progress=False)
    assert sel.n_components == 1
    assert np.isnan(sel.scores[1]) and np.isfinite(sel.scores[0])
    assert "every fold failed" in caplog.text


# ------------------------------------------------------------------ phase estimation
def test_time_stamps_in_the_wrong_unit_are_reported(caplog):
    t = np.linspace(0, 2, 40)
    rng = np.random.default_rng(0)
    d = tp.Demonstrations([np.stack([np.sin(np.pi * t / 2 * (1 + i % 2)),
                                     np.cos(np.pi * t / 2)], 1)
                           + 0.01 * rng.standard_normal((40, 2)) for i in range(6)],
                          times=[t] * 6, observed=[0])
    m = tp.InteractionProMP(n_components=2, n_basis=6).fit(d)
    y = d.trajectories[0][:15, :1]
    with caplog.at_level(logging.WARNING, logger="torchpromp"):
        condition_with_phase(m, t[:15], y)
    assert "after the end of the movement" not in caplog.text
    with caplog.at_level(logging.WARNING, logger="torchpromp"):
        condition_with_phase(m, t[:15] * 1000.0, y)                     # milliseconds
    assert "after the end of the movement" in caplog.text and "seconds" in caplog.text


# ------------------------------------------------------------------ files
def test_saving_an_unfitted_model_is_refused_and_keeps_the_file(model, tmp_path):
    path = tmp_path / "m.pt"
    model.save(path)
    before = path.read_bytes()
    with pytest.raises(RuntimeError, match="not fitted"):
        tp.InteractionProMP().save(path)
    assert path.read_bytes() == before
    with pytest.raises(ValueError, match="empty"):
        model.save("")
    with pytest.raises(IsADirectoryError):
        model.save(tmp_path)


def test_spreadsheet_csv_exports(tmp_path):
    (tmp_path / "a.csv").write_text("time,x,y\n0,1,2\n0.1,NA,3\n0.2,2,4\n")
    (tmp_path / "B.CSV").write_text("time,x,y\n0,1,2\n0.1,1.5,3\n0.2,2,4\n")
    (tmp_path / "._a.csv").write_text("\x00\x05 resource fork")
    _, values, cols, names = read_csv_dir(tmp_path, missing="interpolate")
    assert names == ["B.CSV", "a.csv"] and cols == ["x", "y"]
    assert np.isnan(values[1][1, 0]) and values[1][1, 1] == 3.0
    with pytest.raises(ValueError, match="'NA'.*missing='interpolate'"):
        read_csv_dir(tmp_path)
    other = tmp_path / "semi"
    other.mkdir()
    (other / "a.csv").write_text("time;x;y\n0;1;2\n0.1;1;3\n")
    with pytest.raises(ValueError, match="';'-separated"):
        read_csv_dir(other)
    d = tp.Demonstrations.from_csv_dir(tmp_path, observed=["x"], missing="interpolate")
    assert len(d) == 2 and float(d.trajectories[1][1, 0]) == pytest.approx(1.5)


def test_online_round_off_innovation_is_refused():
    """The case where the round-off of a repeated exact phase stays positive (the
    Cholesky succeeds on a tiny pivot): the pivot is compared with the prior variance."""
    g = np.random.default_rng(0)
    z = np.linspace(0, 1, 50)
    d = tp.Demonstrations([np.stack([np.sin((1 + i % 2) * np.pi * z), np.cos((1 + i % 2) * np.pi * z)], 1)
                           + 0.01 * g.standard_normal((50, 2)) for i in range(8)], observed=[0])
    m = tp.InteractionProMP(n_components=2, n_basis=6).fit(d)
    o = tp.OnlineConditioner(m, noise=0.0)
    o.update(0.5, [0.3])
    with pytest.raises(ValueError, match="zero noise.*round-off|not positive definite"):
        for v in (0.4, 0.5, 0.6):
            o.update(0.5, [v])


def test_units_far_apart_are_reported():
    """A DoF in units ~1e6 times smaller than another's is floored at 1e-10 of the
    largest variance, and conditioning on it does nothing: the fit says so, once."""
    g = np.random.default_rng(0)
    z = np.linspace(0, 1, 50)

    def demos(f):
        return tp.Demonstrations([np.stack([f * np.sin((1 + i % 2) * np.pi * z),
                                            np.cos((1 + i % 2) * np.pi * z)], 1)
                                  + 0.01 * g.standard_normal((50, 2)) * np.array([f, 1])
                                  for i in range(8)], observed=[0])

    for f, expected in ((1e-4, 0), (1e-6, 1)):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            tp.InteractionProMP(n_components=2, n_basis=6).fit(demos(f))
        units = [w for w in caught if "comparable" in str(w.message)]
        assert len(units) == expected
        if expected:
            assert "'dof0'" in str(units[0].message)


def test_a_failing_refit_leaves_the_model_as_it_was(demos, tmp_path):
    m = tp.InteractionProMP(n_components=2, n_basis=8).fit(demos)
    z = torch.linspace(0, 1, 20, dtype=torch.float64)
    obs = demos.trajectories[0][:10, demos.observed]
    before = m.condition(demos.phases()[0][:10], obs).trajectory(z).mean.clone()
    names, means = list(m.dof_names), m.means_
    rng = np.random.default_rng(1)
    other = tp.Demonstrations([rng.random((30, 5)) for _ in range(6)], observed=[0, 1])

    def stop(it, *args):
        if it >= 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        m.fit(other, callback=stop)
    assert m.dof_names == names and m.means_ is means
    same = [demos.trajectories[0][:, :] for _ in range(6)]
    with pytest.raises(tp.ComponentCollapseError):
        tp.InteractionProMP(n_components=2, n_basis=8).fit(
            tp.Demonstrations(same, observed=demos.observed))
    with pytest.raises(tp.ComponentCollapseError):
        m.fit(tp.Demonstrations(same, observed=demos.observed))
    after = m.condition(demos.phases()[0][:10], obs).trajectory(z).mean
    assert torch.equal(after, before)
    m.save(tmp_path / "m.pt")                           # still a whole, loadable model
    assert tp.InteractionProMP.load(tmp_path / "m.pt").dof_names == names


def test_online_conditioner_pickles_with_its_state(model):
    import pickle

    o = tp.OnlineConditioner(model)
    o.update(0.1, [0.2])
    o.update(0.3, [0.25])
    copy = pickle.loads(pickle.dumps(o))
    p1, mean1 = o.update(0.5, [0.3])
    p2, mean2 = copy.update(0.5, [0.3])
    assert torch.equal(p1, p2) and torch.equal(mean1, mean2)
    copy.reset()                                       # the model travelled with it
    assert torch.equal(copy.log_likelihood, torch.zeros_like(copy.log_likelihood))


# ------------------------------------------------------------- many exact observations
def test_many_exact_observations_are_refused_before_the_innovation_is_formed(model):
    """10,000 zero-noise samples (N = 8 weights per DoF) once formed a (10^4 P)^2
    innovation matrix (23 s, or GBs) before the factorization found it singular; the count
    now refuses them at once, naming the DoF and, for batched queries, the query."""
    z = torch.linspace(0, 1, 10_000)
    y = model.trajectory(z).mean[0][:, model.observed]                      # (n, P)
    with pytest.raises(ValueError, match=r"10000 observed entries of DoF .* zero noise"):
        model.condition(z, y, noise=0.0)
    zb, yb = z[:12].expand(3, 12).clone(), y[:12].expand(3, 12, -1).clone()
    yb[:2, 3:] = float("nan")                  # queries 0 and 1: 3 samples, query 2: 12
    with pytest.raises(ValueError, match=r"12 observed entries .*\(query \(2,\)\)"):
        model.condition(zb, yb, noise=0.0)
    # at most N exact entries of a DoF still condition exactly (through the points; at
    # phases apart: z[:3] above are 1e-4 apart, numerically one point, which is refused)
    z3 = torch.tensor([0.1, 0.45, 0.8], dtype=z.dtype)
    y3 = model.trajectory(z3).mean[0][:, model.observed]
    post = model.condition(z3.expand(2, 3), y3.expand(2, 3, -1), noise=0.0)
    mean = post.trajectory(z3, dofs=model.observed).mean                    # (2, 3, P)
    torch.testing.assert_close(mean, y3.expand(2, 3, -1), atol=1e-6, rtol=0)
    # positions and velocities of one DoF together count: 5 + 5 > 8
    with pytest.raises(ValueError, match=r"10 observed entries"):
        model.condition(z[:5], y[:5], noise=0.0, velocities=torch.zeros(5, len(model.observed)),
                        velocity_noise=0.0)
