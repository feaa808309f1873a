"""Regressions of the audit of numeric types, autograd, devices and batch shapes
(docs/notes/reliability.md, fifth audit)."""

import pytest
import torch

import torchpromp as tp


@pytest.fixture(scope="module")
def toolbox():
    demos = tp.sim.toolbox(seed=0)
    return demos, tp.InteractionProMP(n_components=3).fit(demos)


def test_float32_small_noise_message_names_the_dtype(toolbox):
    demos, model = toolbox
    m32 = type(model)(n_components=3).fit(demos).to(torch.float32)
    z = demos.phases()[0][:60:2]
    y = demos.trajectories[0][:60:2, :3]
    with pytest.raises(ValueError, match=r"zero noise \(variance <= .*torch\.float32 epsilon"
                                         r".*use float64 for noise this small"):
        m32.condition(z, y, noise=1e-12)
    with pytest.raises(ValueError, match="numerically dependent"):
        model.condition(torch.linspace(0, 0.02, 15, dtype=torch.float64),
                        torch.zeros(15, 3, dtype=torch.float64), noise=0.0)


def test_inference_mode_works_and_leaves_autograd_intact(toolbox):
    demos, model = toolbox
    z, y = demos.phases()[1][:40], demos.trajectories[1][:40, :3]
    ref = model.condition(z, y).trajectory(torch.linspace(0, 1, 30, dtype=torch.float64))
    fresh = torch.linspace(0, 1, 30, dtype=torch.float64)
    with torch.inference_mode():
        post = model.condition(z.clone(), y.clone())
        out = post.trajectory(fresh)
        assert torch.equal(out.mean, ref.mean)
        model.condition(z[:1].clone(), y[:1].clone())
        model.trajectory(torch.linspace(0, 1, 17, dtype=torch.float64))
        tp.estimate_phase(model, demos.times[1][:10].clone(), y[:10].clone())
        tp.InteractionProMP(n_components=2).fit(demos)
    # afterwards, gradients flow through the same (cached) inputs
    v = y.clone().requires_grad_(True)
    model.condition(z, v).trajectory(fresh).mean.sum().backward()
    assert v.grad is not None and bool(torch.isfinite(v.grad).all())


def test_gradients_through_every_band_and_twice_through_cached_phases(toolbox):
    demos, model = toolbox
    z, y = demos.phases()[2][:40], demos.trajectories[2][:40, :3]
    po = torch.linspace(0, 1, 25, dtype=torch.float64, requires_grad=True)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")            # no "requires_grad ... to a scalar"
        for _ in range(2):                        # the second call must not reuse a graph
            zz = z.clone().requires_grad_(True)
            v = y.clone().requires_grad_(True)
            for mode in ("map", "mixture"):
                t = model.condition(zz, v).trajectory(po, mode=mode)
                (t.mean.sum() + t.std.sum()).backward()
            assert v.grad is not None and zz.grad is not None
            model.trajectory(po).mean.sum().backward()
            one = zz[:1].detach().clone().requires_grad_(True)
            model.condition(one, v[:1]).trajectory(po).mean.sum().backward()
            assert one.grad is not None and float(one.grad.abs().sum()) > 0


def test_mixture_std_gradient_matches_finite_differences(toolbox):
    demos, model = toolbox
    z, y = demos.phases()[0][:30], demos.trajectories[0][:30, :3]
    po = torch.linspace(0, 1, 20, dtype=torch.float64)
    noise = torch.tensor(3e-4, dtype=torch.float64, requires_grad=True)

    def f(nz):
        return model.condition(z, y, noise=nz).trajectory(po, mode="mixture").std.sum()

    f(noise).backward()
    h = 1e-7
    fd = (f(torch.tensor(3e-4 + h, dtype=torch.float64))
          - f(torch.tensor(3e-4 - h, dtype=torch.float64))) / (2 * h)
    assert float(noise.grad) == pytest.approx(float(fd), rel=1e-4, abs=1e-6)


def test_float32_fit_numbers_components_like_float64():
    train = tp.sim.two_agent(seed=0, split="train")
    m64 = tp.InteractionProMP(n_components=4, random_state=0).fit(train)
    m32 = tp.InteractionProMP(n_components=4, random_state=0, dtype=torch.float32).fit(train)
    rel = (m64.means_.float() - m32.means_).abs().max() / m64.means_.abs().max()
    assert float(rel) < 1e-5                      # the same components, in the same order


