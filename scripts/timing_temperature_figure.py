"""Figure of the README's "Phase (speed) estimation" section: ``docs/timing_temperature.png``
(run from the repository root: ``python scripts/timing_temperature_figure.py``, ~15 s).

The held-out score that chooses the likelihood temperature of phase estimation
(``selection_.temperature_scores``, :mod:`torchpromp.model.timing_calibration`) against
``tau``, for default fits (K = the number of tasks, ``n_basis=20``) of the E5/E10 toolbox
(uniform speed changes) and of the three realistic scenarios (smooth random warps within
each demo), one seed each; the chosen ``tau`` is marked. Scores are shifted so that each
curve's maximum is 0.
"""

from __future__ import annotations

from pathlib import Path

import torch

import torchpromp as tp
from torchpromp.pipeline.experiments.common import toolbox
from torchpromp.pipeline.plotting import pyplot, save_figure

DATA = (("toolbox (E10), seed 0", lambda: toolbox(0, (15, 20, 13)), 3),
        ("two_agent, seed 1", lambda: tp.sim.two_agent(seed=1, split="train"), 4),
        ("handover_realistic, seed 1",
         lambda: tp.sim.handover_realistic(seed=1, split="train"), 3),
        ("weak_coupling, seed 1", lambda: tp.sim.weak_coupling(seed=1, split="train"), 1))


def main(out_dir="docs") -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for name, make, K in DATA:
        model = tp.InteractionProMP(n_components=K, n_basis=20).fit(make())
        scores = model.selection_.temperature_scores
        taus = sorted(scores)
        top = max(scores.values())
        line, = ax.plot(taus, [scores[t] - top for t in taus], marker="o", label=name)
        ax.plot([model.timing_temperature_], [0.0], marker="*", markersize=16,
                color=line.get_color())
    ax.set_xscale("log")
    ax.set_xlabel("likelihood temperature tau of the timing posterior")
    ax.set_ylabel("held-out log score of the true timing\n(nats per demo, minus the best)")
    ax.set_title("Chosen tau (star): near 1 for uniform speeds, small for warps")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, Path(out_dir) / "timing_temperature.png")


if __name__ == "__main__":
    torch.set_num_threads(1)
    print(main())
