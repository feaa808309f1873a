"""Scaling benchmarks: EM fit time and peak memory vs demos M and weight dims D*N (with
scikit-learn in the same run), batched query throughput vs batch size, ragged projection.

Run: ``make bench`` or ``.venv/bin/python bench/bench_scale.py [--quick] [--max-m 48000]``.
Every measurement of time and peak memory runs in a fresh subprocess (peak RSS above the
process after imports and data generation), EM with the same initial parameters for both
implementations and a fixed number of iterations (``tol=0``), so the work is equal.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import threading
import time
import warnings

import numpy as np
import torch

ITERS = 10


def rss_mb() -> float:
    """Current resident set size of this process [MB] (Linux ``/proc/self/statm``)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2 ** 20


class PeakMemory:
    """Peak RSS above the RSS at entry [MB], sampled every millisecond by a thread."""

    def __enter__(self):
        self.base = self.peak = rss_mb()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self):
        while not self._stop.wait(0.001):
            self.peak = max(self.peak, rss_mb())

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, rss_mb())
        self.mb = self.peak - self.base


def make_weights(M: int, d: int, K: int = 3, seed: int = 0) -> np.ndarray:
    """M weight vectors of K well-separated low-rank Gaussian clusters in d dims."""
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(K, d)) * 3
    A = rng.normal(size=(K, d, 8)) * 0.5
    lab = np.arange(M) % K
    coef = rng.normal(size=(M, 8))
    X = centers[lab] + 0.05 * rng.normal(size=(M, d))
    for k in range(K):
        X[lab == k] += coef[lab == k] @ A[k].T
    return X


def initial(X: np.ndarray, K: int, reg: float):
    """Shared initial parameters: one M-step from labels i mod K."""
    lab = np.arange(X.shape[0]) % K
    w = np.bincount(lab, minlength=K) / X.shape[0]
    m = np.stack([X[lab == k].mean(0) for k in range(K)])
    c = np.stack([np.cov(X[lab == k].T, bias=True) + reg * np.eye(X.shape[1])
                  for k in range(K)])
    return w, m, c


def one_em(M: int, d: int, impl: str, threads: int) -> dict:
    """Fit ITERS EM iterations; returns time [s] and peak memory above baseline [MB]."""
    torch.set_num_threads(threads)
    K, reg = 3, 1e-3
    X = make_weights(M, d, K)
    w, m, c = initial(X, K, reg)
    t0 = time.perf_counter()
    with PeakMemory() as mem:
        lb = _fit(X, K, reg, w, m, c, impl)
    return {"time": time.perf_counter() - t0, "mem": mem.mb, "lb": lb}


def _fit(X, K, reg, w, m, c, impl):
    if impl == "ours":
        from torchpromp.core.em import fit_em

        res = fit_em(torch.from_numpy(X), K, reg=reg, max_iter=ITERS, tol=0.0,
                     init=tuple(torch.from_numpy(a) for a in (w, m, c)))
        lb = float(res.lower_bound[0])
    else:
        from sklearn.mixture import GaussianMixture

        prec = np.linalg.inv(c)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            g = GaussianMixture(K, covariance_type="full", reg_covar=reg, max_iter=ITERS,
                                tol=0.0, weights_init=w, means_init=m,
                                precisions_init=prec).fit(X)
        lb = float(g.lower_bound_)
    return lb


def one_projection(long_len: int) -> dict:
    """Project 47 demos of ~150 samples and one of ``long_len`` samples (D=10, N=20)."""
    import torchpromp as tp

    rng = np.random.default_rng(0)
    lens = [150 + int(rng.integers(-10, 10)) for _ in range(47)] + [long_len]
    trajs = [torch.from_numpy(rng.normal(size=(T, 10))) for T in lens]
    model = tp.InteractionProMP(n_components=1, n_basis=20)
    t0 = time.perf_counter()
    with PeakMemory() as mem:
        model.project(trajs)
    return {"time": time.perf_counter() - t0, "mem": mem.mb,
            "data_mb": sum(t.numel() for t in trajs) * 8 / 2 ** 20}


