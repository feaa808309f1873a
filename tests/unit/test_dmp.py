"""Interaction DMP baseline (Sect. 3.4, eq. 21-22): imitation, rollout, conditioning.

References: ``movement_primitives.dmp.DMP`` 0.9.1 (imitation weights and open-loop
rollout), dense numpy finite differences written here, and known answers (a DMP
reproduces a rest-to-rest demo; conditioning on a training demo's human part recovers its
robot part when the parameters are a linear function of two latents).
"""

from __future__ import annotations

import importlib
import pathlib
import sys
import types

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import torchpromp as tp
from torchpromp.baselines import InteractionDMP
from torchpromp.baselines.dmp_system import (
    DMPBasis,
    finite_differences,
    forcing_targets,
    pseudo_observations,
    rollout,
)

pytestmark = pytest.mark.usefixtures("one_thread")


def min_jerk(z):
    return 10 * z ** 3 - 15 * z ** 4 + 6 * z ** 5


@pytest.fixture
def mp_dmp(monkeypatch):
    """``movement_primitives.dmp._dmp`` (its package ``__init__`` imports pytransform3d for
    the Cartesian DMPs, which is not installed: load the joint-space module alone)."""
    import movement_primitives

    try:
        return importlib.import_module("movement_primitives.dmp._dmp")
    except ImportError:
        pkg = types.ModuleType("movement_primitives.dmp")
        pkg.__path__ = [str(pathlib.Path(movement_primitives.__file__).parent / "dmp")]
        monkeypatch.setitem(sys.modules, "movement_primitives.dmp", pkg)
        for name in ("_dmp", "_base", "_forcing_term", "_canonical_system"):
            monkeypatch.delitem(sys.modules, f"movement_primitives.dmp.{name}", raising=False)
        return importlib.import_module("movement_primitives.dmp._dmp")


def rest_to_rest(T=101, duration=2.0):
    t = np.linspace(0.0, duration, T)
    z = t / duration
    s = min_jerk(z)
    Y = np.stack([0.3 + 0.5 * s + 0.1 * np.sin(np.pi * z) ** 2,
                  -1.0 * s + 0.2 * np.sin(2 * np.pi * z) * s], 1)
    return t, Y


def two_latent_demos(M=8, T=80, seed=0):
    """Human h = a s + b, robots r1 = 2 a s - b, r2 = -a s^2 + 0.5 b: theta is linear in (a, b)."""
    rng = np.random.default_rng(seed)
    z = np.linspace(0, 1, T)
    s = min_jerk(z)
    trajs = []
    for _ in range(M):
        a, b = rng.normal(1.0, 0.3), rng.normal(0.0, 0.2)
        trajs.append(np.stack([a * s + b, 2 * a * s - b, -a * s ** 2 + 0.5 * b], 1))
    times = [z * 2.0 for _ in trajs]
    return tp.Demonstrations(trajs, times, dof_names=["h", "r1", "r2"], observed=["h"])


# --------------------------------------------------------------------------- known answers
def test_dmp_reproduces_rest_to_rest_demo():
    t, Y = rest_to_rest()
    demos = tp.Demonstrations([Y, Y + 0.01], [t, t])
    model = InteractionDMP(n_basis=20).fit(demos)
    z = demos.phases()[0]
    rec = model.rollout(model.parameters_[0], z)
    err = (rec - torch.tensor(Y)).abs().max()
    assert err < 1e-2 * np.ptp(Y)                 # 20 RBFs: within 1 % of the range
    assert torch.allclose(rec[0], torch.tensor(Y[0]), atol=1e-12)      # starts at q0
    # the error is the fit's, not the integrator's: a finer RK4 step changes nothing
    fine = InteractionDMP(n_basis=20, max_step=5e-4).fit(demos)
    assert (fine.rollout(fine.parameters_[0], z) - rec).abs().max() < 1e-6


def test_rollout_order_and_duplicates():
    _, Y = rest_to_rest()
    model = InteractionDMP(n_basis=10).fit([Y, Y * 1.1])
    z = torch.tensor([0.7, 0.1, 0.7, 0.0, 1.0])
    full = model.rollout(model.parameters_[0], torch.linspace(0, 1, 11))
    out = model.rollout(model.parameters_[0], z)
    assert torch.allclose(out, full[[7, 1, 7, 0, 10]], atol=1e-6)


