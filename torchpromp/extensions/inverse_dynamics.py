"""An Interaction ProMP as a local inverse-dynamics model (Sect. 5.3, eq. 24, Fig. 20).

The state of one agent, joint positions and torques ``y_t = [q_t, u_t]`` (eq. 24), is
modelled by a single Interaction ProMP fitted to reaches whose ideal torques are known
(:func:`torchpromp.sim.planar_arm`). For a new reach, conditioning on a few desired joint
states (eq. 5, the joint positions playing the "observed" agent) infers the torques that
go with them; rolled out as feed-forward on top of a low-gain PD controller they remove
most of the tracking error the PD alone leaves (gravity sag).

The arm is any object with the interface of :class:`torchpromp.sim.PlanarArm`:
``rollout(q0, qd0, torques, dt, q_ref=..., substeps=...) -> q (T, n)`` and
``forward_kinematics(q (..., n)) -> (..., 2)``.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np
import torch

from ..data.validation import as_float_tensor, check_integer, check_number
from ..model.interaction import InteractionProMP
from ..model.posterior import Posterior

__all__ = ["FeedforwardResult", "desired_state_indices", "feedforward_tracking",
           "predict_torques", "track", "tracking_error"]


def desired_state_indices(n_samples: int, n_states: int = 8) -> torch.Tensor:
    """Indices of ``n_states`` evenly spaced samples (first and last included).

    Args:
        n_samples: length T of the desired trajectory.
        n_states: how many desired joint states to condition on (the paper: 8); 1 picks
            the last.

    Returns:
        ``(n_states,)`` long indices into ``range(n_samples)``, strictly increasing.
    """
    if isinstance(n_states, bool) or not isinstance(n_states, numbers.Integral) or n_states < 1:
        raise ValueError(f"n_states must be an int >= 1, got {n_states!r}")
    n_states = int(n_states)
    n_samples = check_integer("n_samples", n_samples, 1)
    if n_states > n_samples:
        raise ValueError(f"n_states ({n_states}) exceeds the trajectory length ({n_samples})")
    if n_states == 1:
        return torch.tensor([n_samples - 1])
    return torch.linspace(0, n_samples - 1, n_states, dtype=torch.float64).round().long()


def predict_torques(model: InteractionProMP, phase, q, phase_out, position_dofs=None,
                    torque_dofs=None, noise=None) -> tuple:
    """Torques inferred from desired joint states (eq. 5, 19 with the state of eq. 24).

    Args:
        model: an :class:`InteractionProMP` fitted on ``[q, u]`` trajectories (e.g.
            :func:`torchpromp.sim.planar_arm`).
        phase: ``(n,)`` phases of the desired joint states, in [0, 1] (array-like).
        q: ``(n, J)`` desired joint positions at those phases (array-like).
        phase_out: ``(T,)`` phases at which to return the torques (array-like).
        position_dofs: the J joint-position DoFs (indices or names); default the model's
            observed DoFs.
        torque_dofs: the torque DoFs returned (indices or names); default the model's
            inferred DoFs.
        noise: observation noise variance of the desired states: None (the model's
            ``obs_noise_``), a scalar, ``(J,)`` per DoF, ``(J, J)`` per time step or
            ``(n*J, n*J)`` for the whole sequence (as in
            :meth:`InteractionProMP.condition`).

    Returns:
        ``(TrajectoryDistribution, Posterior)``: the torque distribution (mean/std
        ``(T, len(torque_dofs))``) and the posterior.
    """
    if not isinstance(model, InteractionProMP):
        raise TypeError(f"model must be an InteractionProMP, got {type(model).__name__}")
    model.check_fitted()
    layout = model.layout()
    pos = layout.resolve(position_dofs, layout.observed)
    tor = layout.resolve(torque_dofs, layout.inferred)
    if set(pos) & set(tor):
        raise ValueError(f"position_dofs {pos} and torque_dofs {tor} overlap")
    post: Posterior = model.condition(phase, q, dofs=pos, noise=noise)
    return post.trajectory(phase_out, dofs=tor), post


def track(arm, q_ref, dt: float, torques=None, qd0=None, substeps: int = 1) -> torch.Tensor:
    """Simulate the arm's PD controller tracking ``q_ref``, with optional feed-forward.

    ``u(t) = torques(t) + kp (q_ref(t) - q) + kd (qd_ref(t) - qd)`` with the arm's own
    (low) gains; ``qd_ref`` from central differences of ``q_ref``.

    Args:
        arm: a PlanarArm-like simulator (see the module docstring).
        q_ref: ``(T, J)`` desired joint trajectory sampled every ``dt`` s; the arm starts
            at ``q_ref[0]``.
        dt: sample period [s] (> 0).
        torques: optional ``(T, J)`` feed-forward torques; default zero (PD alone).
        qd0: optional ``(J,)`` initial joint velocities; default zero.
        substeps: integration steps per sample period.

    Returns:
        ``(T, J)`` the simulated joint positions.

    Raises:
        ValueError: mismatched shapes, an empty ``q_ref``, NaN/inf in ``q_ref``,
            ``torques`` or ``qd0``, a ``dt`` that is not a positive finite number,
            ``substeps`` < 1, or a simulation that diverges (non-finite joint positions).
    """
    q_ref = as_float_tensor(q_ref, "q_ref")
    if q_ref.ndim != 2 or q_ref.shape[0] == 0:
        raise ValueError(f"q_ref must be (T, J) with T >= 1, got shape {tuple(q_ref.shape)}")
    _check_finite("q_ref", q_ref)
    dt = check_number("dt", dt, 0.0, lower_open=True)
    substeps = check_integer("substeps", substeps, 1)
    ff = (torch.zeros_like(q_ref) if torques is None else as_float_tensor(torques, "torques"))
    if ff.shape != q_ref.shape:
        raise ValueError(f"torques must have the shape of q_ref {tuple(q_ref.shape)}, got "
                         f"{tuple(ff.shape)}")
    _check_finite("torques", ff)
    qd0 = (torch.zeros(q_ref.shape[1], dtype=torch.float64) if qd0 is None
           else as_float_tensor(qd0, "qd0"))
    if qd0.shape != (q_ref.shape[1],):
        raise ValueError(f"qd0 must be ({q_ref.shape[1]},), one velocity per joint of q_ref, "
                         f"got shape {tuple(qd0.shape)}")
    if not bool(torch.isfinite(qd0).all()):
        raise ValueError(f"qd0 must be finite, got {qd0.tolist()}")
    q = arm.rollout(q_ref[0], qd0, ff, dt, q_ref=q_ref, substeps=substeps)
    if not bool(torch.isfinite(torch.as_tensor(q)).all()):
        raise ValueError("track: the simulated joint positions are not finite (the simulation "
                         "diverged): check the scale of q_ref and torques, and dt / substeps")
    return q


def _resolution(x) -> float:
    """Machine epsilon of the floating dtype of a tensor or array ``x`` (0 for others)."""
    dtype = getattr(x, "dtype", None)
    if isinstance(dtype, torch.dtype):
        return torch.finfo(dtype).eps if dtype.is_floating_point else 0.0
    if dtype is not None and np.issubdtype(dtype, np.floating):
        return float(np.finfo(dtype).eps)
    return 0.0


def _check_finite(name: str, x: torch.Tensor) -> None:
    """Raise ``ValueError`` naming the time step and joint of a NaN/inf entry of ``x (T, J)``."""
    if not bool(torch.isfinite(x).all()):
        t, j = (~torch.isfinite(x)).nonzero()[0].tolist()
        raise ValueError(f"{name} must be finite, got {float(x[t, j])} at time step {t}, "
                         f"joint {j}")


def tracking_error(arm, q, q_ref) -> torch.Tensor:
    """Cartesian end-point tracking error at every sample (eq. 23 in the arm's plane).

    Args:
        arm: a PlanarArm-like simulator (see the module docstring).
        q: ``(T, J)`` simulated joint trajectory.
        q_ref: ``(T, J)`` desired joint trajectory.

    Returns:
        ``(T,)`` ``|FK(q_t) - FK(q_ref_t)|`` [m]; its mean is the paper's "average
        tracking error".

    Raises:
        ValueError: ``q`` and ``q_ref`` differ in shape (they are never broadcast).
    """
    if tuple(getattr(q, "shape", ())) != tuple(getattr(q_ref, "shape", ())):
        raise ValueError(f"tracking_error: q and q_ref must have the same shape (T, J), got "
                         f"{tuple(getattr(q, 'shape', ()))} and "
                         f"{tuple(getattr(q_ref, 'shape', ()))}")
    return (arm.forward_kinematics(q) - arm.forward_kinematics(q_ref)).norm(dim=-1)


@dataclass
class FeedforwardResult:
    """Outcome of :func:`feedforward_tracking` for one desired reach.

    Attributes:
        torques: ``(T, J)`` predicted feed-forward torques (posterior mean).
        torques_std: ``(T, J)`` their posterior standard deviation.
        q_pd: ``(T, J)`` joint trajectory under PD alone.
        q_pd_torque: ``(T, J)`` joint trajectory under PD + predicted torques.
        error_pd: ``(T,)`` Cartesian tracking error [m] under PD alone (eq. 23).
        error_pd_torque: ``(T,)`` Cartesian tracking error [m] under PD + torques.
        state_indices: ``(n_states,)`` the samples of the desired trajectory conditioned
            on.
    """

    torques: torch.Tensor
    torques_std: torch.Tensor
    q_pd: torch.Tensor
    q_pd_torque: torch.Tensor
    error_pd: torch.Tensor
    error_pd_torque: torch.Tensor
    state_indices: torch.Tensor


def feedforward_tracking(model: InteractionProMP, arm, times, q_ref, n_states: int = 8,
                         noise=None, substeps: int = 1) -> FeedforwardResult:
    """Track a desired reach with PD alone and with PD + torques from the ProMP (Fig. 20).

    Args:
        model: an :class:`InteractionProMP` fitted on ``[q, u]`` (eq. 24), joint
            positions observed, torques inferred.
        arm: the simulated PlanarArm-like arm (see the module docstring).
        times: ``(T,)`` evenly spaced time stamps [s] of the desired reach.
        q_ref: ``(T, J)`` the desired joint trajectory.
        n_states: desired joint states conditioned on, evenly spaced along the reach
            (the paper: 8).
        noise: observation noise variance of those states: None (the model's
            ``obs_noise_``), a scalar, ``(J,)``, ``(J, J)`` or ``(n_states*J,
            n_states*J)`` (see :func:`predict_torques`).
        substeps: integration steps per sample period.

    Returns:
        :class:`FeedforwardResult`.
    """
    eps = _resolution(times)
    t = as_float_tensor(times, "times")
    q_ref = as_float_tensor(q_ref, "q_ref")
    if t.ndim != 1 or t.shape[0] != q_ref.shape[0] or t.shape[0] < 2:
        raise ValueError(f"times must be (T,) with T = len(q_ref) >= 2, got {tuple(t.shape)} "
                         f"and q_ref {tuple(q_ref.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"times must be finite, got NaN/inf at index "
                         f"{int((~torch.isfinite(t)).nonzero()[0])}")
    if q_ref.ndim == 2:
        _check_finite("q_ref", q_ref)
    dts = t.diff()
    dt = float(dts.mean())
    # 1e-6 of a step, or the round-off of float32 time stamps (at most 1 % of a step)
    tol = max(1e-6 * dt, min(16 * eps * float(t.abs().max()), 0.01 * dt))
    if not bool((dts > 0).all()) or float((dts - dt).abs().max()) > tol:
        raise ValueError("times must be increasing and evenly spaced")
    z = (t - t[0]) / (t[-1] - t[0])
    idx = desired_state_indices(t.shape[0], n_states)
    dist, _ = predict_torques(model, z[idx], q_ref[idx], z, noise=noise)
    tau = dist.mean.to(torch.float64)
    q_pd = track(arm, q_ref, dt, None, substeps=substeps)
    q_ff = track(arm, q_ref, dt, tau, substeps=substeps)
    return FeedforwardResult(tau, dist.std.to(torch.float64), q_pd, q_ff,
                             tracking_error(arm, q_pd, q_ref),
                             tracking_error(arm, q_ff, q_ref), idx)
