"""One fitted model shared by 8 threads gives exactly the serial results."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import pytest
import torch

import torchpromp as tp

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def model(one_thread, make_two_task_demos):
    return tp.InteractionProMP(n_components=2, n_basis=8, reg_covar=1e-2, obs_noise=1e-3,
                               n_init=1).fit(make_two_task_demos(seed=2))


def _work(model, seed):
    g = torch.Generator().manual_seed(seed)
    z = torch.rand(4, 6, generator=g, dtype=torch.float64).sort(-1).values * 0.7
    v = torch.randn(4, 6, 1, generator=g, dtype=torch.float64) * 0.5
    out = torch.linspace(0, 1, 15, dtype=torch.float64)
    post = model.condition(z, v)
    d = post.trajectory(out, mode="mixture")
    rec = post.condition(z[:, :2] + 0.1, v[:, :2])
    return (post.probs, post.log_likelihood, d.mean, d.std, rec.probs,
            model.predict(z, v, out), model.trajectory(out).std, model.sample(3, out, seed),
            model.basis(out))


def test_eight_threads_equal_serial(model):
    seeds = list(range(32))
    serial = [_work(model, s) for s in seeds]
    with ThreadPoolExecutor(max_workers=8) as pool:
        threaded = list(pool.map(lambda s: _work(model, s), seeds))
    for a, b in zip(serial, threaded):
        for x, y in zip(a, b):
            assert torch.equal(x, y)


def test_concurrent_saves_of_one_file_stay_loadable(model, tmp_path):
    path = tmp_path / "m.pt"
    with ThreadPoolExecutor(max_workers=8) as pool:
        list(pool.map(lambda _: model.save(path), range(16)))
    back = tp.InteractionProMP.load(path)
    assert torch.equal(back.means_, model.means_)
    assert [p.name for p in tmp_path.iterdir()] == ["m.pt"]
