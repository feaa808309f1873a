"""Core benchmarks: EM fit vs scikit-learn, one online update, batched queries.

Run: ``make bench`` or ``.venv/bin/python bench/bench_core.py [--quick]``. Prints Markdown
tables with ratios against the peers. Timings are medians of repeated runs on this machine.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import numpy as np
import torch

import torchpromp as tp
from torchpromp.core.em import fit_em


def timeit(fn, repeat=7, number=1, warmup=2):
    """Median seconds per call of ``fn`` over ``repeat`` timings, after ``warmup`` untimed
    calls (every implementation alike): the first calls of a process fill the allocator's
    heap and the caches (1,000 batched queries: 14-24 ms for the first 3-5 calls, then
    9-11 ms), which would otherwise decide the median of a short run."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            out = fn()
        ts.append((time.perf_counter() - t0) / number)
    return statistics.median(ts), out


def make_weights(M=48, d=200, K=3, seed=0):
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(K, d)) * 3
    A = rng.normal(size=(K, d, 8)) * 0.5
    X = np.concatenate([centers[k] + rng.normal(size=(M // K, 8)) @ A[k].T
                        + 0.05 * rng.normal(size=(M // K, d)) for k in range(K)])
    return X


def em_rows(ours, theirs, repeat):
    """Table rows of our EM against scikit-learn's at 1 and 2 torch threads."""
    for th in (1, 2):
        torch.set_num_threads(th)
        t_ours, r = timeit(ours, repeat)
        t_sk, g = timeit(theirs, repeat)
        print(f"| torchpromp fit_em | {th} | {t_ours * 1e3:.1f} | {float(r.lower_bound[0]):.6f} "
              f"| {t_sk / t_ours:.2f}x |")
        print(f"| sklearn GaussianMixture | {th} | {t_sk * 1e3:.1f} | {g.lower_bound_:.6f} "
              "| 1.00x |")


def bench_em(repeat):
    from sklearn.mixture import GaussianMixture

    X = make_weights()
    reg, tol, n_init = 1e-3, 1e-6, 5
    Xt = torch.tensor(X)

    def ours():
        return fit_em(Xt, 3, reg=reg, tol=tol, n_init=n_init, max_iter=200,
                      generator=torch.Generator().manual_seed(0))

    def theirs():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return GaussianMixture(3, covariance_type="full", reg_covar=reg, tol=tol,
                                   n_init=n_init, max_iter=200, random_state=0).fit(X)

    threads = torch.get_num_threads()
    print("\n(a) EM fit, 48 demos x 200-dim weights, K=3, n_init=5, float64\n")
    print("| impl | torch threads | median time [ms] | lower bound | ratio (sklearn / ours) |")
    print("|---|---|---|---|---|")
    em_rows(ours, theirs, repeat)
    torch.set_num_threads(threads)


def bench_em_many_iterations(repeat, iterations=50):
    """EM from the same initial parameters for both, a fixed number of iterations (tol=0):
    the per-iteration cost when a fit needs many (48 x 200, K=3, reg 1e-3)."""
    from sklearn.mixture import GaussianMixture

    X = make_weights()
    rng = np.random.default_rng(0)
    K, reg = 3, 1e-3
    w0 = np.full(K, 1.0 / K)
    m0 = X[rng.choice(len(X), K, replace=False)]
    c0 = np.stack([np.cov(X.T, bias=True) + 0.1 * np.eye(X.shape[1])] * K)
    init = tuple(torch.tensor(a) for a in (w0, m0, c0))
    Xt = torch.tensor(X)

    def ours():
        return fit_em(Xt, K, reg=reg, tol=0.0, max_iter=iterations, init=init)

    def theirs():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return GaussianMixture(K, covariance_type="full", reg_covar=reg, tol=0.0,
                                   max_iter=iterations, weights_init=w0, means_init=m0,
                                   precisions_init=np.linalg.inv(c0)).fit(X)

    print(f"\n(a3) EM, 48 demos x 200-dim weights, K=3, the same initial parameters, "
          f"{iterations} iterations (tol=0), float64\n")
    print("| impl | torch threads | median time [ms] | lower bound | ratio (sklearn / ours) |")
    print("|---|---|---|---|---|")
    threads = torch.get_num_threads()
    em_rows(ours, theirs, repeat)
    torch.set_num_threads(threads)


def bench_em_from_trajectories(repeat):
    """The issue's case: fit from trajectories (projection included), 48 demos x 200
    weights, K=3, n_init=3, reg_covar=1e-6 absolute (scaling="none"), a fixed obs_noise."""
    from sklearn.mixture import GaussianMixture

    _, demos = make_model(fit=False)
    print("\n(a2) EM fit from trajectories (projection included), 48 demos x 200 weights, "
          "K=3, n_init=3, reg_covar=1e-6 (scaling='none'), float64; to convergence "
          "(tol=1e-3), and 50 iterations per restart (tol=0)\n")
    print("| impl | torch threads | tol | median time [ms] | EM iterations | "
          "ratio (sklearn / ours) |")
    print("|---|---|---|---|---|---|")
    threads = torch.get_num_threads()
    for tol, max_iter in ((1e-3, 100), (0.0, 50)):
        kw = {"n_components": 3, "n_basis": 20, "n_init": 3, "reg_covar": 1e-6,
              "scaling": "none", "obs_noise": 1e-4, "tol": tol, "max_iter": max_iter,
              "random_state": 0}

        def ours(kw=kw):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return tp.InteractionProMP(**kw).fit(demos)

        def theirs(kw=kw, tol=tol, max_iter=max_iter):   # numpy ridge, then GaussianMixture
            mdl = tp.InteractionProMP(**kw)
            X = np.stack([_ridge_numpy(mdl, y, z) for y, z in zip(demos.trajectories,
                                                                   demos.phases())])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return GaussianMixture(3, covariance_type="full", reg_covar=1e-6, tol=tol,
                                       n_init=3, max_iter=max_iter, random_state=0).fit(X)

        for th in (1, 2):
            torch.set_num_threads(th)
            t_ours, m = timeit(ours, repeat)
            t_sk, g = timeit(theirs, repeat)
            print(f"| torchpromp fit | {th} | {tol:g} | {t_ours * 1e3:.1f} | {int(m.n_iter_)} | "
                  f"{t_sk / t_ours:.2f}x |")
            print(f"| numpy ridge + sklearn GaussianMixture | {th} | {tol:g} | "
                  f"{t_sk * 1e3:.1f} | {g.n_iter_} | 1.00x |")
    torch.set_num_threads(threads)


def _ridge_numpy(model, y, z):
    """Ridge projection of one demo (eq. 8) in numpy, the peer's preprocessing."""
    phi = model.basis_module(torch.as_tensor(z, dtype=torch.float64)).numpy()   # (T, N)
    y = y.numpy()
    c = y.mean(0)                     # the demo's mean per DoF (a normalized basis)
    A = phi.T @ phi / len(y) + model.ridge * np.eye(phi.shape[1])
    return (c[:, None] + np.linalg.solve(A, phi.T @ (y - c) / len(y)).T).reshape(-1)


def make_model(fit=True):
    rng = np.random.default_rng(1)
    trajs = []
    for task in range(3):
        for _ in range(16):
            T = 100
            t = np.linspace(0, 1, T)
            a = 1 + 0.1 * rng.normal(size=10)
            base = np.stack([np.sin((task + 1) * np.pi * t + j) * a[j] for j in range(10)], 1)
            trajs.append(base + 0.01 * rng.normal(size=(T, 10)))
    demos = tp.Demonstrations(trajs, observed=[0, 1, 2])
    if not fit:
        return None, demos
    return tp.InteractionProMP(n_components=3, n_basis=20).fit(demos), demos


def bench_online(repeat):
    from movement_primitives.promp import ProMP

    model, demos = make_model()
    y = demos.trajectories[0][30, :3].clone()
    z = float(demos.phases()[0][30])
    phase_out = torch.linspace(0, 1, 100)
    robot = model.inferred

    def ours():
        post = model.condition(torch.tensor([z]), y[None])
        return post.probs, post.trajectory(phase_out, robot).mean

    noise = model.obs_noise_[:3].clone()

    def general():
        # the same call with the noise given explicitly: the general torch path (the
        # one-observation kernel takes only the default noise)
        post = model.condition(torch.tensor([z]), y[None], noise=noise)
        return post.probs, post.trajectory(phase_out, robot).mean

    fast = tp.OnlineConditioner(model, dofs=model.observed, out_dofs=robot, phase_out=phase_out)

    # a controller thread: one intra-op thread (tiny ops; extra threads only add sync cost)
    threads = torch.get_num_threads()
    stream_z = demos.phases()[1]
    stream_y = demos.trajectories[1][:, :3]

    def stream_median():
        fast_times = []
        for _ in range(repeat):
            fast.reset()
            for i in range(0, 100, 2):
                t0 = time.perf_counter()
                fast.update(float(stream_z[i]), stream_y[i])
                fast_times.append(time.perf_counter() - t0)
        return statistics.median(fast_times)

    torch.set_num_threads(2)
    t_fast2 = stream_median()
    t_ours2, _ = timeit(ours, max(repeat * 50, 200))
    torch.set_num_threads(1)
    t_fast = stream_median()
    fast.reset()
    p_fast, m_fast = fast.update(z, y)

    # plain numpy version of the same math (K components, H gathered, Cholesky solves)
    mu = model.means_.numpy()
    S = model.covariances_.numpy()
    logw = np.log(model.weights_.numpy())
    noise = model.obs_noise_.numpy()[:3]
    N, D = model.n_basis, model.n_dofs
    c = model.basis_module.centers.numpy()
    h = model.basis_module.width
    zo = phase_out.numpy()
    Po = np.exp(-(zo[:, None] - c) ** 2 / (2 * h))
    Po /= Po.sum(1, keepdims=True)

    def numpy_version():
        psi = np.exp(-(z - c) ** 2 / (2 * h))
        psi /= psi.sum()
        idx = np.concatenate([np.arange(d * N, (d + 1) * N) for d in range(3)])
        lls, means = [], []
        for k in range(3):
            Hs = np.stack([psi @ S[k, d * N:(d + 1) * N] for d in range(3)])      # (3, d)
            Sy = np.stack([Hs[:, d * N:(d + 1) * N] @ psi for d in range(3)], 1) + np.diag(noise)
            L = np.linalg.cholesky(Sy)
            r = y.numpy() - np.array([psi @ mu[k, d * N:(d + 1) * N] for d in range(3)])
            zz = np.linalg.solve(L, r)
            V = np.linalg.solve(L, Hs)
            lls.append(-0.5 * (zz @ zz + 2 * np.log(np.diag(L)).sum() + 3 * np.log(2 * np.pi)))
            means.append(mu[k] + V.T @ zz)
        del idx
        lls = np.array(lls) + logw
        p = np.exp(lls - lls.max())
        p /= p.sum()
        C = int(p.argmax())
        w = means[C].reshape(D, N)[robot]
        return p, Po @ w.T

    P1 = ProMP(n_dims=D, n_weights_per_dim=N)
    P1.from_weight_distribution(mu[0].copy(), S[0].copy())

    t_out = phase_out.numpy()

    def mp_version():
        # movement_primitives conditions on all DoFs of one Gaussian (one component, no
        # recognition), then evaluates the mean trajectory at the 100 output phases
        c = P1.condition_position(np.zeros(D), y_cov=np.eye(D) * 1e-4, t=z, t_max=1.0)
        return c.mean_trajectory(t_out)

    n = max(repeat * 50, 200)
    t_ours, (p_ours, m_ours) = timeit(ours, n)
    t_gen, (p_gen, m_gen) = timeit(general, n)
    t_np, (p_np, m_np) = timeit(numpy_version, n)
    t_mp, _ = timeit(mp_version, n)
    torch.set_num_threads(threads)
    assert np.allclose(p_ours.numpy(), p_np, atol=1e-8), (p_ours, p_np)
    assert np.allclose(m_ours.numpy(), m_np, atol=1e-8)
    assert np.allclose(m_gen.numpy(), m_ours.numpy(), atol=1e-10)
    assert np.allclose(p_gen.numpy(), p_ours.numpy(), atol=1e-10)
    assert np.allclose(m_fast.numpy(), m_np, atol=1e-8)
    assert np.allclose(p_fast.numpy(), p_np, atol=1e-8)
    print("\n(b) one online update: a 3-D human observation, recognition over K=3, robot mean "
          "at 100 phases (D=10, N=20: 200-dim weights)\n")
    print("(torch with 1 intra-op thread, as a controller thread would run it)\n")
    print("| impl | median [us] | ratio (impl / OnlineConditioner) |")
    print("|---|---|---|")
    for name, t in (("torchpromp OnlineConditioner.update", t_fast),
                    ("torchpromp OnlineConditioner.update, 2 torch threads", t_fast2),
                    ("torchpromp model.condition + trajectory", t_ours),
                    ("torchpromp model.condition + trajectory, 2 torch threads", t_ours2),
                    (("torchpromp model.condition(..., noise=) + trajectory (the general "
                      "torch path)"), t_gen),
                    ("plain numpy, same math (K=3)", t_np),
                    (("movement_primitives condition_position + mean_trajectory "
                      "(1 Gaussian, no recognition)"), t_mp)):
        print(f"| {name} | {t * 1e6:.0f} | {t / t_fast:.2f}x |")


def bench_batched(repeat):
    model, demos = make_model()
    B = 1000
    g = torch.Generator().manual_seed(0)
    idx = torch.randint(0, len(demos), (B,), generator=g)
    steps = torch.randint(0, 100, (B, 5), generator=g).sort(-1).values
    z = torch.stack([demos.phases()[int(i)][s] for i, s in zip(idx, steps)])
    y = torch.stack([demos.trajectories[int(i)][s][:, :3] for i, s in zip(idx, steps)])
    phase_out = torch.linspace(0, 1, 100)

    def ours():
        post = model.condition(z, y)
        return post.trajectory(phase_out, model.inferred).mean

    print(f"\n(c) {B} independent queries (5 observations of 3 DoFs each), recognition + robot "
          "mean at 100 phases, one batched call\n")
    print("| impl | torch threads | time per call [ms] | queries/s |")
    print("|---|---|---|---|")
    threads = torch.get_num_threads()
    for th in (1, 2):
        torch.set_num_threads(th)
        t, _ = timeit(ours, repeat)
        print(f"| torchpromp batched condition | {th} | {t * 1e3:.1f} | {B / t:,.0f} |")
    torch.set_num_threads(threads)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    rep = 3 if a.quick else 7
    print(f"torch {torch.__version__}; each table at 1 and 2 intra-op threads")
    bench_em(rep)
    bench_em_many_iterations(rep)
    bench_em_from_trajectories(rep)
    bench_online(rep)
    bench_batched(rep)
