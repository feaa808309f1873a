"""OnlineConditioner: streaming updates equal the batch conditioning of the full model."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import torchpromp as tp

F64 = torch.float64


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(7)
    trajs = []
    for task in range(3):
        for _ in range(10):
            T = int(rng.integers(60, 90))
            t = np.linspace(0, 1, T)
            a = 1 + 0.1 * rng.normal(size=5)
            h = np.stack([np.sin((task + 1) * np.pi * t) * a[0], np.cos(np.pi * t + task) * a[1]], 1)
            r = np.stack([a[2] * t ** (task + 1), -a[3] * t, a[4] * np.sin(2 * np.pi * t + task)], 1)
            trajs.append(np.concatenate([h, r], 1) + 0.01 * rng.normal(size=(T, 5)))
    demos = tp.Demonstrations(trajs, observed=[0, 1], dof_names=["hx", "hy", "r1", "r2", "r3"])
    return tp.InteractionProMP(n_components=3, n_basis=10).fit(demos), demos


def test_stream_equals_batch_conditioning(fitted):
    model, demos = fitted
    z, y = demos.phases()[4], demos.trajectories[4][:, :2]
    phase_out = torch.linspace(0, 1, 30, dtype=F64)
    online = tp.OnlineConditioner(model, phase_out=phase_out)
    steps = [2, 9, 15, 31, 40]
    for i in steps:
        probs, mean = online.update(float(z[i]), y[i])
    post = model.condition(z[steps], y[steps])
    torch.testing.assert_close(online.log_likelihood, post.log_likelihood, rtol=1e-10, atol=1e-8)
    torch.testing.assert_close(probs, post.probs, rtol=1e-10, atol=1e-12)
    assert online.component == int(post.component)
    ref = post.trajectory(phase_out, dofs=model.inferred)
    torch.testing.assert_close(mean, ref.mean, rtol=1e-10, atol=1e-10)
    # all components' means, against the full posterior weight means
    phi = model.basis(phase_out)
    full = torch.einsum("tn,kqn->ktq", phi,
                        post.means.reshape(3, 5, 10)[:, model.inferred])
    torch.testing.assert_close(online.mean, full, rtol=1e-10, atol=1e-10)


def test_missing_entries_are_skipped_exactly(fitted):
    """NaN entries (an occluded marker) condition on the other DoFs only, equal to the
    batch conditioning with the same NaN; an all-NaN step changes nothing."""
    model, demos = fitted
    z, y = demos.phases()[7], demos.trajectories[7][:, :2].clone()
    steps = [3, 11, 20, 33, 47]
    y[11, 0] = y[33, 1] = float("nan")
    phase_out = torch.linspace(0, 1, 30, dtype=F64)
    online = tp.OnlineConditioner(model, phase_out=phase_out)
    for i in steps:
        probs, mean = online.update(float(z[i]), y[i])
    post = model.condition(z[steps], y[steps])
    torch.testing.assert_close(online.log_likelihood, post.log_likelihood, rtol=1e-10, atol=1e-8)
    torch.testing.assert_close(probs, post.probs, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(mean, post.trajectory(phase_out, dofs=model.inferred).mean,
                               rtol=1e-10, atol=1e-10)
    before = (online.log_likelihood.clone(), online.mean.clone())
    online.update(0.6, torch.full((2,), float("nan"), dtype=F64))
    torch.testing.assert_close(online.log_likelihood, before[0], rtol=0, atol=0)
    torch.testing.assert_close(online.mean, before[1], rtol=0, atol=0)


def test_reset_returns_to_prior(fitted):
    model, demos = fitted
    online = tp.OnlineConditioner(model)
    online.update(0.5, demos.trajectories[0][40, :2])
    online.reset()
    torch.testing.assert_close(online.probs, model.weights_)
    prior = model.trajectory(torch.linspace(0, 1, 100, dtype=F64), dofs=model.inferred).mean
    torch.testing.assert_close(online.mean, prior, rtol=1e-10, atol=1e-10)


def test_bad_input_leaves_state_unchanged(fitted):
    model, demos = fitted
    online = tp.OnlineConditioner(model)
    online.update(0.2, demos.trajectories[0][10, :2])
    before = (online.log_likelihood.clone(), online.mean.clone())
    with pytest.raises(ValueError, match="phase must be in"):
        online.update(1.5, demos.trajectories[0][10, :2])
    with pytest.raises(ValueError, match="finite or NaN"):
        online.update(0.3, torch.tensor([float("inf"), 0.0], dtype=F64))
    torch.testing.assert_close(online.log_likelihood, before[0])
    torch.testing.assert_close(online.mean, before[1])


def test_dofs_by_name_and_custom_noise(fitted):
    model, demos = fitted
    online = tp.OnlineConditioner(model, dofs=["hy"], out_dofs=["r2"], noise=1e-3)
    z, y = demos.phases()[3], demos.trajectories[3]
    for i in (5, 20):
        probs, mean = online.update(float(z[i]), y[i, 1:2])
    post = model.condition(z[[5, 20]], y[[5, 20]][:, 1:2], dofs=["hy"], noise=1e-3)
    torch.testing.assert_close(probs, post.probs, rtol=1e-10, atol=1e-12)
    assert mean.shape == (100, 1)


def test_value_forms_and_returned_arrays_are_fresh(fitted):
    """The value as a float64 tensor, a (1, P) row, a list, a float32 tensor or a tensor
    requiring grad gives the same update; returned means are C-ordered, new each time, and
    unaffected by later updates; a bad value still names the expected shape or finiteness."""
    model, demos = fitted
    z, y = float(demos.phases()[2][20]), demos.trajectories[2][20, :2]
    ref = tp.OnlineConditioner(model)
    p0, m0 = ref.update(z, y)
    assert m0.is_contiguous() and ref.mean.is_contiguous()
    keep = m0.clone()
    ref.update(0.6, demos.trajectories[2][50, :2])
    torch.testing.assert_close(m0, keep, rtol=0, atol=0)
    for v in (y[None], y.tolist(), y.numpy(), y.float(), y.clone().requires_grad_(True)):
        online = tp.OnlineConditioner(model)
        p, m = online.update(z, v)
        tol = 1e-5 if isinstance(v, torch.Tensor) and v.dtype == torch.float32 else 1e-12
        torch.testing.assert_close(p, p0, rtol=tol, atol=tol)
        torch.testing.assert_close(m, m0, rtol=tol, atol=tol)
    online = tp.OnlineConditioner(model)
    with pytest.raises(ValueError, match=r"value must have shape \(2,\)"):
        online.update(z, y[None, None])
    for bad in ([float("inf"), 0.0], [float("-inf"), float("inf")]):
        with pytest.raises(ValueError, match="value must be finite or NaN"):
            online.update(z, bad)
    torch.testing.assert_close(online.probs, model.weights_)


def test_kernels_compiled_once_for_every_value_form(fitted):
    """The compiled step is specialized once (at construction): strided, (1, P), list,
    float32, reversed and read-only values reach it as contiguous writable float64, so no
    update of a stream stalls on a new compilation."""
    from torchpromp.core import online_kernels

    model, demos = fitted
    online = tp.OnlineConditioner(model)
    kernels = (online_kernels.innovation, online_kernels.commit, online_kernels.output_mean)
    before = [len(k.signatures) for k in kernels]
    assert all(n >= 1 for n in before)
    tr = demos.trajectories[3]
    wide = torch.stack([tr[:, 0], torch.zeros(len(tr)), tr[:, 1]], 1)     # stride-2 rows
    frozen = tr[16, :2].numpy().copy()
    frozen.setflags(write=False)                                         # read-only
    values = [tr[4, :2], wide[6, ::2], tr[8:9, :2], tr[10, :2].tolist(), tr[12, :2].float(),
              tr[14, :2].numpy()[::-1].copy()[::-1], frozen]
    for i, v in enumerate(values):
        online.update(0.1 + 0.05 * i, v)
    _ = online.mean
    assert [len(k.signatures) for k in kernels] == before


def test_import_does_not_load_numba():
    """numba (the compiled streaming step) is imported by the first conditioner, not by
    ``import torchpromp``."""
    import subprocess
    import sys

    code = ("import sys, torchpromp; assert 'numba' not in sys.modules, 'numba at import'; "
            "print('ok')")
    out = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]