def one_default_fit(M: int, D: int, K: int) -> dict:
    """The default fit (``"auto"`` selection) of M demos of D DoFs (the last 7 inferred, 20
    basis functions each): time [s] and peak memory above baseline [MB]."""
    import torchpromp as tp

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    trajs, times = [], []
    for j in range(M):
        t = np.linspace(0, 2, int(rng.integers(150, 250)))
        trajs.append(np.sin(np.outer(t, np.arange(1, D + 1)) * 0.7 + j % K)
                     + 0.05 * rng.normal(size=(t.size, D)))
        times.append(t)
    demos = tp.Demonstrations(trajs, times=times, observed=list(range(D - 7)))
    t0 = time.perf_counter()
    with PeakMemory() as mem:
        tp.InteractionProMP(n_components=K).fit(demos)
    return {"time": time.perf_counter() - t0, "mem": mem.mb}


def bench_default_fit(quick: bool) -> None:
    """(g) the default fit of wide models (18 demos, K = 3): the selection's scoring grows
    with the square of the observed entries (15 samples x observed DoFs)."""
    print("\n(g) default fit (auto selection, 4 folds x 4 prefixes) vs DoFs: 18 demos, K = 3, "
          "7 inferred DoFs, N = 20, 1 thread\n")
    print("| DoFs (observed) | weights | time [s] | peak memory [MB] |")
    print("|---|---|---|---|")
    for D in ([17] if quick else [10, 17, 37]):
        r = sub("fit", 18, D, 3)
        if r is not None:
            print(f"| {D} ({D - 7}) | {D * 20} | {r['time']:.1f} | {r['mem']:.0f} |")


def sub(*args, timeout=1800):
    """Run one measurement in a fresh process; None if it failed or timed out."""
    try:
        out = subprocess.run([sys.executable, __file__, "--one", *map(str, args)],
                             capture_output=True, text=True, timeout=timeout, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])
    except subprocess.CalledProcessError as err:
        tail = (err.stderr or "").strip().splitlines()[-1:]
        print(f"<!-- {' '.join(map(str, args))} failed: {tail} -->")
        return None
    except (subprocess.SubprocessError, ValueError, IndexError):
        return None


def fmt(r, key, scale=1.0, f="{:.2f}"):
    return "—" if r is None else f.format(r[key] * scale)


def table_em(rows, header):
    print(f"\n| {header} | ours 1 thread [s] | ours 2 threads [s] | sklearn [s] | "
          "ratio sklearn / ours (1 thr) | ours peak [MB] | sklearn peak [MB] |")
    print("|---|---|---|---|---|---|---|")
    for x, o1, o2, sk in rows:
        ratio = "—" if (o1 is None or sk is None) else f"{sk['time'] / o1['time']:.2f}x"
        print(f"| {x:,} | {fmt(o1, 'time')} | {fmt(o2, 'time')} | {fmt(sk, 'time')} | {ratio} "
              f"| {fmt(o1, 'mem', f='{:.0f}')} | {fmt(sk, 'mem', f='{:.0f}')} |")


def growth(xs, ys):
    """Fitted exponent of y ~ x^a over the measured points."""
    ok = [(x, y) for x, y in zip(xs, ys) if y is not None and y > 0]
    if len(ok) < 2:
        return float("nan")
    lx, ly = np.log([p[0] for p in ok]), np.log([p[1] for p in ok])
    return float(np.polyfit(lx, ly, 1)[0])


