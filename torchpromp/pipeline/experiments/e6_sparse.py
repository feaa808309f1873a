"""E6 -- Sect. 3.4, Fig. 4-5: Interaction ProMPs vs Interaction DMPs under sparse and noisy
observations of the human."""

from __future__ import annotations

import numpy as np
import torch

from torchpromp import sim
from torchpromp.baselines import InteractionDMP
from torchpromp.model.interaction import InteractionProMP
from torchpromp.pipeline.experiments.common import floats, mean_std, output_dir
from torchpromp.pipeline.metrics import rms
from torchpromp.pipeline.plotting import plot_error_bars, pyplot, save_figure
from torchpromp.pipeline.prediction import observation_indices

__all__ = ["e6_sparse"]


def e6_sparse(out_dir="reports", quick: bool = False, seed: int = 0, test_seed: int = 1,
              noise_levels=(0.0, 0.01, 0.02, 0.04, 0.08), n_trials: int = 10,
              observed_fraction: float = 0.4, n_sparse: int = 4, n_basis: int = 20,
              dmp_basis: int = 15, **model_kwargs) -> dict:
    """Sect. 3.4, Fig. 4-5: Interaction ProMPs vs Interaction DMPs.

    Both models are fitted on the 20 bottle-handover demos (``sim.handover(seed)``; human
    wrist observed, 7 robot joints inferred): a single Interaction ProMP (K = 1) and an
    :class:`~torchpromp.baselines.InteractionDMP`. Each of ``n_trials`` new handovers
    (``sim.handover(test_seed)``, one trial each) is observed within the first
    ``observed_fraction`` (40 %) of its duration, and both models predict the whole robot
    trajectory at the demo's phases; the error is the joint RMS [rad] over all samples and
    joints. Both methods get the same observations and are told the added noise variance
    (added to their default observation noise; the DMP propagates it through its finite
    differences exactly; ``dmp_diag_*`` is the variant that treats the finite-difference
    accelerations as independent measurements, ``noise_model="diagonal"``).

    * sparse (Fig. 4): ``n_sparse`` = 4 random samples (seeded per trial) of the observed
      40 %; the DMP's accelerations are then differences across large gaps;
    * noise (Fig. 5b): every sample of the observed 40 % (a synchronous stream), plus white
      Gaussian noise of std sigma [m] for each of ``noise_levels`` (fresh draws per trial).

    Args:
        out_dir: folder of the figures (created).
        quick: small data and models (seconds, for tests).
        seed: training data seed; also seeds the sparse samples and the noise.
        test_seed: seed of the test handovers.
        noise_levels: observation noise std values [m].
        n_trials: test handovers (trials per noise level).
        observed_fraction: the observed initial fraction of each test demo.
        n_sparse: observations of the sparse case.
        n_basis: ProMP basis functions per DoF.
        dmp_basis: DMP forcing RBFs per DoF.
        **model_kwargs: other :class:`~torchpromp.InteractionProMP` arguments.

    Returns:
        ``noise_levels``, ``promp_rms``, ``dmp_rms``, ``dmp_diag_rms`` (+ ``*_std``, lists
        over noise levels, radians), ``promp_over_dmp``, ``promp_over_dmp_diag`` (ratios),
        ``sparse_promp_rms``, ``sparse_dmp_rms``, ``sparse_dmp_diag_rms`` (+ std),
        ``prior_rms`` (ProMP prior mean, no observation), paper values.
        Figures: ``e6_sparse.png`` (Fig. 4), ``e6_noise.png`` (Fig. 5b).
    """
    out = output_dir(out_dir)
    n_train = 20
    if quick:
        n_train, n_trials = 8, min(n_trials, 3)
        n_basis, dmp_basis = min(n_basis, 8), min(dmp_basis, 8)
        noise_levels = tuple(noise_levels)[::2]
    train = sim.handover(seed=seed, n_demos=n_train)
    test = sim.handover(seed=test_seed, n_demos=n_trials)
    promp = InteractionProMP(n_components=1, n_basis=n_basis, n_init=1,
                             **{"random_state": 0, **model_kwargs}).fit(train)
    dmp = InteractionDMP(n_basis=dmp_basis).fit(train)
    dmp_diag = InteractionDMP(n_basis=dmp_basis, noise_model="diagonal").fit(train)
    obs, inf = list(train.observed), list(train.inferred)
    levels = [float(s) for s in noise_levels]

    def trial(z, y, idx, values, var):
        truth = y[:, inf]
        p = promp.predict(z[idx], values, z, noise=promp.obs_noise_[obs] + var)
        d = dmp.predict(z[idx], values, z, noise=dmp.obs_noise_[obs] + var)
        dd = dmp_diag.predict(z[idx], values, z, noise=dmp.obs_noise_[obs] + var)
        return float(rms(p, truth)), float(rms(d, truth)), float(rms(dd, truth))

    sparse, noisy, prior = [], {s: [] for s in levels}, []
    example = None
    for i, (z, y) in enumerate(zip(test.phases(), test.trajectories)):
        dense = observation_indices(y.shape[0], fraction=observed_fraction)
        rng = np.random.default_rng([seed, i])
        pick = torch.as_tensor(np.sort(rng.choice(dense.numel(), n_sparse, replace=False)))
        idx = dense[pick]
        sparse.append(trial(z, y, idx, y[idx][:, obs], 0.0))
        prior.append(float(rms(promp.trajectory(z).mean[0][:, inf], y[:, inf])))
        if example is None:
            example = (z, y, idx)
        gen = torch.Generator().manual_seed(int(seed) * 1000 + i)
        for s in levels:
            eps = torch.randn(dense.numel(), len(obs), generator=gen, dtype=torch.float64)
            noisy[s].append(trial(z, y, dense, y[dense][:, obs] + s * eps, s * s))
    pm, ps = zip(*[mean_std([r[0] for r in noisy[s]]) for s in levels])
    dm, ds = zip(*[mean_std([r[1] for r in noisy[s]]) for s in levels])
    gm, gs = zip(*[mean_std([r[2] for r in noisy[s]]) for s in levels])
    sp, sd, sg = np.array(sparse).T
    f1 = save_figure(_sparse_figure(promp, dmp, *example, obs, inf), out / "e6_sparse.png")
    f2 = save_figure(plot_error_bars(
        levels, [list(pm), list(dm), list(gm)], [list(ps), list(ds), list(gs)],
        labels=["Interaction ProMP", "Interaction DMP (propagated noise)",
                "Interaction DMP (independent accelerations)"], xlabel="observation noise std [m]",
        ylabel="robot joint RMS error [rad]",
        title=f"E6 (Fig. 5b): first {100 * observed_fraction:.0f} % observed, "
              f"{n_trials} trials"), out / "e6_noise.png")
    return {"noise_levels": levels, "promp_rms": list(pm), "promp_rms_std": list(ps),
            "dmp_rms": list(dm), "dmp_rms_std": list(ds),
            "dmp_diag_rms": list(gm), "dmp_diag_rms_std": list(gs),
            "promp_over_dmp": [p / d for p, d in zip(pm, dm)],
            "promp_over_dmp_diag": [p / d for p, d in zip(pm, gm)],
            "sparse_promp_rms": mean_std(sp)[0], "sparse_promp_rms_std": mean_std(sp)[1],
            "sparse_dmp_rms": mean_std(sd)[0], "sparse_dmp_rms_std": mean_std(sd)[1],
            "sparse_dmp_diag_rms": mean_std(sg)[0],
            "sparse_promp_rms_trials": floats(sp), "sparse_dmp_rms_trials": floats(sd),
            "prior_rms": mean_std(prior)[0], "n_sparse": n_sparse,
            "observed_fraction": observed_fraction, "n_trials": n_trials,
            "n_train": n_train, "units": "rad (joint RMS over the whole robot trajectory)",
            "paper_promp_over_dmp_max": 0.5,
            "paper": "ProMP error less than half of DMP's at every noise level (Fig. 5b); "
                     "DMP impractical with 4 sparse observations (Fig. 4)",
            "figures": [f1.name, f2.name]}


