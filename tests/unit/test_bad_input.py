"""Bad input: every error names the problem; degenerate but legal data still works."""

from __future__ import annotations

import os
import pickle
import warnings

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.model.selection import NOISE_GRID

F64 = torch.float64
pytestmark = pytest.mark.usefixtures("one_thread")  # many tiny fits


@pytest.fixture(scope="module")
def model(make_smooth_demos):
    return tp.InteractionProMP(n_components=2, n_basis=6).fit(make_smooth_demos(), observed=[0])


# --------------------------------------------------------------------------- demos
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_in_demo_names_demo_and_step(bad, make_smooth_demos):
    demos = make_smooth_demos()
    demos[2] = demos[2].clone()
    demos[2][5, 1] = bad
    with pytest.raises(ValueError, match=r"demo 2: non-finite value .* at time step 5, DoF 1"):
        tp.InteractionProMP().fit(demos)
    with pytest.raises(ValueError, match=r"demo 2.*time step 5"):
        tp.Demonstrations(demos)


def test_demo_shorter_than_two_samples(make_smooth_demos):
    demos = make_smooth_demos()
    demos[3] = demos[3][:1]
    with pytest.raises(ValueError, match=r"demo 3 has 1 sample\(s\); at least 2 needed"):
        tp.InteractionProMP().fit(demos)


def test_demos_with_different_dof_counts(make_smooth_demos):
    demos = make_smooth_demos()
    demos[1] = demos[1][:, :2]
    with pytest.raises(ValueError, match=r"demo 1 has 2 DoFs but demo 0 has 3"):
        tp.InteractionProMP().fit(demos)


def test_fewer_demos_than_components(make_smooth_demos):
    with pytest.raises(ValueError, match=r"n_components=3: fewer demonstrations \(2\) "
                                         r"than mixture components; give n_components <= 2"):
        tp.InteractionProMP(n_components=3).fit(make_smooth_demos(M=2))


# --------------------------------------------------------------------------- condition
@pytest.mark.parametrize("phase", [[1.2], [-0.1], [0.3, 1.0001]])
def test_phase_outside_unit_interval(model, phase):
    z = torch.tensor(phase, dtype=F64)
    v = torch.zeros(len(phase), 1, dtype=F64)
    with pytest.raises(ValueError, match=r"phase must lie in \[0, 1\]"):
        model.condition(z, v)


def test_phase_out_outside_unit_interval(model):
    with pytest.raises(ValueError, match=r"phase_out: phase must lie in \[0, 1\]"):
        model.trajectory(torch.tensor([0.0, 2.0], dtype=F64))


def test_unknown_dof_name(model):
    with pytest.raises(ValueError, match=r"unknown DoF name 'elbow'.*known DoFs"):
        model.condition(torch.tensor([0.5], dtype=F64), torch.zeros(1, 1, dtype=F64),
                        dofs=["elbow"])


def test_dof_index_out_of_range(model):
    with pytest.raises(ValueError, match=r"DoF index 7 out of range for 3 DoFs"):
        model.condition(torch.tensor([0.5], dtype=F64), torch.zeros(1, 1, dtype=F64),
                        dofs=[7])


def test_observations_for_no_dof(model):
    with pytest.raises(ValueError, match=r"observations for no DoF"):
        model.condition(torch.tensor([0.5], dtype=F64), torch.zeros(1, 0, dtype=F64),
                        dofs=[])


def test_values_shape_and_inf(model):
    with pytest.raises(ValueError, match=r"values: expected shape \(\.\.\., n, 2\)"):
        model.condition(torch.tensor([0.5], dtype=F64), torch.zeros(1, 3, dtype=F64),
                        dofs=[0, 1])
    with pytest.raises(ValueError, match=r"values: 2 time steps but phase has 3"):
        model.condition(torch.tensor([0.1, 0.5, 0.9], dtype=F64),
                        torch.zeros(2, 1, dtype=F64))
    v = torch.zeros(2, 1, dtype=F64)
    v[1, 0] = float("inf")
    with pytest.raises(ValueError, match=r"values: inf at index \[1, 0\]"):
        model.condition(torch.tensor([0.2, 0.4], dtype=F64), v)


def test_bad_noise_shape(model):
    with pytest.raises(ValueError, match=r"noise.*expected a scalar"):
        model.condition(torch.tensor([0.2], dtype=F64), torch.zeros(1, 1, dtype=F64),
                        noise=torch.ones(3, dtype=F64))
    with pytest.raises(ValueError, match=r"noise.*finite and non-negative"):
        model.condition(torch.tensor([0.2], dtype=F64), torch.zeros(1, 1, dtype=F64),
                        noise=-1.0)


