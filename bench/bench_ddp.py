"""EM fit sharded over processes (Lightning Fabric DDP, gloo on CPU) vs one process.

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_ddp.py            # 48,000 demos
    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_ddp.py --quick    # 4,800 demos

The demos (D = 10 DoFs x 50 samples, N = 20 bases: D*N = 200, K = 3) are drawn from a known
3-component mixture of weights. Both runs use :func:`torchpromp.pipeline.training.fit`, the
path of ``train.py trainer=ddp``: every process projects its shard of the demos, the EM
sufficient statistics are all-reduced each iteration, and the k-means++ seeding runs on the
gathered weights. Numeric ``reg_covar`` / ``obs_noise`` (the "auto" choice would fit on all
demos in every process first). Prints wall time of the fit, the ratio, and that both runs
reach the same lower bound.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from lightning_fabric import Fabric

import torchpromp as tp
from torchpromp.pipeline.training import fit

D, N, K, T = 10, 20, 3, 50
MODEL = {"n_components": K, "n_basis": N, "reg_covar": 1e-3, "obs_noise": 1e-3,
         "n_init": 1, "max_iter": 30, "tol": 1e-8, "random_state": 0}


def make_demos(M: int, seed: int = 0) -> tp.Demonstrations:
    """M demos whose weights come from a K-component mixture, ``(T, D)`` each."""
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(K, D * N))
    labels = rng.integers(K, size=M)
    W = centers[labels] + 0.1 * rng.normal(size=(M, D * N))
    phi = tp.RBFBasis(N).double()(torch.linspace(0, 1, T, dtype=torch.float64)).numpy()
    Y = np.einsum("tn,mdn->mtd", phi, W.reshape(M, D, N))
    Y += 1e-3 * rng.normal(size=Y.shape)
    return tp.Demonstrations(list(Y), observed=list(range(3)), labels=labels)


def worker(fabric, M: int):
    torch.set_num_threads(1)
    demos = make_demos(M)        # made in every process (spawned processes share no tensors)
    model = tp.InteractionProMP(**MODEL)
    fabric.barrier()
    t0 = time.perf_counter()
    fit(model, demos, fabric, progress=False)
    fabric.barrier()
    seconds = time.perf_counter() - t0
    if fabric.world_size > 1:            # leave the gloo group together (clean exit)
        torch.distributed.destroy_process_group()
    return seconds, float(model.lower_bound_), int(model.n_iter_)


def run(devices: int, M: int):
    fabric = Fabric(accelerator="cpu", devices=devices,
                    strategy="ddp_spawn" if devices > 1 else "auto")
    if devices > 1:
        return fabric.launch(worker, M)
    fabric.launch()
    return worker(fabric, M)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4,800 demos instead of 48,000")
    args = ap.parse_args(argv)
    M = 4_800 if args.quick else 48_000
    rows = []
    for devices in (1, 2):
        seconds, lb, n_iter = run(devices, M)
        rows.append((devices, seconds, lb, n_iter))
    print(f"## EM fit sharded over processes (M={M:,}, D*N={D * N}, K={K}, gloo, CPU)")
    print("| processes | fit time [s] | ratio to 1 process | lower bound | EM iterations |")
    print("|---|---|---|---|---|")
    for devices, seconds, lb, n_iter in rows:
        print(f"| {devices} | {seconds:.2f} | {seconds / rows[0][1]:.2f} | {lb:.9g} | {n_iter} |")
    same = abs(rows[1][2] - rows[0][2]) <= 1e-9 * abs(rows[0][2])
    print(f"same lower bound (1e-9): {same}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