def bench_queries(quick: bool):
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from bench_core import make_model

    model, demos = make_model()
    phase_out = torch.linspace(0, 1, 100, dtype=torch.float64)
    print("\n(c) batched queries (5 observations of 3 DoFs, robot mean at 100 phases) vs "
          "batch size\n")
    print("| batch | threads | time per call [ms] | queries/s |")
    print("|---|---|---|---|")
    g = torch.Generator().manual_seed(0)
    for B in ([10, 100, 1000] if quick else [1, 10, 100, 1000, 10000]):
        idx = torch.randint(0, len(demos), (B,), generator=g)
        steps = torch.randint(0, 100, (B, 5), generator=g).sort(-1).values
        z = torch.stack([demos.phases()[int(i)][s] for i, s in zip(idx, steps)])
        y = torch.stack([demos.trajectories[int(i)][s][:, :3] for i, s in zip(idx, steps)])
        for threads in (1, 2):
            torch.set_num_threads(threads)
            ts = []
            for _ in range(2):          # untimed, as in bench_core.py: heap growth, caches
                _ = model.condition(z, y).trajectory(phase_out, model.inferred).mean
            for _ in range(3 if B >= 1000 else 7):
                t0 = time.perf_counter()
                _ = model.condition(z, y).trajectory(phase_out, model.inferred).mean
                ts.append(time.perf_counter() - t0)
            t = statistics.median(ts)
            print(f"| {B:,} | {threads} | {t * 1e3:.2f} | {B / t:,.0f} |")


def bench_loocv(ks):
    """LOOCV of the E2 protocol (toolbox, 48 demos, robot metrics), cold vs warm folds."""
    from torchpromp.pipeline.crossval import loocv
    from torchpromp.pipeline.experiments.common import N_OBS, kuka_lwr4, toolbox
    from torchpromp.pipeline.experiments.e2_toolbox import SELECTION_TOLERANCE
    from torchpromp.pipeline.model_selection import smallest_within_tolerance

    demos, robot = toolbox(0, (15, 20, 13)), kuka_lwr4()
    torch.set_num_threads(1)
    print(f"\n(e) LOOCV, E2 protocol: K = {ks[0]}..{ks[-1]} x {len(demos)} folds (fit + "
          "predict), 1 intra-op thread\n")
    print("| folds start from | time [s] | joint RMS per K [rad] | recognition per K | "
          "selected K |")
    print("|---|---|---|---|---|")
    times = {}
    for warm, jobs in ((False, 1), (True, 1), (True, 2)):
        t0 = time.perf_counter()
        res = loocv(demos, ks, {"random_state": 0}, robot=robot, n_obs=N_OBS,
                    progress=False, warm_start=warm, n_jobs=jobs)
        times[warm, jobs] = time.perf_counter() - t0
        name = ("the full-data fit (warm_start=True)" if warm
                else "k-means++, 5 restarts of 50 screened starts")
        if jobs > 1:
            name += f", the K values in {jobs} threads (n_jobs={jobs})"
        print(f"| {name} | {times[warm, jobs]:.1f} | "
              f"{', '.join(f'{r:.4f}' for r in res['rms'])} | "
              f"{', '.join(f'{r:.2f}' for r in res['recognition_accuracy'])} | "
              f"{smallest_within_tolerance(ks, res['rms'], SELECTION_TOLERANCE)} |")
    print(f"\nwarm / cold time: {times[True, 1] / times[False, 1]:.2f}; 2 jobs / 1 job "
          f"(warm): {times[True, 2] / times[True, 1]:.2f}")


