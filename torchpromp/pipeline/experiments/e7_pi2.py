"""E7 -- Sect. 5.2, Fig. 18-19: via-points and PI^2 trajectory optimization on the letter "a"."""

from __future__ import annotations

import numpy as np
import torch

from torchpromp import sim
from torchpromp.extensions import CircularObstacleCost, condition_on_viapoints, pi2_optimize
from torchpromp.model.interaction import InteractionProMP
from torchpromp.pipeline.experiments.common import floats, output_dir
from torchpromp.pipeline.plotting import pyplot, save_figure

__all__ = ["e7_pi2"]

#: the three initial guesses of the optimizer (Fig. 18d, e, f)
STARTS = ("prior", "posterior", "straight_line")


def e7_pi2(out_dir="reports", quick: bool = False, seed: int = 0, n_basis: int = 20,
           n_iter: int = 50, n_samples: int = 20, n_trials: int = 10,
           noise_scale: float = 0.3, decay: float = 0.95, temperature: float = 0.1,
           collision_weight: float = 100.0, deviation_weight: float = 0.1,
           viapoint_std: float = 2.0, viapoint_noise: float = 1e-6,
           converge_tol: float = 0.05, n_points: int = 101, **model_kwargs) -> dict:
    """Sect. 5.2, Fig. 18-19: via-point avoidance and PI^2 from three initial guesses.

    A single Interaction ProMP (K = 1) is fitted to 12 drawings of an "a"
    (``sim.letter_a(seed)``; ``x`` is the observed agent, ``y`` the robot) and conditioned
    on the final ``x`` of a new drawing (``sim.letter_a(seed + 1)``, Fig. 18b). The
    obstacle is :func:`torchpromp.sim.letter_a_obstacle` (a disc centred on the mean
    letter). *Via-point* (Fig. 18c): at the phase where the posterior mean comes closest
    to the obstacle, the robot is conditioned on ``mean +- viapoint_std * std`` (within the
    distribution; the side with the lower cost is kept). *PI^2* (Fig. 18d-f, 19):
    :func:`~torchpromp.extensions.pi2_optimize` over the robot's 20 weights, with the cost
    :class:`~torchpromp.extensions.CircularObstacleCost` = ``collision_weight`` x mean
    penetration fraction + ``deviation_weight`` x squared Mahalanobis distance to the prior
    weight mean, on the path ``(x_t, y_t)`` with ``x_t`` the posterior mean of the observed
    agent; the exploration covariance is the prior weight covariance for every start.
    Starts: the prior mean (d), the via-point posterior mean (e), and a straight line (f)
    from the posterior's start to its goal (projected on the basis). Unlike Fig. 18f, the
    straight line is optimized with the same cost (prior term included), so the three
    curves are comparable. The curves are means over ``n_trials`` seeds of the
    exploration noise. Protocol fixed a priori (not tuned to the paper's numbers).

    Args:
        out_dir: folder of the figures (created).
        quick: fewer demos, iterations and trials (seconds, for tests).
        seed: data seed (the test drawing uses ``seed + 1``); trial ``j`` seeds PI^2 with
            ``1000 * seed + j``.
        n_basis: basis functions per DoF.
        n_iter, n_samples, noise_scale, decay, temperature: PI^2 settings (see
            :func:`~torchpromp.extensions.pi2_optimize`).
        n_trials: seeds of the exploration noise averaged.
        collision_weight, deviation_weight: weights of the cost's two terms.
        viapoint_std: distance of the via-point from the posterior mean, in posterior stds.
        viapoint_noise: observation noise variance of the via-point [cm^2].
        converge_tol: a curve has converged at the first iteration within this relative
            tolerance of the lowest final cost over the three starts.
        n_points: phases at which the path is evaluated.
        **model_kwargs: other :class:`~torchpromp.InteractionProMP` arguments.

    Returns:
        ``cost_by_iteration`` (dict start -> list of mean costs, iteration 0 = the start),
        ``cost_std_by_iteration``, ``initial_cost``, ``final_cost``,
        ``iterations_to_converge`` (None if never), ``posterior_to_prior_initial_ratio``,
        ``collision_by_start`` / ``deviation_by_start`` (terms at the start and at the end),
        ``viapoint`` (phase, value), paper values. Figures: ``e7_letters.png`` (Fig. 18),
        ``e7_cost.png`` (Fig. 19).
    """
    out = output_dir(out_dir)
    n_demos = 12
    if quick:
        n_demos, n_iter, n_trials = 8, min(n_iter, 15), min(n_trials, 3)
    demos = sim.letter_a(seed=seed, n_demos=n_demos)
    test = sim.letter_a(seed=seed + 1, n_demos=1)
    model = InteractionProMP(n_components=1, n_basis=n_basis, n_init=1,
                             **{"random_state": 0, **model_kwargs}).fit(demos)
    N, x_dof, y_dof = model.n_basis, model.observed[0], model.inferred[0]
    rows = slice(y_dof * N, (y_dof + 1) * N)
    z = torch.linspace(0, 1, n_points, dtype=model.dtype)
    # Fig. 18b: condition on the final position of the observed agent
    x_final = test.trajectories[0][-1:, [x_dof]]
    post = model.condition(torch.ones(1, dtype=model.dtype), x_final)
    tr = post.trajectory(z, predictive=False)            # the distribution of the mean path
    x_path = tr.mean[:, x_dof]
    ob = sim.letter_a_obstacle()
    center = torch.tensor(ob["center"], dtype=torch.float64)
    mu0, S0 = model.means_[0, rows], model.covariances_[0, rows, rows]
    fixed = torch.stack([x_path, tr.mean[:, y_dof]], dim=-1)
    cost = CircularObstacleCost(ob["center"], ob["radius"], model.basis(z), fixed=fixed,
                                robot_dims=[1], reference_mean=mu0, reference_cov=S0,
                                collision_weight=collision_weight,
                                deviation_weight=deviation_weight)
    # Fig. 18c: via-point at the closest approach, within the distribution
    i = int((tr.mean - center).norm(dim=-1).argmin())
    candidates = []
    for sign in (1.0, -1.0):
        value = tr.mean[i, y_dof] + sign * viapoint_std * tr.std[i, y_dof]
        p = condition_on_viapoints(post, z[i:i + 1], value.reshape(1, 1), noise=viapoint_noise)
        candidates.append((float(cost(p.means[0, rows][None])[0]), float(value), p))
    _, via_value, via_post = min(candidates, key=lambda c: c[0])
    # straight line from the posterior's start to its inferred goal (Fig. 18f)
    y0, y1 = tr.mean[0, y_dof], tr.mean[-1, y_dof]
    line = torch.stack([x_path, y0 + (y1 - y0) * z], dim=-1)
    starts = {"prior": mu0, "posterior": via_post.means[0, rows],
              "straight_line": model.project([line])[0, rows]}
    curves, finals = {}, {}
    for name, w0 in starts.items():
        runs = [pi2_optimize(w0, S0, cost, n_iter=n_iter, n_samples=n_samples,
                             noise_scale=noise_scale, decay=decay, temperature=temperature,
                             generator=torch.Generator().manual_seed(1000 * seed + j))
                for j in range(n_trials)]
        curves[name] = torch.stack([r.costs for r in runs])                # (trials, iter+1)
        finals[name] = runs[0].mean
    mean_curve = {k: v.mean(0) for k, v in curves.items()}
    ref = min(float(c[-1]) for c in mean_curve.values())
    conv = {}
    for k, c in mean_curve.items():
        ok = (c <= ref * (1 + converge_tol)).nonzero().flatten()
        conv[k] = int(ok[0]) if ok.numel() else None
    terms = {k: {"start": {t: float(v[0]) for t, v in cost.terms(starts[k][None]).items()},
                 "end": {t: float(v[0]) for t, v in cost.terms(finals[k][None]).items()}}
             for k in starts}
    f1 = save_figure(_letters_figure(demos, model, post, via_post, fixed, cost, starts, finals,
                                     z, x_dof, y_dof, ob), out / "e7_letters.png")
    f2 = save_figure(_cost_figure(curves), out / "e7_cost.png")
    init = {k: float(v[0]) for k, v in mean_curve.items()}
    return {"cost_by_iteration": {k: floats(v) for k, v in mean_curve.items()},
            "cost_std_by_iteration": {k: floats(v.std(0)) for k, v in curves.items()},
            "initial_cost": init, "final_cost": {k: float(v[-1]) for k, v in mean_curve.items()},
            "iterations_to_converge": conv,
            "posterior_to_prior_initial_ratio": init["posterior"] / init["prior"],
            "collision_by_start": {k: v["start"]["collision"] for k, v in terms.items()},
            "collision_at_end": {k: v["end"]["collision"] for k, v in terms.items()},
            "deviation_by_start": {k: v["start"]["deviation"] for k, v in terms.items()},
            "deviation_at_end": {k: v["end"]["deviation"] for k, v in terms.items()},
            "viapoint": {"phase": float(z[i]), "value": via_value},
            "obstacle": ob, "n_iter": n_iter, "n_samples": n_samples, "n_trials": n_trials,
            "paper_posterior_to_prior_initial_ratio": 0.5,
            "paper_iterations_to_converge": {"prior": 13, "posterior": 6},
            "figures": [f1.name, f2.name]}


