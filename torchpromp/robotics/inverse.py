"""Position inverse kinematics: batched damped least squares on a :class:`~.robot.Robot`.

:func:`inverse_kinematics` solves many targets at once; :func:`inverse_kinematics_trajectory`
follows a Cartesian path, warm-starting every way-point from the previous solution.
Orientation is left free. Shapes: ``n`` joints; ``...`` any leading (batch, time) dims.
"""

from __future__ import annotations

import torch

from ..core.shapes import broadcast_shapes
from ..data.validation import check_integer, check_number
from .errors import as_points
from .robot import Robot

__all__ = ["check_finite", "check_solver_options", "inverse_kinematics",
           "inverse_kinematics_trajectory"]


def inverse_kinematics(
    robot: Robot,
    targets,
    q0=None,
    max_iter: int = 200,
    damping: float = 1e-2,
    tol: float = 1e-5,
    respect_limits: bool = True,
    max_step: float = 0.3,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Batched position-only inverse kinematics by damped least squares (Levenberg-Marquardt).

    Each iteration, for every not-yet-converged target, takes the step
    ``dq = J^T (J J^T + damping^2 I)^-1 (p* - p(q))`` with ``J`` the ``(3, n)`` position
    Jacobian, scales it down so that no joint moves more than ``max_step`` rad, and (with
    ``respect_limits``) clamps ``q`` to the joint limits. Targets whose error is below
    ``tol`` are frozen; iteration stops when all are. A joint sitting at a limit that the
    step would push further out is dropped from that step's Jacobian (a simple active set),
    which keeps the solver from stalling next to the limits. Fully vectorised over the batch.
    Orientation is left free (the arm's redundancy is resolved by the minimum-norm step, so
    the solution stays close to ``q0``).

    Args:
        robot: a :class:`Robot`.
        targets: end-effector positions ``(..., 3)`` in the base frame, metres.
        q0: start configurations ``(..., n)`` (broadcast against ``targets``' leading dims),
            or ``None`` for ``robot.default_posture()`` (a bent, non-singular posture).
        max_iter: maximum number of iterations.
        damping: the damping factor ``lambda`` (``lambda^2`` is added to ``J J^T``).
        tol: position error (m) under which a target counts as reached.
        respect_limits: clamp to the joint limits after every step.
        max_step: largest change of any joint per iteration (rad).

    Returns:
        ``(q, err)``: joint values ``(..., n)`` and the residual position error ``(...,)``
        in metres (``||p(q) - target||``), in the robot's dtype and device.
    """
    tgt = as_points(targets, "targets", dtype=robot.dtype, device=robot.device)
    n = robot.n_joints
    if q0 is None:
        q0 = robot.default_posture()
    q0 = robot.as_joints(q0, "q0")
    check_solver_options(max_iter, damping, tol, max_step)
    check_finite(tgt, "targets")
    check_finite(q0, "q0", "posture")
    lead = broadcast_shapes(tgt.shape[:-1], q0.shape[:-1])
    tgt = tgt.expand(*lead, 3).reshape(-1, 3)
    q = q0.expand(*lead, n).reshape(-1, n).clone()
    lo, hi = robot.joint_limits.unbind(-1)
    if respect_limits:
        q = torch.minimum(torch.maximum(q, lo), hi)
    if q.shape[0] == 0:
        return q.reshape(*lead, n), q.new_zeros(lead)

    eye = torch.eye(3, dtype=q.dtype, device=q.device)
    lam2 = float(damping) ** 2
    with torch.no_grad():
        for _ in range(int(max_iter)):
            p, J = robot.position_and_jacobian(q)
            e = tgt - p
            active = torch.linalg.vector_norm(e, dim=-1) >= tol
            if not bool(active.any()):
                break
            dq = _dls_step(J, e, lam2, eye)
            if respect_limits:
                # Active set: a joint at a limit that the step would push further out is
                # taken out of the Jacobian and the step recomputed -- without this, the
                # clamp eats the step and DLS stalls next to the limits.
                blocked = ((q <= lo) & (dq < 0)) | ((q >= hi) & (dq > 0))
                if bool(blocked.any()):
                    dq = _dls_step(J * (~blocked).unsqueeze(-2).to(J.dtype), e, lam2, eye)
            big = dq.abs().amax(dim=-1, keepdim=True)
            dq = dq * torch.clamp(max_step / big.clamp_min(torch.finfo(big.dtype).tiny), max=1.0)
            dq = torch.where(active.unsqueeze(-1), dq, torch.zeros_like(dq))
            q = q + dq
            if respect_limits:
                q = torch.minimum(torch.maximum(q, lo), hi)
        err = torch.linalg.vector_norm(robot(q) - tgt, dim=-1)
    return q.reshape(*lead, n), err.reshape(lead)


def check_solver_options(max_iter, damping, tol, max_step) -> None:
    """The solver options of :func:`inverse_kinematics`: ``max_iter`` an integer >= 0,
    ``damping`` and ``tol`` finite >= 0, ``max_step`` finite > 0 (NaN would make every
    step NaN, or stop the solver before its first step, without a word)."""
    check_integer("max_iter", max_iter, 0)
    check_number("damping", damping, 0.0)
    check_number("tol", tol, 0.0)
    check_number("max_step", max_step, 0.0, lower_open=True)


def check_finite(x: torch.Tensor, what: str, axis: str = "point") -> None:
    """Refuse NaN or inf in targets or start postures, naming the first bad entry.

    Args:
        x: ``(..., c)`` points or joint values.
        what: the argument's name, used in the message.
        axis: what the second-to-last axis indexes (``"point"``, ``"way-point"``).
    """
    bad = ~torch.isfinite(x)
    if bool(bad.any()):
        where = [int(v) for v in bad.nonzero()[0]]
        at = f" ({axis} {where[-2]})" if len(where) >= 2 else ""
        raise ValueError(f"{what}: non-finite value {x[tuple(where)].item()} at index "
                         f"{tuple(where)}{at}")


def _dls_step(J: torch.Tensor, e: torch.Tensor, lam2: float, eye: torch.Tensor) -> torch.Tensor:
    """Damped least-squares step ``J^T (J J^T + lam2 I)^-1 e``: J ``(B, 3, n)``, e ``(B, 3)``
    -> ``(B, n)``."""
    A = J @ J.transpose(-1, -2) + lam2 * eye
    return (J.transpose(-1, -2) @ torch.linalg.solve(A, e.unsqueeze(-1))).squeeze(-1)


def inverse_kinematics_trajectory(
    robot: Robot,
    targets,
    q0=None,
    max_iter: int = 200,
    damping: float = 1e-2,
    tol: float = 1e-5,
    respect_limits: bool = True,
    max_step: float = 0.3,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Joint trajectories through Cartesian way-points, warm-starting each point.

    Point ``t`` is solved by :func:`inverse_kinematics` starting from the solution of point
    ``t - 1`` (point 0 from ``q0``), so a smooth Cartesian path gives a smooth joint path.
    Loops over time, vectorised over the batch.

    Args:
        robot: a :class:`Robot`.
        targets: way-points ``(T, 3)`` or ``(..., T, 3)`` (e.g. ``(B, T, 3)``).
        q0: start configuration for the first way-point ``(n,)`` or ``(..., n)``, or ``None``
            for ``robot.default_posture()``.
        max_iter: as for :func:`inverse_kinematics`.
        damping: as for :func:`inverse_kinematics`.
        tol: as for :func:`inverse_kinematics`.
        respect_limits: as for :func:`inverse_kinematics`.
        max_step: as for :func:`inverse_kinematics`.

    Returns:
        ``(q, err)``: joint trajectories ``(..., T, n)`` and position errors ``(..., T)``.
    """
    tgt = as_points(targets, "targets", dtype=robot.dtype, device=robot.device)
    if tgt.ndim < 2:
        raise ValueError(f"targets: expected shape (T, 3) or (..., T, 3), got {tuple(tgt.shape)}")
    check_solver_options(max_iter, damping, tol, max_step)
    check_finite(tgt, "targets", "way-point")
    n = robot.n_joints
    lead, T = tgt.shape[:-2], tgt.shape[-2]
    q_prev = robot.default_posture() if q0 is None else robot.as_joints(q0, "q0")
    q_prev = q_prev.expand(*lead, n)
    qs, errs = [], []
    for t in range(T):
        q_prev, e = inverse_kinematics(
            robot,
            tgt[..., t, :],
            q0=q_prev,
            max_iter=max_iter,
            damping=damping,
            tol=tol,
            respect_limits=respect_limits,
            max_step=max_step,
        )
        qs.append(q_prev)
        errs.append(e)
    if T == 0:
        return tgt.new_zeros(*lead, 0, n), tgt.new_zeros(*lead, 0)
    return torch.stack(qs, dim=-2), torch.stack(errs, dim=-1)


