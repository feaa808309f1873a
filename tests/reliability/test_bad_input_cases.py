"""Regression tests of issue 10's bad-input cases: each gives a clear error or the right answer.

One test per case (parametrized where natural). The data-file cases (truncated/edited
``.npz``, non-UTF-8 CSV, foreign CSVs, umask, disk full) are in ``test_data_files.py``.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

import torchpromp as tp
from torchpromp.data import atomic_write
from torchpromp.model.posterior import posterior_trajectory_var
from torchpromp.pipeline.training import split_demos

pytestmark = pytest.mark.usefixtures("one_thread")

NAN = float("nan")


@pytest.fixture(scope="module")
def demos(one_thread, make_two_task_demos):
    return make_two_task_demos(seed=0)


@pytest.fixture(scope="module")
def model(demos):
    return tp.InteractionProMP(n_components=2, n_basis=8, reg_covar=1e-2, obs_noise=1e-3,
                               n_init=1).fit(demos)


@pytest.fixture(scope="module")
def obs():
    z = torch.linspace(0.0, 0.4, 10, dtype=torch.float64)
    return z, torch.sin(torch.pi * z)[:, None]


def _dense_posterior(model, k, z, v, noise):
    """Numpy reference of eq. (5) for one component, observing DoF 0 only."""
    N, D = model.n_basis, model.n_dofs
    H = np.zeros((len(z), D * N))
    H[:, :N] = model.basis(z).numpy()
    mu, S = model.means_[k].numpy(), model.covariances_[k].numpy()
    C = H @ S @ H.T + noise * np.eye(len(z))
    G = S @ H.T @ np.linalg.inv(C)
    return mu + G @ (v.numpy()[:, 0] - H @ mu), S - G @ H @ S


# --------------------------------------------------------------------------- phases
@pytest.mark.parametrize("call", ["posterior", "prior", "basis"])
def test_nan_in_phase_out_is_an_error(model, obs, call):
    bad = torch.tensor([0.1, NAN, 0.5], dtype=torch.float64)
    fn = {"posterior": lambda: model.condition(*obs).trajectory(bad),
          "prior": lambda: model.trajectory(bad),
          "basis": lambda: model.basis(bad)}[call]
    with pytest.raises(ValueError, match="NaN"):
        fn()


def test_basis_of_a_scalar_phase_keeps_its_shape(model):
    assert model.basis(0.5).shape == (model.n_basis,)
    assert torch.equal(model.basis(torch.tensor(0.5)), model.basis([0.5])[0])


@pytest.mark.parametrize("what", ["condition", "trajectory", "basis", "noise"])
def test_negative_stride_views_are_accepted(model, obs, what):
    z, v = obs
    zr, vr = z.numpy()[::-1], v.numpy()[::-1]          # negative strides
    assert zr.strides[0] < 0
    if what == "condition":
        got = model.condition(zr, vr).probs
        want = model.condition(zr.copy(), vr.copy()).probs
    elif what == "trajectory":
        got = model.trajectory(zr).mean
        want = model.trajectory(zr.copy()).mean
    elif what == "basis":
        got, want = model.basis(zr), model.basis(zr.copy())
    else:
        noise = np.array([1e-3, 2e-3])[::-1][:1]
        got = model.condition(z, v, noise=noise).probs
        want = model.condition(z, v, noise=noise.copy()).probs
    assert torch.equal(got, want)


@pytest.mark.parametrize("phase", [torch.zeros(0), [], np.zeros((3, 0))])
def test_empty_observations_are_a_clear_error(model, phase):
    with pytest.raises(ValueError, match="no observations"):
        model.condition(phase, torch.zeros(0, 1))


def test_non_numeric_values_name_the_argument(model, obs):
    with pytest.raises(TypeError, match="values"):
        model.condition(obs[0], [["a"]] * 10)


# --------------------------------------------------------------------------- noise
@pytest.mark.parametrize("noise", [float("inf"), -1.0, NAN, [float("inf")]])
def test_non_finite_or_negative_noise_is_an_error(model, obs, noise):
    with pytest.raises(ValueError, match="noise"):
        model.condition(*obs, noise=noise)


@pytest.mark.parametrize("obs_noise", [float("inf"), NAN, -1.0])
def test_constructor_obs_noise_inf_is_an_error(obs_noise):
    with pytest.raises(ValueError, match="obs_noise"):
        tp.InteractionProMP(obs_noise=obs_noise)


@pytest.mark.parametrize("n", [600, 1000])
def test_zero_noise_on_long_sequences_is_refused_with_the_reason(model, n):
    z = torch.linspace(0, 1, n, dtype=torch.float64)
    v = torch.sin(torch.pi * z)[:, None]
    with pytest.raises(ValueError, match="zero noise.*singular"):
        model.condition(z, v, noise=0.0)
    # the recursive form refuses it too (no disagreement between the two)
    with pytest.raises(ValueError, match="zero noise"):
        model.condition(z[: n // 2], v[: n // 2], noise=0.0).condition(
            z[n // 2:], v[n // 2:], noise=0.0)
    # a tiny relative noise (below the Cholesky jitter) counts as zero
    with pytest.raises(ValueError, match="zero noise"):
        model.condition(z, v, noise=1e-300)


@pytest.mark.parametrize("n", [1, 3, 8])
def test_zero_noise_within_the_rank_is_exact_and_stable(model, n):
    z = torch.linspace(0.05, 0.95, n, dtype=torch.float64)
    v = 0.9 * torch.sin(torch.pi * z)[:, None]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        post = model.condition(z, v, noise=0.0)
    fit = post.trajectory(z, dofs=[0], mode="map", predictive=False).mean[:, 0]
    assert float((fit - v[:, 0]).abs().max()) < 1e-9          # passes through the points
    k = int(post.component)
    mean, _ = _dense_posterior(model, k, z, v, 0.0)
    assert np.abs(post.means[k].numpy() - mean).max() < 1e-6 * max(1.0, np.abs(mean).max())
    h = max(n // 2, 1)
    rec = model.condition(z[:h], v[:h], noise=0.0)
    if h < n:
        rec = rec.condition(z[h:], v[h:], noise=0.0)
    assert float((rec.probs - post.probs).abs().max()) < 1e-9
    assert bool(torch.isfinite(post.probs).all())


@pytest.mark.parametrize("duration", [-1.0, 0.0, NAN, float("inf")])
def test_velocity_duration_must_be_positive(model, obs, duration):
    with pytest.raises(ValueError, match="duration"):
        model.condition(*obs, velocities=obs[1], duration=duration)


# --------------------------------------------------------------------------- coercions
@pytest.mark.parametrize(("dofs", "err"), [([1.7], ValueError), (True, TypeError),
                                           ([True], TypeError), (["nope"], ValueError)])
def test_dofs_are_never_coerced(model, obs, dofs, err):
    with pytest.raises(err, match="dofs"):
        model.condition(*obs, dofs=dofs)


def test_observed_true_is_an_error(demos):
    with pytest.raises(TypeError, match="observed"):
        tp.Demonstrations(demos.trajectories, demos.times, observed=True)


def test_float_labels_are_not_truncated(demos):
    with pytest.raises(ValueError, match="not an integer"):
        tp.Demonstrations(demos.trajectories, demos.times, labels=[0.5] * len(demos))


@pytest.mark.parametrize(("kw", "err"), [
    ({"n_components": 2.5}, TypeError), ({"n_components": True}, TypeError),
    ({"n_basis": 2.5}, TypeError), ({"n_basis": True}, TypeError), ({"n_basis": 0}, ValueError),
    ({"max_iter": 0}, ValueError), ({"max_iter": -1}, ValueError),
    ({"n_init": 0}, ValueError), ({"n_init": 1.5}, TypeError),
    ({"random_state": 1.5}, TypeError), ({"random_state": -1}, ValueError),
    ({"random_state": True}, TypeError), ({"ridge": True}, TypeError),
    ({"ridge": NAN}, ValueError), ({"tol": NAN}, ValueError), ({"tol": -1.0}, ValueError),
    ({"reg_covar": "big"}, ValueError)])
def test_constructor_arguments_are_strict(kw, err):
    name = next(iter(kw))
    with pytest.raises(err, match=name):
        tp.InteractionProMP(**kw)


def test_integral_floats_are_still_accepted():
    m = tp.InteractionProMP(n_components=2.0, n_basis=8.0, n_init=np.int64(2), max_iter=5.0)
    assert (m.n_components, m.n_basis, m.n_init, m.max_iter) == (2, 8, 2, 5)


@pytest.mark.parametrize(("kw", "err"), [
    ({"lr": NAN}, ValueError), ({"lr": -1.0}, ValueError), ({"lr": 0.0}, ValueError),
    ({"n_iter": 2.5}, TypeError), ({"n_iter": -1}, ValueError), ({"n_basis": True}, TypeError),
    ({"n_basis": 0}, ValueError), ({"init_shift": NAN}, ValueError),
    ({"normalize": "no"}, TypeError)])
def test_align_smooth_arguments_are_strict(make_smooth_demos, kw, err):
    name = next(iter(kw))
    with pytest.raises(err, match=f"align: {name}"):
        tp.align(make_smooth_demos(3, 2), **kw)


@pytest.mark.parametrize("window", [-1, NAN, True])
def test_align_dtw_window_is_checked(make_smooth_demos, window):
    with pytest.raises((ValueError, TypeError), match="window"):
        tp.align(make_smooth_demos(3, 2), method="dtw", window=window)


def test_align_dtw_fractional_window_is_a_band(make_smooth_demos):
    trajs = make_smooth_demos(3, 2)
    _, w = tp.align(trajs, method="dtw", window=2.5)
    i = torch.arange(w[1].shape[0], dtype=torch.float64)
    diag = i * (trajs[1].shape[0] - 1) / (trajs[0].shape[0] - 1)
    assert float((w[1] - diag).abs().max()) <= 2.5 + 1e-9


@pytest.mark.parametrize("fraction", [-0.1, 1.0, 1.5, NAN, "0.2", True])
def test_val_fraction_outside_unit_interval(demos, fraction):
    with pytest.raises((ValueError, TypeError), match="val_fraction"):
        split_demos(demos, fraction, 0)


def test_val_fraction_holding_out_everything(demos):
    with pytest.raises(ValueError, match="holds out all"):
        split_demos(demos, 0.99, 0)
    train, val = split_demos(demos, 0.2, 0)
    assert (len(train), len(val)) == (8, 2)


# --------------------------------------------------------------------------- sample
def test_sample_accepts_an_int_seed(model):
    z = torch.linspace(0, 1, 5, dtype=torch.float64)
    a = model.sample(3, z, 0)
    b = model.sample(3, z, torch.Generator().manual_seed(0))
    assert a.shape == (3, 5, model.n_dofs) and torch.equal(a, b)
    assert not torch.equal(a, model.sample(3, z, 1))


@pytest.mark.parametrize(("n", "gen", "err"), [(2.5, None, TypeError), (0, None, ValueError),
                                               (-1, None, ValueError), (2, "x", TypeError),
                                               (2, -3, TypeError), (2, 1.5, TypeError)])
def test_sample_bad_arguments(model, n, gen, err):
    with pytest.raises(err, match="sample"):
        model.sample(n, torch.linspace(0, 1, 5), gen)


# --------------------------------------------------------------------------- *_init
def _init(K=2, d=24, w=None, m=None, c=None):
    return {"weights_init": np.full(K, 1.0 / K) if w is None else w,
            "means_init": np.zeros((K, d)) if m is None else m,
            "covariances_init": np.stack([np.eye(d)] * K) if c is None else c}


@pytest.mark.parametrize(("init", "match"), [
    (_init(m=np.zeros((2, 5))), r"means_init: expected shape \(2, 24\)"),
    (_init(c=np.stack([np.eye(5)] * 2)), r"covariances_init: expected shape \(2, 24, 24\)"),
    (_init(w=np.array([1.0])), r"weights_init: expected shape \(2,\)"),
    (_init(w=np.array([-0.5, 1.5])), "weights_init: mixture weights must be positive"),
    (_init(w=np.array([0.2, 0.2])), "weights_init: .*sum to 1"),
    (_init(c=np.stack([-np.eye(24)] * 2)), "covariances_init: component 0 is not positive"),
    (_init(m=np.full((2, 24), NAN)), "means_init: contains NaN")])
def test_bad_initial_parameters_are_named(demos, init, match):
    m = tp.InteractionProMP(2, 8, reg_covar=1e-2, obs_noise=1e-3, **init)
    with pytest.raises(ValueError, match=match):
        m.fit(demos)


def test_good_initial_parameters_fit(demos, model):
    init = {"weights_init": model.weights_.numpy(), "means_init": model.means_.numpy(),
            "covariances_init": model.covariances_.numpy()}
    m = tp.InteractionProMP(2, 8, reg_covar=1e-2, obs_noise=1e-3, **init).fit(demos)
    assert torch.allclose(m.means_, model.means_, atol=1e-6)


# --------------------------------------------------------------------------- state_dict
def test_load_state_dict_into_a_fresh_model(model, obs, tmp_path):
    sd = model.state_dict()
    torch.save(sd, tmp_path / "sd.pt")
    sd = torch.load(tmp_path / "sd.pt", weights_only=True)      # no pickled objects
    fresh = tp.InteractionProMP(n_components=2, n_basis=8)
    fresh.load_state_dict(sd)
    assert fresh.dof_names == model.dof_names and fresh.observed == model.observed
    assert fresh.n_iter_ == model.n_iter_ and fresh.lower_bound_ == model.lower_bound_
    assert torch.equal(fresh.condition(*obs).probs, model.condition(*obs).probs)
    out = torch.linspace(0, 1, 7, dtype=torch.float64)
    assert torch.equal(fresh.trajectory(out).std, model.trajectory(out).std)
    for k, t in model.state_dict().items():
        if k != "_extra_state":                  # the fresh model keeps its own config
            assert torch.equal(fresh.state_dict()[k], t), k


def test_load_state_dict_of_another_configuration_says_what_to_build(model):
    with pytest.raises(ValueError, match="n_components=2, this one has 3"):
        tp.InteractionProMP(n_components=3, n_basis=8).load_state_dict(model.state_dict())


def test_load_state_dict_checks_the_tensors(model):
    sd = model.state_dict()
    sd["weights_"] = torch.tensor([NAN, NAN], dtype=torch.float64)
    fresh = tp.InteractionProMP(n_components=2, n_basis=8)
    with pytest.raises(ValueError, match="weights_"):
        fresh.load_state_dict(sd)
    assert fresh.means_.numel() == 0                  # nothing was half-loaded


# --------------------------------------------------------------------------- saving
def test_orphan_temp_file_of_a_killed_save_is_swept(model, tmp_path):
    import subprocess
    import sys

    path = tmp_path / "m.pt"
    code = ("import sys, os, signal, torchpromp as tp\n"
            "from torchpromp.data import atomic_write\n"
            "def write(tmp):\n"
            "    open(tmp, 'wb').write(b'half')\n"
            "    os.kill(os.getpid(), signal.SIGKILL)\n"
            f"atomic_write({str(path)!r}, write)\n")
    subprocess.run([sys.executable, "-c", code], check=False, timeout=120)
    left = [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]
    assert len(left) == 1                            # the killed save left its temp file
    live = tmp_path / ".m.pt.live0.tmp"              # not ours to judge: kept until stale
    live.write_text("x")
    model.save(path)
    assert sorted(os.listdir(tmp_path)) == sorted([".m.pt.live0.tmp", "m.pt"])
    assert tp.InteractionProMP.load(path).n_iter_ == model.n_iter_


def test_temp_file_of_a_running_process_is_kept(tmp_path):
    seen = []

    def write(tmp):
        seen.append(tmp)
        # a concurrent save of this process must not sweep this file
        atomic_write(tmp_path / "f", lambda t: Path(t).write_text("inner"))
        assert os.path.exists(tmp)
        Path(tmp).write_text("outer")

    atomic_write(tmp_path / "f", write)
    assert (tmp_path / "f").read_text() == "outer"
    assert f"-{os.getpid()}." in os.path.basename(seen[0])


def test_disk_full_model_save_keeps_the_old_file(model, tmp_path, monkeypatch):
    import errno

    path = tmp_path / "m.pt"
    model.save(path)
    before = path.read_bytes()

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(OSError, match="disk full"):
        model.save(path)
    assert path.read_bytes() == before
    assert [p for p in os.listdir(tmp_path) if p.endswith(".tmp")] == []


# --------------------------------------------------------------------------- resources
@pytest.mark.parametrize("mode", ["map", "mixture"])
def test_chunked_trajectory_variance_equals_unchunked(model, mode):
    g = torch.Generator().manual_seed(0)
    B, n = 37, 4
    z = torch.rand(B, n, generator=g, dtype=torch.float64).sort(-1).values * 0.6
    v = torch.randn(B, n, 1, generator=g, dtype=torch.float64) * 0.3
    post = model.condition(z, v)
    out = torch.linspace(0, 1, 11, dtype=torch.float64)
    phi = model.basis(out)
    c = post.conditioned
    idx = torch.arange(model.n_dofs)
    D, N = model.n_dofs, model.n_basis
    full = posterior_trajectory_var(post.prior_covariances, c, phi, idx, D, N, max_bytes=2**40)
    for max_bytes in (1, 10_000, 50_000):
        part = posterior_trajectory_var(post.prior_covariances, c, phi, idx, D, N, max_bytes=max_bytes)
        assert part.shape == full.shape
        assert float((part - full).abs().max()) <= 1e-12 * float(full.abs().max())
    # per-query output phases too
    phis = model.basis(torch.rand(B, 6, generator=g, dtype=torch.float64))
    full = posterior_trajectory_var(post.prior_covariances, c, phis, idx, D, N, max_bytes=2**40)
    part = posterior_trajectory_var(post.prior_covariances, c, phis, idx, D, N, max_bytes=1)
    assert float((part - full).abs().max()) <= 1e-12 * float(full.abs().max())
    assert bool((post.trajectory(out, mode=mode).std >= 0).all())


@pytest.mark.slow
def test_std_of_ten_thousand_queries_stays_under_a_gigabyte():
    import subprocess
    import sys

    code = (
        "import resource, torch, warnings, torchpromp as tp\n"
        "warnings.simplefilter('ignore'); torch.set_num_threads(1)\n"
        "m = tp.InteractionProMP(3, 20, reg_covar=1e-2, obs_noise=1e-3, n_init=1)"
        ".fit(tp.sim.toolbox(seed=0))\n"
        "g = torch.Generator().manual_seed(0)\n"
        "z = torch.rand(10000, 5, generator=g, dtype=torch.float64).sort(-1).values * 0.5\n"
        "v = torch.randn(10000, 5, len(m.observed), generator=g, dtype=torch.float64) * 0.1\n"
        "post = m.condition(z, v); out = torch.linspace(0, 1, 100, dtype=torch.float64)\n"
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "s = post.trajectory(out).std\n"
        "print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False,
                         timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr
    extra_mb = float(res.stdout.strip().splitlines()[-1])
    assert extra_mb < 1024, f"std took {extra_mb:.0f} MB over the conditioning"