# --------------------------------------------------------------------------- movement_primitives
def test_imitation_matches_movement_primitives(mp_dmp):
    t, Y = rest_to_rest()
    ref = mp_dmp.DMP(n_dims=2, execution_time=2.0, dt=0.02, n_weights_per_dim=12)
    ref.imitate(t, Y)
    model = InteractionDMP(n_basis=12, ridge=0.0).fit([Y, Y + 0.1], observed=[0])
    theta = model.parameters_[0].reshape(2, 14)
    # same centres/widths of the forcing basis, same forcing targets, same least squares:
    # agreement to rounding of a system with condition number ~1e3
    w_ref = torch.tensor(ref.forcing_term.weights_)
    assert torch.allclose(theta[:, :12], w_ref, rtol=0, atol=1e-9 * float(w_ref.abs().max()))
    np.testing.assert_allclose(DMPBasis(12).centers.numpy(), ref.forcing_term.centers, rtol=1e-13)
    np.testing.assert_allclose(DMPBasis(12).widths.numpy(), ref.forcing_term.widths, rtol=1e-10)
    np.testing.assert_allclose(theta[:, 12].numpy(), ref.goal_y)
    np.testing.assert_allclose(theta[:, 13].numpy(), ref.start_y)


def test_open_loop_matches_movement_primitives(mp_dmp):
    """Rollout vs movement_primitives' Euler integration (int_dt = 1e-4 and 2e-4).

    movement_primitives' RK4 evaluates the forcing term one step late (phase at the end of
    the step), an O(dt) bias, so the reference is its Euler integrator, whose global error
    is O(int_dt): the distance to our RK4 solution must be small *and* halve when int_dt
    halves (both integrate the same ODE; ours is the converged one).
    """
    t, Y = rest_to_rest()
    ref = mp_dmp.DMP(n_dims=2, execution_time=2.0, dt=0.02, n_weights_per_dim=12)
    ref.imitate(t, Y)
    model = InteractionDMP(n_basis=12, ridge=0.0, max_step=1e-3).fit([Y, Y + 0.1])
    ours = model.rollout(model.parameters_[0], torch.tensor(t / 2.0)).numpy()
    errs = []
    for int_dt in (2e-4, 1e-4):
        ref.int_dt = int_dt
        step = "euler-cython" if "euler-cython" in mp_dmp.DMP_STEP_FUNCTIONS else "euler"
        _, Y_ref = ref.open_loop(step_function=step)
        errs.append(np.abs(Y_ref - ours).max())
    assert errs[1] < 5e-4 * np.ptp(Y)
    assert 1.6 < errs[0] / errs[1] < 2.4


# --------------------------------------------------------------------------- conditioning
def test_conditioning_on_training_human_recovers_robot():
    demos = two_latent_demos()
    model = InteractionDMP(n_basis=12, reg_covar=1e-8, obs_noise=0.0).fit(demos)
    z, y = demos.phases()[3], demos.trajectories[3]
    pred = model.predict(z, y[:, :1], z)
    own = model.rollout(model.parameters_[3], z, [1, 2])
    prior = model.rollout(model.mean_, z, [1, 2])
    err = (pred - own).abs().max()
    assert err < 1e-3 * (prior - own).abs().max()
    assert (pred - y[:, 1:]).abs().max() < 0.02     # and the robot demo itself
    post = model.condition(z, y[:, :1])
    assert torch.all(post.covariance.diagonal() <= model.covariance_.diagonal() + 1e-9)
    assert torch.isfinite(post.log_likelihood)


def test_partial_noisy_observation_beats_prior():
    demos = two_latent_demos(M=10, seed=1)
    model = InteractionDMP(n_basis=12).fit(demos)
    test = two_latent_demos(M=5, seed=2)
    gen = torch.Generator().manual_seed(0)
    better = 0
    for z, y in zip(test.phases(), test.trajectories):
        n = int(0.4 * len(z))
        obs = y[:n, :1] + 1e-3 * torch.randn(n, 1, generator=gen, dtype=torch.float64)
        pred = model.predict(z[:n], obs, z, noise=1e-6)
        prior = model.rollout(model.mean_, z, [1, 2])
        better += bool((pred - y[:, 1:]).pow(2).mean() < (prior - y[:, 1:]).pow(2).mean())
    assert better == 5