# --------------------------------------------------------------------------- degenerate data
def test_duplicated_demos(make_smooth_demos):
    base = make_smooth_demos(M=3, seed=4)
    demos = [t.clone() for t in base for _ in range(10)]
    model = tp.InteractionProMP(n_components=3, n_basis=8)
    model.fit(demos, observed=[0])
    for name in ("weights_", "means_", "covariances_", "reg_", "obs_noise_"):
        assert torch.isfinite(getattr(model, name)).all(), name
    assert model.converged_
    # each component is one of the three distinct demos (weight 1/3, mean = its weights)
    W = model.project(base)
    torch.testing.assert_close(model.weights_, torch.full((3,), 1 / 3, dtype=F64))
    dist = torch.cdist(model.means_, W)
    assert sorted(dist.argmin(1).tolist()) == [0, 1, 2]
    assert float(dist.min(1).values.max()) < 1e-8
    # the covariance is the regularizer only (zero scatter)
    torch.testing.assert_close(model.covariances_,
                               torch.diag(model.reg_).expand(3, -1, -1).contiguous(),
                               rtol=1e-8, atol=1e-12 * float(model.reg_.max()))
    z = torch.linspace(0, 1, base[1].shape[0], dtype=F64)
    post = model.condition(z[:10], base[1][:10, :1])
    assert torch.isfinite(post.means).all() and torch.isfinite(post.log_likelihood).all()
    assert float(post.probs[int(post.component)]) > 0.99
    pred = post.trajectory(z).mean
    assert torch.isfinite(pred).all()
    # the prediction is demo 1's own ProMP fit (its component has no spread to explain)
    fit1 = model.basis(z) @ W[1].reshape(3, 8).T
    assert float((pred - fit1).abs().max()) < 5e-3   # observations pull the observed DoF
    assert float((pred - base[1]).abs().max()) < 0.05


def test_values_at_1e6_scale(make_smooth_demos):
    """Signals of 1e6 amplitude: fit and condition work and reproduce the observations."""
    small = tp.InteractionProMP(n_components=2, n_basis=6).fit(make_smooth_demos(M=8), observed=[0])
    big = tp.InteractionProMP(n_components=2, n_basis=6).fit(make_smooth_demos(M=8, scale=1e6),
                                                           observed=[0])
    for name in ("weights_", "means_", "covariances_"):
        assert torch.isfinite(getattr(big, name)).all()
    demo = make_smooth_demos(M=8, scale=1e6)[5]
    z = torch.linspace(0, 1, demo.shape[0], dtype=F64)
    post = big.condition(z, demo[:, :1])
    assert torch.isfinite(post.means).all() and torch.isfinite(post.log_likelihood).all()
    mean = post.trajectory(z, dofs=[0]).mean[:, 0]
    # the observed DoF is reproduced to the order of the (data-chosen) observation noise
    sd = float(big.obs_noise_[0].sqrt())
    span = float(demo[:, 0].max() - demo[:, 0].min())
    assert sd < 0.05 * span
    err = mean - demo[:, 0]
    assert float(err.pow(2).mean().sqrt()) < 2 * sd and float(err.abs().max()) < 6 * sd
    # and the whole model is equivariant: exactly the unit-scale answer times 1e6
    ps = small.condition(z, demo[:, :1] / 1e6)
    torch.testing.assert_close(post.means / 1e6, ps.means, rtol=1e-6, atol=1e-9)
    torch.testing.assert_close(post.probs, ps.probs, rtol=1e-6, atol=1e-9)
    torch.testing.assert_close(post.log_likelihood + np.log(1e6) * z.shape[0], ps.log_likelihood,
                               rtol=1e-8, atol=1e-6)