def _letters_figure(demos, model, post, via_post, fixed, cost, starts, finals, z, xd, yd, ob):
    plt = pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(9.6, 6.0))
    axes = axes.ravel()
    for y in demos.trajectories:
        axes[0].plot(y[:, xd].numpy(), y[:, yd].numpy(), color="0.6", lw=0.7)
    prior = model.trajectory(z)
    panels = [(axes[0], prior.mean[0], prior.std[0], "a: demonstrations and prior"),
              (axes[1], post.trajectory(z).mean, post.trajectory(z).std,
               "b: conditioned on the final x"),
              (axes[2], via_post.trajectory(z).mean, via_post.trajectory(z).std,
               "c: + via-point")]
    for ax, m, s, title in panels:
        m, s = m.numpy(), s.numpy()
        ax.plot(m[:, xd], m[:, yd], "b", lw=1.5)
        for sg in (-2, 2):
            ax.plot(m[:, xd], m[:, yd] + sg * s[:, yd], "b:", lw=0.8)
        ax.set_title(title, fontsize=9)
    for ax, key, title in zip(axes[3:], ("prior", "posterior", "straight_line"),
                              ("d: PI^2 from the prior mean", "e: PI^2 from the posterior",
                               "f: PI^2 from a straight line")):
        for w, style in ((starts[key], "k--"), (finals[key], "r")):
            p = cost.path(w).numpy()
            ax.plot(p[:, 0], p[:, 1], style, lw=1.3)
        ax.set_title(title, fontsize=9)
    for ax in axes:
        ax.add_patch(plt.Circle(ob["center"], ob["radius"], color="k", alpha=0.35))
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("E7 (Fig. 18): letter 'a' with an obstacle (dashed: start, red: optimized)",
                 fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return fig


def _cost_figure(curves):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for key, label in (("prior", "from the prior mean"), ("posterior", "from the posterior"),
                       ("straight_line", "from a straight line")):
        c = curves[key].numpy()
        m, s = c.mean(0), c.std(0)
        it = np.arange(len(m))
        ax.plot(it, m, label=label)
        ax.fill_between(it, np.maximum(m - s, 1e-6), m + s, alpha=0.2)
    ax.set_yscale("log")
    ax.set_xlabel("PI^2 iteration")
    ax.set_ylabel("cost (mean +- std over seeds)")
    ax.set_title("E7 (Fig. 19): obstacle-avoidance cost", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