def test_noise_is_propagated_through_finite_differences():
    """Larger position noise -> weaker update (the posterior moves less from the prior)."""
    demos = two_latent_demos(M=10, seed=1)
    model = InteractionDMP(n_basis=12).fit(demos)
    z, y = demos.phases()[0], demos.trajectories[0]
    shifts = [(model.condition(z[:30], y[:30, :1], noise=s).mean - model.mean_).norm()
              for s in (1e-8, 1e-4, 1e-1)]
    assert shifts[0] > shifts[1] > shifts[2]


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("n", [0, 1, 2])
def test_fewer_than_three_observations_raise(n):
    model = InteractionDMP(n_basis=8).fit(two_latent_demos())
    z = torch.linspace(0.1, 0.3, n, dtype=torch.float64)
    with pytest.raises(ValueError, match="at least 3 consecutive observations.*accelerations"):
        model.condition(z, torch.zeros(n, 1))


def test_bad_input():
    model = InteractionDMP(n_basis=8).fit(two_latent_demos())
    z = torch.tensor([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="strictly increasing"):
        model.condition(torch.tensor([0.1, 0.3, 0.2]), torch.zeros(3, 1))
    with pytest.raises(ValueError, match="NaN"):
        model.condition(z, torch.tensor([[0.0], [float("nan")], [0.0]]))
    with pytest.raises(ValueError, match=r"phase must lie in \[0, 1\]"):
        model.condition(torch.tensor([0.5, 0.9, 1.2]), torch.zeros(3, 1))
    with pytest.raises(ValueError, match="values must be"):
        model.condition(z, torch.zeros(3, 2))
    with pytest.raises(ValueError, match="noise"):
        model.condition(z, torch.zeros(3, 1), noise=-1.0)
    with pytest.raises(RuntimeError, match="fit"):
        InteractionDMP().condition(z, torch.zeros(3, 1))
    with pytest.raises(ValueError, match="n_basis"):
        InteractionDMP(n_basis=1)
    with pytest.raises(ValueError, match="alpha_y"):
        InteractionDMP(alpha_y=-1.0)
    with pytest.raises(TypeError, match="reg_covar"):
        InteractionDMP(reg_covar="auto")
    with pytest.raises(ValueError, match="noise_model"):
        InteractionDMP(noise_model="white")
    with pytest.raises(ValueError, match="at least 2"):
        InteractionDMP().fit(two_latent_demos()[[0]])


# --------------------------------------------------------------------------- properties
@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10 ** 6), st.integers(3, 30))
def test_pseudo_observations_match_dense_numpy(seed, n):
    """``A @ y`` equals q'' + alpha q' + alpha beta q from numpy.gradient on any grid."""
    rng = np.random.default_rng(seed)
    u = np.sort(rng.uniform(0, 1, n))
    u = u[np.concatenate([[True], np.diff(u) > 1e-3])]
    if len(u) < 3:
        return
    y = rng.normal(size=(len(u), 2))
    r, A = pseudo_observations(torch.tensor(u), torch.tensor(y), 25.0, 6.25)
    dy = np.gradient(y, u, axis=0)
    ddy = np.gradient(dy, u, axis=0)
    np.testing.assert_allclose(r.numpy(), ddy + 25 * dy + 25 * 6.25 * y, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose((A @ torch.tensor(y)).numpy(), r.numpy(), rtol=1e-12, atol=1e-9)
    _, d2 = finite_differences(torch.tensor(u), torch.tensor(y))
    np.testing.assert_allclose(d2.numpy(), ddy, rtol=1e-9, atol=1e-6)


@settings(max_examples=20, deadline=None)
@given(st.floats(-5, 5), st.floats(0.2, 5.0))
def test_imitation_rollout_is_affine_equivariant(offset, scale):
    """DMPs are invariant to translation and equivariant to scaling of a demo (eq. 22 is
    linear in (q, g, f)): roll(imitate(k y + c)) = k roll(imitate(y)) + c."""
    t, Y = rest_to_rest(T=61)
    u = torch.tensor(t / t[-1])
    basis = DMPBasis(10)
    y = torch.tensor(Y)

    def roll(v):
        F = forcing_targets(u, v, 25.0, 6.25)
        W = torch.linalg.lstsq(basis(u), F).solution.T
        return rollout(basis, W, v[0], v[-1], u, 25.0, 6.25, max_step=0.02)

    np.testing.assert_allclose(roll(scale * y + offset).numpy(),
                               (scale * roll(y) + offset).numpy(), rtol=1e-8, atol=1e-8 * scale)