def test_values_with_large_offset(make_smooth_demos):
    """Values near 1e6 with O(1) motion (e.g. absolute coordinates in a far frame).

    Noise and regularizer are relative to each DoF's *variance*, so they must not see the
    offset; the posterior still reproduces the observation and recognizes its component.
    (The ridge of the per-demo regression pulls weights towards 0, which is not
    translation-equivariant: hence the looser tolerances on reg_ and the fit.)
    """
    offset = 1e6
    ref = tp.InteractionProMP(n_components=2, n_basis=6).fit(make_smooth_demos(M=8), observed=[0])
    demos = [d + offset for d in make_smooth_demos(M=8)]
    big = tp.InteractionProMP(n_components=2, n_basis=6).fit(demos, observed=[0])
    for name in ("weights_", "means_", "covariances_", "reg_", "obs_noise_"):
        assert torch.isfinite(getattr(big, name)).all()
    # the noise the demos show about their fits does not see the offset; the auto multiple
    # of it is chosen on a flat criterion (near-ties between 1-2-5 grid steps may flip
    # with the ridge's offset dependence), so it is checked to be a grid value of both
    # (obs_noise_ is noise_scale_ times that raw residual variance, residual_var_ the
    # bands' multiple of it: band_noise_scale_, or noise_scale_ where None)
    torch.testing.assert_close(big.obs_noise_ / big.noise_scale_,
                               ref.obs_noise_ / ref.noise_scale_, rtol=1e-3, atol=0,
                               msg="the residual variance must not depend on the offset")
    for m in (ref, big):
        band = m.noise_scale_ if m.band_noise_scale_ is None else m.band_noise_scale_
        assert m.noise_scale_ in NOISE_GRID and band in NOISE_GRID
        torch.testing.assert_close(m.residual_var_ / band, m.obs_noise_ / m.noise_scale_)
    fixed = {"n_components": 2, "n_basis": 6, "obs_noise": 1e-3}
    ref_n = tp.InteractionProMP(**fixed).fit(make_smooth_demos(M=8), observed=[0])
    big_n = tp.InteractionProMP(**fixed).fit(demos, observed=[0])
    torch.testing.assert_close(big_n.obs_noise_, ref_n.obs_noise_, rtol=1e-3, atol=0,
                               msg="obs_noise_ must not depend on the offset")
    torch.testing.assert_close(big.reg_, ref.reg_, rtol=0.25, atol=0,
                               msg="reg_ must not depend on the offset")
    demo = demos[5]
    z = torch.linspace(0, 1, demo.shape[0], dtype=F64)
    post = big.condition(z, demo[:, :1])
    err = post.trajectory(z, dofs=[0]).mean[:, 0] - demo[:, 0]
    sd = float(ref.obs_noise_[0].sqrt())
    assert float(err.pow(2).mean().sqrt()) < 2 * sd
    p_ref = ref.condition(z, demo[:, :1] - offset).probs
    assert int(post.component) == int(p_ref.argmax())
    # the offset changes nothing: the same recognition as at offset 0
    assert float((post.probs - p_ref).abs().max()) < 0.05


def test_values_with_huge_offset_fit_works(make_smooth_demos):
    """1e8 offset: no crash (k-means distances must not cancel), finite parameters."""
    demos = [d + 1e8 for d in make_smooth_demos(M=8)]
    big = tp.InteractionProMP(n_components=2, n_basis=6).fit(demos, observed=[0])
    for name in ("weights_", "means_", "covariances_", "reg_", "obs_noise_"):
        assert torch.isfinite(getattr(big, name)).all()
    z = torch.linspace(0, 1, demos[5].shape[0], dtype=F64)
    post = big.condition(z, demos[5][:, :1])
    assert torch.isfinite(post.means).all() and torch.isfinite(post.probs).all()


# --------------------------------------------------------------------------- files
def test_load_truncated_file(model, tmp_path):
    path = tmp_path / "model.pt"
    model.save(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"truncated or not a torchpromp model file"):
        tp.InteractionProMP.load(cut)
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty.pt.*truncated or not a torchpromp model"):
        tp.InteractionProMP.load(empty)


class _Evil:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (os.system, (f"touch {self.target}",))


@pytest.mark.filterwarnings("ignore:Detected pickle protocol:UserWarning")
def test_load_refuses_pickle_carrying_code(tmp_path):
    target = tmp_path / "pwned"
    raw = tmp_path / "evil.pkl"
    with open(raw, "wb") as f:
        pickle.dump({"format": "torchpromp.InteractionProMP", "x": _Evil(target)}, f)
    with pytest.raises(ValueError, match=r"evil.pkl.*not a torchpromp model file"):
        tp.InteractionProMP.load(raw)
    assert not target.exists()
    # the same payload inside torch's zip container
    zipped = tmp_path / "evil.pt"
    torch.save({"format": "torchpromp.InteractionProMP", "x": _Evil(target)}, zipped)
    with pytest.raises(ValueError, match=r"evil.pt.*refused to unpickle.*such as (posix|os|nt)\.system") \
            as err:
        tp.InteractionProMP.load(zipped)
    assert not target.exists()
    # torch's own text (advice to load it with weights_only=False, escape codes) is not shown
    assert "weights_only" not in str(err.value) and "\x1b" not in str(err.value)
    # sanity: the payload does execute when unpickled unsafely (the test can fail)
    with open(raw, "rb") as f:
        pickle.load(f)
    assert target.exists()