def _sparse_figure(promp, dmp, z, y, idx, obs, inf):
    """Fig. 4: four sparse human observations, the robot's ProMP posterior and DMP guess."""
    plt = pyplot()
    zg = torch.linspace(0, 1, 100, dtype=torch.float64)
    post = promp.condition(z[idx], y[idx][:, obs])
    j = int(torch.stack([y[:, d] for d in inf]).std(1).argmax())       # most moving joint
    dist = post.trajectory(zg, [inf[j]])
    prior = promp.trajectory(zg, [inf[j]])
    d_pred = dmp.predict(z[idx], y[idx][:, obs], zg)[:, j]
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
    ax = axes[0]
    ax.plot(z.numpy(), y[:, obs[0]].numpy(), "k--", lw=1, label="truth")
    ax.plot(z[idx].numpy(), y[idx, obs[0]].numpy(), "ko", ms=5, label="observed")
    ax.set_title(f"human {promp.dof_names[obs[0]]} (observed)", fontsize=9)
    ax = axes[1]
    pm, ps = prior.mean[0, :, 0].numpy(), prior.std[0, :, 0].numpy()
    ax.fill_between(zg.numpy(), pm - 2 * ps, pm + 2 * ps, color="C0", alpha=0.2, label="prior")
    m, s = dist.mean[:, 0].detach().numpy(), dist.std[:, 0].detach().numpy()
    ax.plot(zg.numpy(), m, color="C3", label="ProMP posterior")
    ax.fill_between(zg.numpy(), m - 2 * s, m + 2 * s, color="C3", alpha=0.25)
    ax.plot(zg.numpy(), d_pred.numpy(), color="C2", label="DMP (finite differences)")
    ax.plot(z.numpy(), y[:, inf[j]].numpy(), "k--", lw=1, label="truth")
    ax.set_title(f"robot {promp.dof_names[inf[j]]} (inferred)", fontsize=9)
    for a in axes:
        a.set_xlabel("phase z", fontsize=8)
    axes[1].legend(fontsize=7)
    fig.suptitle(f"E6 (Fig. 4): {len(idx)} sparse observations of the human", fontsize=9)
    fig.tight_layout()
    return fig
