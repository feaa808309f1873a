"""E8 -- Sect. 5.3, Fig. 20: an Interaction ProMP as a local inverse-dynamics model."""

from __future__ import annotations

import warnings

import torch

from torchpromp import sim
from torchpromp.core.exceptions import DegenerateComponentWarning
from torchpromp.extensions import feedforward_tracking, track, tracking_error
from torchpromp.model.interaction import InteractionProMP
from torchpromp.pipeline.experiments.common import floats, output_dir
from torchpromp.pipeline.plotting import pyplot, save_figure

__all__ = ["e8_inverse_dynamics"]


def e8_inverse_dynamics(out_dir="reports", quick: bool = False, seed: int = 0,
                        n_basis: int = 20, n_states: int = 8, substeps: int = 1,
                        **model_kwargs) -> dict:
    """Sect. 5.3, Fig. 20: PD alone vs PD + torques predicted by an Interaction ProMP.

    A single Interaction ProMP (K = 1) over ``y_t = [q_t, u_t]`` (eq. 24) is fitted to the
    four straight reaches rA-rD of the 3-link planar arm with their ideal torques
    (``sim.planar_arm(split="train")``; joint positions observed, torques inferred). For
    the unseen target rE (``split="test"``) it is conditioned on ``n_states`` = 8 desired
    joint states evenly spaced along the desired reach, and the posterior mean torques are
    rolled out as feed-forward on top of the arm's low-gain PD controller tracking the
    desired joints (RK4, :meth:`torchpromp.sim.PlanarArm.rollout`). The error is the mean
    Cartesian distance between the simulated and the desired end points over the reach
    (the paper's "average tracking error"). The same is reported for every training reach
    (conditioned on its own 8 states: the model reproduces what it was shown).

    Args:
        out_dir: folder of the figures (created).
        quick: skip the training-reach checks (seconds, for tests).
        seed: data seed (the data are noiseless, so it only matters for
            ``model_kwargs``-driven variations).
        n_basis: basis functions per DoF.
        n_states: desired joint states conditioned on.
        substeps: integration steps per sample period.
        **model_kwargs: other :class:`~torchpromp.InteractionProMP` arguments.

    Returns:
        ``pd_error_m``, ``pd_torque_error_m`` (mean errors on rE), ``*_max_error_m``,
        ``ideal_torque_error_m`` (the simulator's exact torques: the floor),
        ``torque_rmse_nm`` (predicted vs ideal torques), ``train_pd_error_m`` /
        ``train_pd_torque_error_m`` (per training reach; empty when quick), paper values.
        Figure: ``e8_inverse_dynamics.png`` (Fig. 20).
    """
    out = output_dir(out_dir)
    arm = sim.PlanarArm()
    train = sim.planar_arm(seed=seed, split="train", arm=arm)
    test = sim.planar_arm(seed=seed, split="test", arm=arm)
    q_dofs, u_dofs = list(train.observed), [d for d in range(6) if d not in train.observed]
    with warnings.catch_warnings():
        # K = 1 on 4 demos: the covariance is mostly the regularizer, as in the paper
        warnings.simplefilter("ignore", DegenerateComponentWarning)
        model = InteractionProMP(n_components=1, n_basis=n_basis, n_init=1,
                                 **{"random_state": 0, **model_kwargs}).fit(train)
    y, t = test.trajectories[0].to(torch.float64), test.times[0].to(torch.float64)
    res = feedforward_tracking(model, arm, t, y[:, q_dofs], n_states=n_states,
                               substeps=substeps)
    dt = float(t[1] - t[0])
    ideal = tracking_error(arm, track(arm, y[:, q_dofs], dt, y[:, u_dofs], substeps=substeps),
                           y[:, q_dofs])
    train_pd, train_ff = [], []
    if not quick:
        for yt, tt in zip(train.trajectories, train.times):
            r = feedforward_tracking(model, arm, tt, yt[:, q_dofs], n_states=n_states,
                                     substeps=substeps)
            train_pd.append(float(r.error_pd.mean()))
            train_ff.append(float(r.error_pd_torque.mean()))
    fig = save_figure(_figure(arm, train, test, res, t, y, q_dofs, u_dofs),
                      out / "e8_inverse_dynamics.png")
    return {"pd_error_m": float(res.error_pd.mean()),
            "pd_torque_error_m": float(res.error_pd_torque.mean()),
            "pd_max_error_m": float(res.error_pd.max()),
            "pd_torque_max_error_m": float(res.error_pd_torque.max()),
            "ideal_torque_error_m": float(ideal.mean()),
            "torque_rmse_nm": floats((res.torques - y[:, u_dofs]).pow(2).mean(0).sqrt()),
            "train_pd_error_m": train_pd, "train_pd_torque_error_m": train_ff,
            "n_states": n_states, "state_phases": floats(res.state_indices.double()
                                                         / (t.shape[0] - 1)),
            "paper_pd_error_m": 0.153, "paper_pd_torque_error_m": 0.008,
            "figures": [fig.name]}