@pytest.mark.parametrize("call, match", [
    (lambda m, z, y: m.condition(z.expand(3, -1), y.expand(5, -1, -1)),
     r"do not broadcast.*phase \(3,\), values \(5,\)"),
    (lambda m, z, y: m.condition(z.expand(4, -1), y.expand(4, -1, -1),
                                 noise=1e-4 * torch.eye(30, dtype=torch.float64).expand(2, 30, 30)),
     r"values noise \(2,\)"),
    (lambda m, z, y: m.condition(z.expand(4, -1), y.expand(4, -1, -1)).condition(
        z.expand(3, -1), y.expand(3, -1, -1)), r"query batch shape \(4,\)"),
    (lambda m, z, y: m.trajectory(torch.linspace(0, 1, 9, dtype=torch.float64).expand(2, -1)),
     r"trajectory: phase_out must be one \(T,\)"),
    (lambda m, z, y: m.sample(2, torch.linspace(0, 1, 9, dtype=torch.float64).expand(2, -1)),
     r"sample: phase_out must be one \(T,\)"),
    (lambda m, z, y: m.condition(z.expand(0, -1), y.expand(0, -1, -1)),
     r"empty batch of queries"),
])
def test_batch_shape_mistakes_name_the_arguments(toolbox, call, match):
    demos, model = toolbox
    z, y = demos.phases()[0][:10], demos.trajectories[0][:10, :3]
    with pytest.raises(ValueError, match=match):
        call(model, z, y)


@pytest.mark.parametrize("call", [
    lambda m, z, y: m.condition(z, y > 0),
    lambda m, z, y: m.condition(z > 0.5, y),
    lambda m, z, y: m.condition(z, y.to(torch.complex128)),
    lambda m, z, y: m.condition(z, (y > 0).numpy()),
    lambda m, z, y: m.condition(z.tolist(), (y > 0).tolist()),
    lambda m, z, y: tp.OnlineConditioner(m).update(0.1, y[0] > 0),
    lambda m, z, y: tp.OnlineConditioner(m).update(True, y[0]),
    lambda m, z, y: tp.estimate_phase(m, torch.arange(10.0) / 50, y > 0),
])
def test_boolean_and_complex_values_are_refused(toolbox, call):
    demos, model = toolbox
    z, y = demos.phases()[0][:10], demos.trajectories[0][:10, :3]
    with pytest.raises(TypeError, match="boolean|complex|real numbers|phase must be"):
        call(model, z, y)


def test_half_precision_is_refused_before_anything_changes(toolbox):
    demos, _ = toolbox
    model = tp.InteractionProMP(n_components=2).fit(demos)
    before = model.means_.clone()
    for convert in (lambda: model.half(), lambda: model.to(torch.bfloat16)):
        with pytest.raises(TypeError, match="float64 or float32"):
            convert()
    assert model.means_.dtype == torch.float64 and torch.equal(model.means_, before)
    assert model.to(torch.float32).dtype == torch.float32


def test_posterior_covariances_larger_than_memory_are_refused(toolbox, monkeypatch):
    demos, model = toolbox
    from torchpromp.core import memory
    post = model.condition(demos.phases()[0][:10], demos.trajectories[0][:10, :3])
    assert post.covariances.shape[-1] == model.means_.shape[-1]
    monkeypatch.setattr(memory, "physical_memory", lambda: 1e5)
    with pytest.raises(MemoryError, match="Posterior.covariances.*trajectory\\(\\).std"):
        _ = post.covariances


def test_gradients_through_the_model_parameters_twice_and_deepcopy(toolbox):
    """The prior-block cache never keeps a graph: backward twice through means_, a
    gradient after the cache was filled without grad, deepcopy afterwards."""
    import copy

    demos, _ = toolbox
    model = tp.InteractionProMP(n_components=3).fit(demos)
    z, y = demos.phases()[0][:20], demos.trajectories[0][:20, :3]
    po = torch.linspace(0, 1, 15, dtype=torch.float64)
    model.condition(z, y).trajectory(po)                 # fills the cache without grad
    model.means_.requires_grad_(True)
    try:
        grads = []
        for _ in range(2):
            model.means_.grad = None
            model.condition(z, y).trajectory(po).mean.sum().backward()
            grads.append(model.means_.grad.clone())
        assert float(grads[0].abs().sum()) > 0
        torch.testing.assert_close(grads[0], grads[1])
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("error")           # no "requires_grad ... to a scalar"
            zz, yy = demos.phases()[0], demos.trajectories[0][:, :3]    # long: compressed
            model.covariances_.requires_grad_(True)
            model.condition(zz, yy).trajectory(po).mean.sum().backward()
            model.covariances_.requires_grad_(False)
        copy.deepcopy(model)
    finally:
        model.means_.requires_grad_(False)
    assert torch.equal(model.condition(z, y).trajectory(po).mean,
                       copy.deepcopy(model).condition(z, y).trajectory(po).mean)