def bench_long_sequences(quick: bool):
    """One ``model.condition`` + robot mean and std on n samples of 12 observed DoFs
    (``tp.sim.two_agent`` at 120 Hz, K = 4, N = 20): the exact compression of long
    sequences (``torchpromp.core.compression``) against the same call with it switched
    off (``MIN_STEPS_PER_BASIS`` raised), the full ``(n P, n P)`` innovation per component."""
    import torchpromp as tp
    from torchpromp.core import observations

    torch.set_num_threads(1)
    train = tp.sim.two_agent(seed=7, split="train", rate=120.0, duration=8.0)
    test = tp.sim.two_agent(seed=7, split="test", rate=120.0, duration=8.0)
    model = tp.InteractionProMP(n_components=4, n_basis=20).fit(train)
    z, y = test.phases()[0], test.trajectories[0][:, list(test.observed)]
    steps = [40, 160] if quick else [40, 80, 160, 320, 555]
    print("\n(f) conditioning on n samples of 12 observed DoFs (two_agent at 120 Hz, K = 4, "
          "N = 20) + the robot's mean and std at 1,111 phases, 1 thread\n")
    print("| samples n | entries | compressed [s] | full innovation [s] | full / compressed "
          "| max abs. difference of log p(y* given k) |")
    print("|---|---|---|---|---|---|")
    saved = observations.MIN_STEPS_PER_BASIS

    def once():
        t0 = time.perf_counter()
        post = model.condition(z[:n], y[:n])
        traj = post.trajectory(z, model.inferred)
        _ = traj.mean, traj.std
        return time.perf_counter() - t0, post.log_likelihood

    for n in steps:
        once()
        t_c, ll_c = min((once() for _ in range(3)), key=lambda r: r[0])
        if n <= (160 if quick else 320):
            observations.MIN_STEPS_PER_BASIS = 10**9
            try:
                t_f, ll_f = once()
            finally:
                observations.MIN_STEPS_PER_BASIS = saved
            diff = float((ll_c - ll_f).abs().max())
            print(f"| {n} | {n * 12:,} | {t_c:.3f} | {t_f:.2f} | {t_f / t_c:.0f}x | {diff:.1e} |")
        else:
            print(f"| {n} | {n * 12:,} | {t_c:.3f} | (not run) | - | - |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--max-m", type=int, default=48000)
    ap.add_argument("--one", nargs="+")
    ap.add_argument("--no-loocv", action="store_true")
    a = ap.parse_args()
    if a.one:
        kind, *rest = a.one
        if kind == "em":
            out = one_em(int(rest[0]), int(rest[1]), rest[2], int(rest[3]))
        elif kind == "fit":
            out = one_default_fit(*map(int, rest))
        else:
            out = one_projection(int(rest[0]))
        print(json.dumps(out))
        return
    print(f"torch {torch.__version__}; EM: K=3, {ITERS} iterations from the same initial "
          "parameters, float64; peak memory above the process baseline")
    ms = [m for m in (48, 480, 4800, 48000) if m <= a.max_m]
    if a.quick:
        ms = [m for m in ms if m <= 4800]
    print("\n(a) EM fit vs number of demos M (D*N = 200)")
    rows = []
    for M in ms:
        o1, o2 = sub("em", M, 200, "ours", 1), sub("em", M, 200, "ours", 2)
        sk = sub("em", M, 200, "sklearn", 1)
        rows.append((M, o1, o2, sk))
    table_em(rows, "M")
    print(f"\ngrowth: ours time ~ M^{growth(ms, [r[1] and r[1]['time'] for r in rows]):.2f}, "
          f"memory ~ M^{growth(ms[1:], [r[1] and r[1]['mem'] for r in rows[1:]]):.2f} "
          "(the E/M-steps stream over chunks of demos)")
    dims = [100, 200, 400] if a.quick else [100, 200, 400, 800]
    print("\n(b) EM fit vs weight dimensions D*N (M = 480)")
    rows = []
    for d in dims:
        rows.append((d, sub("em", 480, d, "ours", 1), sub("em", 480, d, "ours", 2),
                     sub("em", 480, d, "sklearn", 1)))
    table_em(rows, "D*N")
    print(f"\ngrowth: ours time ~ (D*N)^{growth(dims, [r[1] and r[1]['time'] for r in rows]):.2f}"
          f", memory ~ (D*N)^{growth(dims, [r[1] and r[1]['mem'] for r in rows]):.2f}")
    bench_queries(a.quick)
    print("\n(d) projection of 47 demos of ~150 samples plus one long demo (D=10, N=20)\n")
    print("| long demo [samples] | data [MB] | time [s] | peak memory [MB] |")
    print("|---|---|---|---|")
    for L in ([20_000] if a.quick else [2_000, 20_000, 200_000]):
        r = sub("proj", L)
        if r is not None:
            print(f"| {L:,} | {r['data_mb']:.1f} | {r['time']:.3f} | {r['mem']:.0f} |")
    bench_long_sequences(a.quick)
    bench_default_fit(a.quick)
    if not a.no_loocv:
        bench_loocv([1, 2, 3] if a.quick else list(range(1, 9)))


if __name__ == "__main__":
    main()