def _figure(arm, train, test, res, t, y, q_dofs, u_dofs):
    plt = pyplot()
    fig = plt.figure(figsize=(10, 5.6))
    ax_a = fig.add_subplot(2, 4, (1, 6))
    tn = t.numpy()
    for yt in train.trajectories:
        p = arm.forward_kinematics(yt[:, q_dofs]).numpy()
        ax_a.plot(p[:, 0], p[:, 1], color="0.6", lw=1)
    for name, tg in sim.PLANAR_TARGETS.items():
        ax_a.annotate(name, tg, fontsize=8, xytext=(3, 3), textcoords="offset points")
    des = arm.forward_kinematics(y[:, q_dofs]).numpy()
    pd = arm.forward_kinematics(res.q_pd).numpy()
    ff = arm.forward_kinematics(res.q_pd_torque).numpy()
    ax_a.plot(des[:, 0], des[:, 1], "k--", lw=1.2, label="desired (rE)")
    ax_a.plot(pd[:, 0], pd[:, 1], "r", lw=1.2,
              label=f"PD alone ({float(res.error_pd.mean()):.3f} m)")
    ax_a.plot(ff[:, 0], ff[:, 1], "b", lw=1.2,
              label=f"PD + ProMP torques ({float(res.error_pd_torque.mean()):.3f} m)")
    links = arm.link_positions(y[0, q_dofs]).numpy()
    ax_a.plot(links[:, 0], links[:, 1], "o-", color="0.3", lw=2, ms=3)
    ax_a.set_aspect("equal")
    ax_a.set_xlabel("x [m]")
    ax_a.set_ylabel("y [m]")
    ax_a.legend(fontsize=7, loc="upper left")
    ax_a.set_title("a, c: reaches and the end-point path to rE", fontsize=9)
    idx = res.state_indices.numpy()
    for j, (dq, du) in enumerate(zip(q_dofs, u_dofs)):
        axq = fig.add_subplot(2, 4, 3 + j if j < 2 else 7)
        m, s = res.torques[:, j].numpy(), res.torques_std[:, j].numpy()
        axq.plot(tn, y[:, du].numpy(), "k--", lw=1, label="ideal")
        axq.plot(tn, m, "b", lw=1.2, label="predicted")
        axq.fill_between(tn, m - 2 * s, m + 2 * s, color="b", alpha=0.2)
        axq.plot(tn[idx], m[idx], "ko", ms=3, label="desired states")
        axq.set_title(f"b: {test.dof_names[du]} [Nm]", fontsize=9)
        axq.set_xlabel("t [s]", fontsize=8)
        if j == 0:
            axq.legend(fontsize=6)
    ax_e = fig.add_subplot(2, 4, 8)
    ax_e.plot(tn, res.error_pd.numpy(), "r", label="PD")
    ax_e.plot(tn, res.error_pd_torque.numpy(), "b", label="PD + ProMP")
    ax_e.set_title("tracking error [m]", fontsize=9)
    ax_e.set_xlabel("t [s]", fontsize=8)
    ax_e.legend(fontsize=6)
    fig.suptitle("E8 (Fig. 20): Interaction ProMP as a local inverse dynamics", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return fig
