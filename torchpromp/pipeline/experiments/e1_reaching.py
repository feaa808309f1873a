"""E1 -- Sect. 4.2, Fig. 6-7: accuracy of a single Interaction ProMP in a reaching task."""

from __future__ import annotations

import numpy as np
import torch

from torchpromp import sim
from torchpromp.model.interaction import InteractionProMP
from torchpromp.pipeline.experiments.common import fk, floats, output_dir, with_targets
from torchpromp.pipeline.plotting import plot_posterior, pyplot, save_figure
from torchpromp.pipeline.prediction import observation_indices, predict_inferred
from torchpromp.robotics import cartesian_error

__all__ = ["e1_reaching"]


def e1_reaching(out_dir="reports", quick: bool = False, seed: int = 0, test_seed: int = 1,
                n_basis: int = 20, **model_kwargs) -> dict:
    """Sect. 4.2, Fig. 6-7: accuracy of a single Interaction ProMP in a reaching task.

    A single Interaction ProMP (K = 1) is trained on the 9 reaching demos
    (``sim.reaching(seed, "train")``); for each of the 11 test positions a new human reach
    (``sim.reaching(test_seed, "test")``) is observed *at its final sample* (the paper
    conditions on the final wrist measurements, Fig. 7), the robot joints are predicted,
    and the flange position at the end of the predicted trajectory (forward kinematics) is
    compared with the target. As in Fig. 6b the error is measured on the plane of the table
    (x-y); the 3-D distance is reported too.

    Args:
        out_dir: folder of the figures (created).
        quick: small data and model (seconds, for tests).
        seed: seed of the training reaches.
        test_seed: seed of the test reaches.
        n_basis: basis functions per DoF.
        **model_kwargs: other :class:`~torchpromp.InteractionProMP` arguments.

    Returns:
        ``max_error_m``, ``mean_error_m``, ``errors_m`` (per test target, table plane),
        ``errors_3d_m``, ``max_error_3d_m``, ``paper_max_error_m`` (0.03), ``targets``.
        Figures: ``e1_posterior.png`` (Fig. 7), ``e1_errors.png`` (Fig. 6b).
    """
    out = output_dir(out_dir)
    train = sim.reaching(seed=seed, split="train")
    test = sim.reaching(seed=test_seed, split="test")
    if quick:
        n_basis = min(n_basis, 10)
        test = with_targets(test, list(range(4)))
    model = InteractionProMP(n_components=1, n_basis=n_basis, n_init=1,
                             **model_kwargs).fit(train)
    pred = predict_inferred(model, test, samples="last", squeeze=False)
    q_end = torch.stack([p[-1] for p in pred.mean])
    x_end = fk(q_end)
    targets = test.targets.to(torch.float64)
    plane = torch.tensor([1.0, 1.0, 0.0], dtype=torch.float64)   # the table plane (x-y)
    err_xy = cartesian_error(x_end * plane, targets * plane)       # eq. (23) on the plane
    err_3d = cartesian_error(x_end, targets)
    # figure like Fig. 7: the human's DoFs and the first four joints
    i = 0
    y, z = test.trajectories[i], test.phases()[i]
    idx = observation_indices(y.shape[0], samples="last")
    post = model.condition(z[idx], y[idx][:, model.observed])
    dofs = list(model.observed) + model.inferred[:4]
    fig = plot_posterior(model, post, dofs=dofs, truth=(z, y[:, dofs]),
                         observed=(z[idx], y[idx][:, model.observed],
                                   [model.dof_names[d] for d in model.observed]))
    fig.suptitle(f"E1 (Fig. 7): test reach {i}, conditioned on the final wrist position",
                 fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    f1 = save_figure(fig, out / "e1_posterior.png")
    f2 = save_figure(_e1_error_figure(sim.reaching_targets("train"), targets, err_xy),
                     out / "e1_errors.png")
    return {"max_error_m": float(err_xy.max()), "mean_error_m": float(err_xy.mean()),
            "errors_m": floats(err_xy), "errors_3d_m": floats(err_3d),
            "max_error_3d_m": float(err_3d.max()), "paper_max_error_m": 0.03,
            "targets": targets.tolist(), "n_train": len(train), "n_test": len(test),
            "error_plane": "table plane (x-y), flange at the end of the predicted trajectory",
            "figures": [f1.name, f2.name]}


def _e1_error_figure(train_targets, test_targets, err):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4.2, 3.6))
    tr = np.asarray(train_targets)
    te = test_targets.numpy()
    ax.scatter(tr[:, 1], tr[:, 0], marker="x", c="k", label="training positions")
    sc = ax.scatter(te[:, 1], te[:, 0], c=100 * err.numpy(), cmap="viridis", s=60,
                    label="test positions")
    for (yy, xx), e in zip(te[:, 1::-1], err.numpy()):
        ax.annotate(f"{100 * e:.1f}", (yy, xx), fontsize=7, xytext=(4, 4),
                    textcoords="offset points")
    fig.colorbar(sc, ax=ax, label="error on the table plane [cm]")
    ax.set_xlabel("y [m]")
    ax.set_ylabel("x [m]")
    ax.set_aspect("equal")
    ax.set_title("E1 (Fig. 6b): reaching error at the test positions", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return fig