def test_load_foreign_torch_file_and_missing_file(tmp_path):
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(ValueError, match=r"no torchpromp format marker"):
        tp.InteractionProMP.load(other)
    with pytest.raises(FileNotFoundError, match=r"no such file"):
        tp.InteractionProMP.load(tmp_path / "nope.pt")
    junk = tmp_path / "junk.pt"                   # not a pickle at all: no "Python objects"
    junk.write_bytes(b"these are not the bytes of a model\n" * 4)
    with pytest.raises(tp.ModelFileError, match=r"junk.pt.*truncated or not a torchpromp") \
            as err:
        tp.InteractionProMP.load(junk)
    assert "Python objects" not in str(err.value)


def test_predictive_band_of_velocities_names_the_argument(model):
    z = torch.linspace(0, 1, 5, dtype=F64)
    with pytest.raises(ValueError, match=r"needs derivative=False") as err:
        model.trajectory(z, derivative=True, predictive=True)
    assert "refit" not in str(err.value)
    assert torch.isfinite(model.trajectory(z, derivative=True).std).all()   # the weight band


# --------------------------------------------------------------------------- state
def test_not_fitted():
    m = tp.InteractionProMP(n_components=2)
    z = torch.tensor([0.5], dtype=F64)
    v = torch.zeros(1, 1, dtype=F64)
    for call in (lambda: m.condition(z, v), lambda: m.recognize(z, v),
                 lambda: m.predict(z, v, z), lambda: m.trajectory(z),
                 lambda: m.sample(3, z)):
        with pytest.raises(RuntimeError, match=r"not fitted yet: call fit\(demos\) first"):
            call()


def test_callers_tensors_not_mutated(make_smooth_demos):
    demos = make_smooth_demos(M=6)
    times = [torch.linspace(0.0, 2.0 + 0.1 * i, d.shape[0], dtype=F64)
             for i, d in enumerate(demos)]
    d_copy = [t.clone() for t in demos]
    t_copy = [t.clone() for t in times]
    np_demos = [d.numpy().copy() for d in demos]
    np_copy = [a.copy() for a in np_demos]
    model = tp.InteractionProMP(n_components=2, n_basis=6)
    model.fit(demos, observed=[0], times=times)
    tp.InteractionProMP(n_components=2, n_basis=6).fit(np_demos, observed=[0])
    for a, b in zip(demos, d_copy):
        assert torch.equal(a, b)
    for a, b in zip(times, t_copy):
        assert torch.equal(a, b)
    for a, b in zip(np_demos, np_copy):
        assert np.array_equal(a, b)
    # condition / trajectory / predict / recursive condition
    phase = torch.tensor([0.1, 0.5, 0.8], dtype=F64)
    values = torch.tensor([[0.1, 0.2], [float("nan"), 0.3], [0.4, float("nan")]], dtype=F64)
    noise = torch.tensor([0.01, 0.02], dtype=F64)
    vel = torch.ones(3, 2, dtype=F64)
    out = torch.linspace(0, 1, 5, dtype=F64)
    copies = [x.clone() for x in (phase, values, noise, vel, out)]
    means = model.means_.clone()
    covs = model.covariances_.clone()
    post = model.condition(phase, values, dofs=[0, 1], noise=noise, velocities=vel)
    post.trajectory(out, mode="mixture")
    post.condition(phase, values, dofs=[0, 1], noise=noise)
    model.predict(phase, values, out, dofs=[0, 1])
    for a, b in zip((phase, values, noise, vel, out), copies):
        assert torch.equal(torch.nan_to_num(a, nan=-7.0), torch.nan_to_num(b, nan=-7.0))
    assert torch.equal(model.means_, means) and torch.equal(model.covariances_, covs)
    # a numpy phase array is not rescaled in place either (the peer library's bug)
    zn = np.array([0.25, 0.75])
    model.condition(zn, np.array([[0.1], [0.2]]))
    assert np.array_equal(zn, [0.25, 0.75])


def test_em_component_collapse_message():
    # two identical demos and two components, no regularization: a singular covariance
    demos = [torch.tensor(np.stack([np.linspace(0, 1, 20)] * 2, 1))] * 3
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises((tp.ComponentCollapseError, tp.NotPositiveDefiniteError),
                           match=r"component|positive definite"):
            tp.InteractionProMP(n_components=2, n_basis=5, reg_covar=0.0).fit(demos)


def test_a_whole_recording_given_to_condition_is_named():
    demos = tp.sim.toolbox(seed=0)
    model = tp.InteractionProMP(n_components=3, n_basis=10).fit(demos)
    with pytest.raises(ValueError, match=r"all 10 DoFs of a recording.*y\[:, model.observed\]"):
        model.condition(demos.phases()[0][:5], demos.trajectories[0][:5])