def test_complex_conversion_is_refused(toolbox):
    import warnings

    _, model = toolbox
    with warnings.catch_warnings(), pytest.raises(TypeError, match="float64 or float32"):
        warnings.simplefilter("ignore", UserWarning)     # torch's "complex modules" note
        model.to(torch.complex64)
    assert model.dtype == torch.float64


def test_labels_of_another_shape_and_robot_of_other_joints(tmp_path):
    from torchpromp.pipeline.report import evaluate_model

    demos = tp.sim.toolbox(seed=0)
    with pytest.raises(ValueError, match=r"one label per demo, shape \(48,\)"):
        tp.InteractionProMP(n_components=3).fit(demos, labels=demos.labels.reshape(6, 8))
    two = tp.sim.two_agent(seed=0)
    model = tp.InteractionProMP(n_components=4, n_basis=6).fit(two)
    with pytest.raises(ValueError, match="has 7 joints but the model infers 12 DoFs"):
        evaluate_model(model, two[[0]], evaluations=["reconstruction"], robot="kuka_lwr4",
                       out_dir=tmp_path, fractions=(1.0,))


def test_posterior_trajectory_broadcasts_one_row_of_output_phases(toolbox):
    demos, model = toolbox
    z = torch.stack([d[:12] for d in demos.phases()[:3]])
    y = torch.stack([d[:12, :3] for d in demos.trajectories[:3]])
    post = model.condition(z, y)
    po = torch.linspace(0, 1, 20, dtype=torch.float64)
    one = post.trajectory(po[None])                       # (1, T) for a batch of 3
    ref = post.trajectory(po.expand(3, -1).clone())
    torch.testing.assert_close(one.mean, ref.mean)
    torch.testing.assert_close(one.std, ref.std)
    with pytest.raises(ValueError, match=r"must equal \(or broadcast to\)"):
        post.trajectory(po.expand(2, -1))


META_CASES = {
    "update: value": lambda m, d, v, t: tp.OnlineConditioner(m).update(0.3, v.to("meta")),
    "update: time": lambda m, d, v, t: tp.PhaseEstimatingOnlineConditioner(m).update(
        torch.tensor(0.1, device="meta"), v),
    "phase": lambda m, d, v, t: m.condition(torch.tensor([0.3, 0.4], device="meta"),
                                            torch.stack([v, v])),
    "values noise": lambda m, d, v, t: m.condition(0.3, v,
                                                   noise=torch.tensor(1e-3, device="meta")),
    "phase_out": lambda m, d, v, t: m.trajectory(torch.linspace(0, 1, 5, device="meta")),
    "times": lambda m, d, v, t: tp.estimate_phase(m, t.to("meta"), d.trajectories[0][:10, :3]),
    "demo 0": lambda m, d, v, t: m.project(d.trajectories[0].to("meta")),
    "demo 0 times": lambda m, d, v, t: tp.Demonstrations([d.trajectories[0]],
                                                         times=[d.times[0].to("meta")]),
    "offsets": lambda m, d, v, t: tp.estimate_phase(m, t, d.trajectories[0][:10, :3],
                                                    offsets=torch.zeros(3, device="meta")),
    "speed_factors": lambda m, d, v, t: tp.PhaseEstimatingOnlineConditioner(
        m, speed_factors=torch.ones(3, device="meta")),
    "duration": lambda m, d, v, t: m.condition(
        torch.tensor([0.3]), v[None], velocities=v[None],
        duration=torch.tensor(2.0, device="meta")),
}


@pytest.mark.parametrize("what", sorted(META_CASES))
def test_meta_tensors_are_refused_by_name(toolbox, what):
    """A tensor on the meta device (shapes only) is a TypeError naming the argument, not a
    bare NotImplementedError / RuntimeError from deep inside."""
    demos, model = toolbox
    v, t = demos.trajectories[0][5, :3], demos.times[0][:10]
    with pytest.raises(TypeError, match=rf"^{what}: a tensor on the meta device holds no "
                                        r"values"):
        META_CASES[what](model, demos, v, t)


def test_moving_the_model_to_meta_is_refused_and_changes_nothing(toolbox):
    demos, model = toolbox
    before = model.means_.clone()
    with pytest.raises(TypeError, match=r"meta device holds none"):
        model.to("meta")
    assert model.device.type == "cpu" and torch.equal(model.means_, before)
    assert model.condition(0.3, demos.trajectories[0][5, :3]).probs.device.type == "cpu"
