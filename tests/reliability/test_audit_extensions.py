"""Regression tests of the hostile-input audit of time alignment, the baselines and the
extensions (``torchpromp.alignment``, ``torchpromp.baselines``, ``torchpromp.extensions``).

Each test is one case the audit found by probing the public API with inputs a user
plausibly gives (NaN/inf, empty or one-sample arrays, numpy scalars, float32 time stamps,
values whose square overflows, malformed weights and shapes, a refit that fails): before
the fix it crashed inside numpy/torch, or returned a silently wrong result; now it gives a
``ValueError``/``TypeError`` naming the argument, or the correct result. All seeds fixed.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp import sim
from torchpromp.alignment import align, dtw_path, warp_trajectory
from torchpromp.baselines import InteractionDMP, NearestNeighbor
from torchpromp.baselines.dmp_system import DMPBasis
from torchpromp.extensions import (
    CircularObstacleCost,
    condition_on_viapoints,
    desired_state_indices,
    feedforward_tracking,
    path_weights,
    pi2_optimize,
    track,
    tracking_error,
)

pytestmark = pytest.mark.usefixtures("one_thread")


def sines(M=3, D=2, T0=30, scale=1.0):
    """M ragged smooth demos ``(30 + 3 i, D)``, numpy float64."""
    out = []
    for i in range(M):
        z = np.linspace(0, 1, T0 + 3 * i)
        out.append(np.stack([np.sin((d + 1) * 3 * z + 0.1 * i) for d in range(D)], 1) * scale)
    return out


@pytest.fixture(scope="module")
def nn(one_thread):
    return NearestNeighbor(50).fit(tp.Demonstrations(sines(), dof_names=["a", "b"],
                                                     observed=["a"]))


@pytest.fixture(scope="module")
def dmp(one_thread):
    return InteractionDMP(n_basis=8).fit(sines(4), observed=[0])


@pytest.fixture(scope="module")
def letter_model(one_thread):
    return tp.InteractionProMP(n_components=1, n_basis=8, n_init=1).fit(
        sim.letter_a(seed=0, n_demos=6))


# ------------------------------------------------------------------ alignment
@pytest.mark.parametrize("one_demo", [sines()[0], sines()[0].tolist(),
                                      torch.tensor(sines()[0])])
def test_align_refuses_one_2d_array_as_ambiguous(one_demo):
    # before: the T rows were aligned as T one-DoF demos of D samples each
    with pytest.raises(ValueError, match="ambiguous"):
        align(one_demo, progress=False)
    # a list of 1-D arrays is still M one-DoF demos
    _, w = align([y[:, 0] for y in sines()], n_iter=5, progress=False)
    assert len(w) == 3 and w[0].shape == (30,)


@pytest.mark.parametrize("method", ["smooth", "dtw"])
def test_align_refuses_empty_cost_dofs(method):
    # before: "smooth" returned all-zero warps, "dtw" warps from an all-zero cost
    with pytest.raises(ValueError, match="dofs is empty"):
        align(sines(), method=method, dofs=[], progress=False)


@pytest.mark.parametrize("kw", [{"method": "smooth"}, {"method": "smooth", "loss": "l2",
                                                        "normalize": False},
                                {"method": "dtw"}, {"method": "dtw", "normalize": False}])
@pytest.mark.parametrize("as_demos", [False, True])
def test_align_refuses_values_whose_square_overflows(kw, as_demos):
    # before: the identity warp or all-zero warps, silently, or a misleading "no warping path"
    data = sines(scale=1e200)
    if as_demos:
        data = tp.Demonstrations(data)
    if kw["method"] == "smooth":
        kw = {**kw, "n_iter": 5}
    with pytest.raises(ValueError, match=r"demo 0: value 1\.03e\+199 at time step 1, DoF 0 is "
                                         "too large"):
        align(data, progress=False, **kw)
    with pytest.raises(ValueError, match="dtw reference: value .* too large"):
        dtw_path(sines(scale=1e200)[0], sines()[1])
    # large but safe values still align exactly like the unscaled ones (DTW is scale-free)
    _, w_big = align(sines(scale=1e100), method="dtw", progress=False)
    _, w = align(sines(), method="dtw", progress=False)
    assert all(torch.equal(a, b) for a, b in zip(w_big, w))


@pytest.mark.parametrize("scale", [[1.0, 2.0, 3.0], [1.0, np.nan], [1.0, -1.0]])
def test_dtw_scale_is_checked(scale):
    # before: a numpy broadcast error, a misleading "no warping path", or a silent |scale|
    with pytest.raises(ValueError, match="scale must hold 2 finite non-negative"):
        dtw_path(sines()[0], sines()[1], scale=scale)
    path, cost = dtw_path(sines()[0], sines()[1], scale=2.0)     # a scalar weighs all DoFs
    path1, cost1 = dtw_path(sines()[0], sines()[1])
    assert torch.equal(path, path1) and cost == pytest.approx(2 * cost1, rel=1e-12)


@pytest.mark.parametrize("warp, match", [([0.0, np.nan, 3.0], "got nan at reference step 1"),
                                         ([0.0, np.inf], "finite"),
                                         (np.zeros((5, 2)), r"\(K,\)")])
def test_warp_trajectory_refuses_bad_warps(warp, match):
    # before: NaN rows, a silent clamp of inf, a flattened 2-D warp
    with pytest.raises(ValueError, match=match):
        warp_trajectory(sines()[1], warp)
    out = warp_trajectory(sines()[1], [-5.0, 1.5, 100.0])          # finite: still clamped
    y = sines()[1]
    np.testing.assert_allclose(out.numpy(), [y[0], 0.5 * (y[1] + y[2]), y[-1]], rtol=1e-12)


def test_unconvertible_demo_names_the_demo():
    # before: numpy's "could not convert string to float" without saying which demo
    with pytest.raises(TypeError, match="demo 1: cannot convert"):
        align([sines()[0], np.array([["a", "b"]] * 30)], progress=False)
    with pytest.raises(TypeError, match="demo 1: cannot convert"):
        align([sines()[0], [[1.0, 2.0], [3.0]]], progress=False)
    with pytest.raises(ValueError, match=r"demo 1: contains non-finite values \(first: nan at "
                                         r"time step 3, DoF 0\)"):
        y = sines()[1].copy()
        y[3, 0] = np.nan
        align([sines()[0], y], progress=False)


# ------------------------------------------------------------------ nearest neighbour
@pytest.mark.parametrize("n_phase, err", [(2.5, TypeError), ("100", TypeError),
                                          (None, TypeError), (True, TypeError),
                                          (1, ValueError)])
def test_nearest_neighbor_n_phase_is_an_integer(n_phase, err):
    # before: 2.5 was truncated to 2, "100" accepted, None an int() error
    with pytest.raises(err, match="n_phase"):
        NearestNeighbor(n_phase)
    assert NearestNeighbor(np.int64(7)).n_phase == 7 and NearestNeighbor(7.0).n_phase == 7


def test_nearest_neighbor_refuses_inf_and_overflow(nn):
    # before: index 0 with an infinite distance
    with pytest.raises(ValueError, match="inf at index .* DoF 'a'"):
        nn.nearest([0.2, 0.5], [[np.inf], [0.1]])
    with pytest.raises(ValueError, match="overflow float64 for every demo"):
        nn.nearest([0.2, 0.5], [[1e200], [0.1]])
    huge = NearestNeighbor(20).fit(tp.Demonstrations(sines(scale=1e200), observed=[0]))
    with pytest.raises(ValueError, match="overflow"):
        huge.nearest([0.5], [[1e199]])
    # NaN is still a missing entry, and a finite query still works
    idx, dist = nn.nearest([0.2, 0.5], [[np.nan], [0.1]])
    assert 0 <= int(idx) < 3 and bool(torch.isfinite(dist))


def test_nearest_neighbor_empty_or_unconvertible_query(nn):
    # before: a RuntimeError from torch's reshape / numpy's conversion message
    with pytest.raises(ValueError, match="phase is empty"):
        nn.nearest([], np.zeros((0, 1)))
    with pytest.raises(TypeError, match="NearestNeighbor: values: cannot convert"):
        nn.nearest([0.5], [["a"]])


# ------------------------------------------------------------------ Interaction DMP
def test_dmp_integer_arguments():
    # before: numpy integers were refused ("must be an int >= 2, got 10"), "0.5" accepted
    assert InteractionDMP(n_basis=np.int64(10)).block == 12
    assert InteractionDMP(n_basis=10.0).n_basis == 10 and DMPBasis(np.int64(5)).n_basis == 5
    with pytest.raises(TypeError, match="n_basis"):
        InteractionDMP(n_basis=2.5)
    with pytest.raises(TypeError, match="overlap"):
        InteractionDMP(overlap="0.5")


def test_dmp_fit_names_the_demo_and_refuses_overflow():
    with pytest.raises(ValueError, match=r"fit: demo 1: need .* T >= 3"):
        InteractionDMP().fit([sines()[0], sines()[1][:2]], observed=[0])
    # before: fitted with an inf/NaN covariance, then failed inside the conditioning
    with pytest.raises(ValueError, match="too large .* 1e\\+200"):
        InteractionDMP(n_basis=5).fit(tp.Demonstrations(sines(scale=1e200), observed=[0]))


def test_dmp_refit_that_raises_leaves_the_model_unchanged(dmp):
    m = InteractionDMP(n_basis=8).fit(sines(4), observed=[0])
    mean, names = m.mean_.clone(), list(m.dof_names_)
    with pytest.raises(ValueError):
        m.fit(tp.Demonstrations([np.zeros((40, 3)), np.zeros((2, 3))], dof_names=list("xyz")))
    # before: new DoF names next to the old Gaussian
    assert m.dof_names_ == names and torch.equal(m.mean_, mean)
    torch.testing.assert_close(m.mean_, dmp.mean_, rtol=0, atol=0)


def test_dmp_condition_and_rollout_checks(dmp):
    z = np.linspace(0, 0.3, 5)
    v = sines(4)[0][:5, :1]
    with pytest.raises(ValueError, match="dofs is empty"):           # was ZeroDivisionError
        dmp.condition(z, v[:, :0], dofs=[])
    with pytest.raises(ValueError, match=r"noise variances must be finite and >= 0, got "
                                         r"\[-1.0\]"):               # said "got (1,)"
        dmp.condition(z, v, noise=-1.0)
    theta = dmp.parameters_[0]
    with pytest.raises(ValueError, match=r"parameters must be \(\.\.\., 20\)"):  # RuntimeError
        dmp.rollout(theta[:5], [0.5])
    bad = theta.clone()
    bad[0] = float("nan")
    with pytest.raises(ValueError, match="parameters contain NaN"):  # was a NaN trajectory
        dmp.rollout(bad, [0.5])
    with pytest.raises(ValueError, match="phase_out contains NaN at index 1"):
        dmp.rollout(theta, [0.0, float("nan")])
    assert bool(torch.isfinite(dmp.predict(z, v, [0.0, 0.5, 1.0])).all())


@pytest.mark.parametrize("phase, traj, match", [
    ([0.0, 0.5, 0.5, 1.0], np.ones((4, 2)), "strictly increasing"),
    ([0.0, np.nan, 1.0], np.ones((3, 2)), "strictly increasing"),
    (np.linspace(0, 3, 5), np.ones((5, 2)), r"phase must lie in \[0, 1\]"),
    (np.linspace(0, 1, 5), np.array([[1.0, 1.0]] * 2 + [[np.nan, 1.0]] + [[1.0, 1.0]] * 2),
     "nan at time step 2, DoF 0")])
def test_dmp_imitate_refuses_bad_phases_and_positions(dmp, phase, traj, match):
    # before: NaN parameters, a NotPositiveDefiniteError, or phases in seconds accepted
    with pytest.raises(ValueError, match=match):
        dmp.imitate(phase, traj)


# ------------------------------------------------------------------ via-points
def test_viapoint_scalar_value_and_unconvertible_phase(letter_model):
    post = condition_on_viapoints(letter_model, 0.3, 0.6, noise=1e-8)  # was "got ()"
    got = post.trajectory(torch.tensor([0.3], dtype=torch.float64), dofs=["y"]).mean
    assert abs(float(got.reshape(-1)[0]) - 0.6) < 1e-3
    with pytest.raises(TypeError, match="via-point phase: cannot convert"):
        condition_on_viapoints(letter_model, ["near the end"], [[0.6]])


# ------------------------------------------------------------------ PI^2
def quad(x):
    return (x ** 2).sum(-1)


def test_pi2_accepts_numpy_scalars_and_refuses_bad_generator():
    ref = pi2_optimize([1.0, 1.0], torch.eye(2), quad, n_iter=3, noise_scale=0.5)
    # before: TypeError "n_iter must be an int, got np.int64(3)"
    res = pi2_optimize([1.0, 1.0], torch.eye(2), quad, n_iter=np.int64(3),
                       noise_scale=np.float32(0.5),
                       temperature=torch.tensor(0.1, dtype=torch.float64))
    torch.testing.assert_close(res.mean, ref.mean, rtol=0, atol=0)
    with pytest.raises(TypeError, match="generator must be a torch.Generator"):
        pi2_optimize([1.0, 1.0], torch.eye(2), quad, generator=0)
    with pytest.raises(ValueError, match="non-empty"):                # ran with 0 parameters
        pi2_optimize([], torch.zeros(0, 0), quad)


@pytest.mark.parametrize("costs, temperature, match", [
    ([1.0, np.nan, 2.0], 0.1, "finite"),          # was uniform weights
    ([1.0, np.inf, 2.0], 0.1, "finite"),          # was NaN weights
    ([], 0.1, "non-empty"),                       # was a RuntimeError
    ([[1.0, 2.0], [3.0, 4.0]], 0.1, r"\(S,\)"),   # was a softmax over the wrong axis
    ([1.0, 2.0, 3.0], -0.1, "temperature"),       # was favouring the worst rollout
    ([1.0, 2.0, 3.0], 0.0, "temperature")])       # was NaN weights
def test_path_weights_checks(costs, temperature, match):
    with pytest.raises(ValueError, match=match):
        path_weights(torch.tensor(costs, dtype=torch.float64), temperature)
    w = path_weights([1.0, 2.0, 3.0], 0.1)        # a list works (was an AttributeError)
    assert w.shape == (3,) and float(w.sum()) == pytest.approx(1.0) and int(w.argmax()) == 0


@pytest.mark.parametrize("field", ["center", "basis", "fixed", "reference_mean"])
def test_obstacle_cost_refuses_nan_inputs(field):
    phi = tp.RBFBasis(4)(torch.linspace(0, 1, 10, dtype=torch.float64))
    kw = {"center": np.array([0.0, 0.0]), "radius": 1.0, "basis": phi.clone(),
          "fixed": torch.zeros(10, 2), "robot_dims": [1], "reference_mean": torch.zeros(4),
          "deviation": "euclidean"}
    arr = torch.as_tensor(kw[field], dtype=torch.float64).clone()
    arr.view(-1)[0] = float("nan")
    kw[field] = arr
    # before: NaN costs, and pi2_optimize then blamed cost_fn
    with pytest.raises(ValueError, match=f"{field} must be finite"):
        CircularObstacleCost(**kw)


def test_obstacle_cost_argument_types():
    phi = tp.RBFBasis(4)(torch.linspace(0, 1, 10, dtype=torch.float64))
    fixed = torch.zeros(10, 2)
    # numpy / 0-d tensor numbers are numbers (were refused: "must be a number")
    c = CircularObstacleCost((0.0,), np.float32(0.5), phi, collision_weight=np.float32(2.0),
                             deviation_weight=torch.tensor(0.5))
    assert (c.radius, c.collision_weight, c.deviation_weight) == (0.5, 2.0, 0.5)
    with pytest.raises(TypeError, match="collision_weight"):          # True was 1.0
        CircularObstacleCost((0.0,), 1.0, phi, collision_weight=True)
    with pytest.raises(TypeError, match="robot_dims"):                # 1.5 was truncated to 1
        CircularObstacleCost((0.0, 0.0), 1.0, phi, fixed=fixed, robot_dims=[1.5])
    assert CircularObstacleCost((0.0, 0.0), 1.0, phi, fixed=fixed, robot_dims=1).robot_dims \
        == [1]                                                        # was "not iterable"
    with pytest.raises(ValueError, match="reference_cov is given without reference_mean"):
        CircularObstacleCost((0.0,), 1.0, phi, reference_cov=torch.eye(4))  # was ignored
    with pytest.raises(ValueError, match="center must have at least one coordinate"):
        CircularObstacleCost((), 1.0, phi)


# ------------------------------------------------------------------ inverse dynamics
def test_desired_state_indices_integer_arguments():
    assert desired_state_indices(10, np.int64(3)).tolist() == [0, 4, 9]   # was refused
    assert desired_state_indices(np.int64(10), 3).tolist() == [0, 4, 9]
    with pytest.raises(TypeError, match="n_samples"):                 # 10.5 was used as is
        desired_state_indices(10.5, 3)
    with pytest.raises(TypeError, match="n_samples"):
        desired_state_indices("10", 3)


def test_track_checks_its_inputs(arm_model):
    arm, train, _ = arm_model
    q = train.trajectories[0][:, :3]
    ref = track(arm, q, 0.01)
    torch.testing.assert_close(track(arm, q, np.float32(0.01)), track(arm, q, float(
        np.float32(0.01))), rtol=0, atol=0)                           # np.float32 dt works
    bad = q.clone()
    bad[5, 1] = float("nan")
    with pytest.raises(ValueError, match="q_ref must be finite, got nan at time step 5, "
                                         "joint 1"):                  # was a NaN trajectory
        track(arm, bad, 0.01)
    with pytest.raises(ValueError, match="torques must be finite"):
        track(arm, q, 0.01, torch.where(torch.isnan(bad), bad, torch.zeros_like(q)))
    with pytest.raises(ValueError, match="T >= 1"):                   # was an IndexError
        track(arm, q[:0], 0.01)
    with pytest.raises(ValueError, match=r"qd0 must be \(3,\)"):
        track(arm, q, 0.01, qd0=torch.zeros(2))
    with pytest.raises(TypeError, match="dt"):                        # True was dt = 1 s
        track(arm, q, True)
    with pytest.raises(ValueError, match="diverged|large"), np.errstate(all="ignore"):
        track(arm, q * 1e200, 0.01)                                   # was NaN positions
    with pytest.raises(ValueError, match="same shape"):               # was broadcast
        tracking_error(arm, ref, q[:1])


def test_feedforward_float32_times_and_nan_reference(arm_model):
    arm, train, model = arm_model
    y, t = train.trajectories[1], train.times[1]
    # before: float32 time stamps were "not evenly spaced" (their round-off > 1e-6 dt)
    r32 = feedforward_tracking(model, arm, t.float(), y[:, :3].float())
    r64 = feedforward_tracking(model, arm, t, y[:, :3].float().double())
    torch.testing.assert_close(r32.error_pd_torque, r64.error_pd_torque, rtol=1e-3, atol=1e-6)
    uneven = t.clone()
    uneven[5] += 0.003
    with pytest.raises(ValueError, match="evenly spaced"):
        feedforward_tracking(model, arm, uneven.float(), y[:, :3])
    q = y[:, :3].clone()
    q[7, 2] = float("nan")
    with pytest.raises(ValueError, match="q_ref must be finite, got nan at time step 7"):
        feedforward_tracking(model, arm, t, q)                        # was NaN errors


def test_pi2_list_mean_is_float64_like_the_rest_of_the_library():
    """A list mean was torch's default float32 (1e200 became inf, and the results lost
    precision); Python numbers are float64 now, tensors and arrays keep their dtype."""
    res = pi2_optimize([1.0, 1.0], torch.eye(2), quad, n_iter=2)
    ref = pi2_optimize(torch.ones(2, dtype=torch.float64), torch.eye(2), quad, n_iter=2)
    assert res.mean.dtype == torch.float64
    torch.testing.assert_close(res.mean, ref.mean, rtol=0, atol=0)
    assert pi2_optimize(torch.ones(2), torch.eye(2), quad, n_iter=1).mean.dtype == torch.float32
    big = pi2_optimize([1e200, 1.0], torch.eye(2), lambda x: x[:, 1] ** 2, n_iter=1)
    assert big.mean.dtype == torch.float64 and bool(torch.isfinite(big.mean).all())


def test_a_tiny_dmp_max_step_is_reported(caplog):
    """max_step=1e-7 was accepted silently, and a rollout then ran 10^7 Python RK4 steps."""
    with caplog.at_level(logging.WARNING, logger="torchpromp.baselines.dmp"):
        InteractionDMP(n_basis=8, max_step=1e-7)
    assert any("10000000 RK4 steps" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="torchpromp.baselines.dmp"):
        InteractionDMP(n_basis=8)
    assert not caplog.records
