"""E3 -- Sect. 4.4, Fig. 13c: Interaction ProMP vs a nearest-neighbour database."""

from __future__ import annotations

import math

import numpy as np
import torch

from torchpromp.baselines import NearestNeighbor
from torchpromp.pipeline.crossval import fit_subsets
from torchpromp.pipeline.experiments.common import fk, kuka_lwr4, mean_std, output_dir, toolbox
from torchpromp.pipeline.plotting import plot_error_bars, save_figure
from torchpromp.pipeline.prediction import predict_inferred
from torchpromp.robotics import cartesian_error

__all__ = ["e3_nearest_neighbor"]


def e3_nearest_neighbor(out_dir="reports", quick: bool = False, seed: int = 0,
                        n_repeats: int = 4, sizes=None, **model_kwargs) -> dict:
    """Sect. 4.4, Fig. 13c: Interaction ProMP vs a nearest-neighbour database.

    Data: the 15 plate-handover demos of the toolbox set (label 0), as in the paper ("the
    same training data ... limited to the plate handover component"). For each left-out
    test demo and each of ``n_repeats`` random removal orders of the other 14, the training
    set shrinks from 14 to 2 demos by removing one random demo at a time (nested subsets,
    the paper's procedure). A single Interaction ProMP (K = 1) and the
    :class:`~torchpromp.baselines.NearestNeighbor` lookup table are queried with the final
    human wrist position; the error is the distance between the predicted and the true
    final flange positions (handover accuracy). Mean and std over the 15 x n_repeats tests.

    Args:
        out_dir: folder of the figures (created).
        quick: small data and model (seconds, for tests).
        seed: data seed and seed of the removal orders.
        n_repeats: random removal orders per left-out demo.
        sizes: training-set sizes (default 2..M-1).
        **model_kwargs: other :class:`~torchpromp.InteractionProMP` arguments.

    Returns:
        ``n_demos``, ``promp_error_m``, ``promp_error_std_m``, ``nn_error_m``,
        ``nn_error_std_m`` (lists over ``n_demos``), paper values at 10 demos.
        Figure: ``e3_nn_vs_promp.png``.
    """
    out = output_dir(out_dir)
    demos_all = toolbox(seed, (4, 4, 4) if quick else (15, 20, 13))
    plates = demos_all[(demos_all.labels == 0).nonzero().reshape(-1).tolist()]
    M = len(plates)
    if quick:
        n_repeats = 1
        model_kwargs = {"n_basis": 8, **model_kwargs}
    sizes = list(sizes or range(2, M))
    model_kwargs = {"random_state": 0, "n_init": 1, **model_kwargs}
    rng = np.random.default_rng(seed)
    orders = [(i, [int(v) for v in rng.permutation([j for j in range(M) if j != i])])
              for i in range(M) for _ in range(n_repeats)]
    robot = kuka_lwr4()
    truth_end = fk(torch.stack([y[-1, plates.inferred] for y in plates.trajectories]))
    pe, ne = [], []
    for n in sizes:
        masks = torch.zeros(len(orders), M, dtype=torch.float64)
        for b, (_, perm) in enumerate(orders):
            masks[b, perm[:n]] = 1.0
        fits = fit_subsets(plates, masks, 1, model_kwargs)
        qp, qn = [], []
        for b, (i, perm) in enumerate(orders):
            test = plates[i]
            z_last = test.phases()[0][-1:]
            h_last = test.trajectories[0][-1:, test.observed]
            if fits.models[b] is None:
                qp.append(torch.full((len(plates.inferred),), math.nan, dtype=torch.float64))
            else:
                qp.append(predict_inferred(fits.models[b], test, samples="last").mean[-1])
            nn = NearestNeighbor().fit(plates[perm[:n]])
            qn.append(nn.predict(z_last, h_last, torch.ones(1, dtype=torch.float64))[-1])
        tests = [i for i, _ in orders]
        ep = cartesian_error(robot(torch.stack(qp)), truth_end[tests])      # eq. (23)
        en = cartesian_error(robot(torch.stack(qn)), truth_end[tests])
        pe.append(mean_std(ep.numpy()))
        ne.append(mean_std(en.numpy()))
    res = {"n_demos": sizes, "promp_error_m": [m for m, _ in pe],
           "promp_error_std_m": [s for _, s in pe], "nn_error_m": [m for m, _ in ne],
           "nn_error_std_m": [s for _, s in ne], "n_tests_per_size": len(orders),
           "data": "toolbox plate handovers (label 0), query = final human wrist position",
           "paper_promp_error_m_at_10": 0.05, "paper_nn_error_m_at_10": 0.10}
    fig = plot_error_bars(sizes, [res["promp_error_m"], res["nn_error_m"]],
                          [res["promp_error_std_m"], res["nn_error_std_m"]],
                          labels=["Interaction ProMP", "nearest neighbour"],
                          xlabel="number of training demos",
                          ylabel="final hand position error [m]",
                          title="E3 (Fig. 13c): plate handover, ProMP vs database")
    res["figures"] = [save_figure(fig, out / "e3_nn_vs_promp.png").name]
    return res
