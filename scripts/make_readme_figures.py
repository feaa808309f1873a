"""Figures of the README's "Plotting" section: ``docs/plot_prior.png`` and
``docs/plot_posterior.png`` (run from the repository root: ``python scripts/make_readme_figures.py``).

A 3-task ``tp.sim.two_agent`` fit (K=3, n_basis=15, otherwise defaults); the posterior
conditions on the first 40 % of a held-out demo's observed agent and shows the inferred
agent with the truth.
"""

from __future__ import annotations

from pathlib import Path

import torch

import torchpromp as tp
from torchpromp.pipeline.plotting import plot_posterior, plot_prior, save_figure


def main(out_dir="docs") -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    train = tp.sim.two_agent(seed=0, split="train", n_tasks=3, n_dofs=3)
    test = tp.sim.two_agent(seed=0, split="test", n_tasks=3, n_dofs=3)[0]
    model = tp.InteractionProMP(n_components=3, n_basis=15).fit(train)
    inferred = [train.dof_names[i] for i in model.inferred]
    save_figure(plot_prior(model, dofs=inferred, demos=train), out / "plot_prior.png")
    z, y = test.phases()[0], test.trajectories[0]
    seen = z <= 0.4
    obs = y[seen][:, model.observed]
    post = model.condition(z[seen], obs)
    fig = plot_posterior(model, post, dofs=inferred, truth=(z, y[:, model.inferred]))
    save_figure(fig, out / "plot_posterior.png")
    return [out / "plot_prior.png", out / "plot_posterior.png"]


if __name__ == "__main__":
    torch.set_num_threads(1)
    print(*main(), sep="\n")
