"""A 3-link planar arm in gravity (Sect. 5.3, Fig. 20 of Maeda et al. 2017).

The arm moves in the vertical x-y plane (y up, gravity ``-g`` along y) with its base at the
origin. Joint ``i`` is revolute; ``q1`` is measured from the +x axis, ``q2, q3`` relative
to the previous link (counter-clockwise positive). Default links (uniform rods):

====  ==========  ========  =====================  =================
link  length [m]  mass [kg] centre of mass [m]     inertia [kg m^2]
====  ==========  ========  =====================  =================
1     0.50        2.0       0.25 (mid-link)        m l^2 / 12
2     0.40        1.5       0.20                   m l^2 / 12
3     0.30        0.8       0.15                   m l^2 / 12
====  ==========  ========  =====================  =================

Dynamics ``M(q) qdd + C(q, qd) qd + g(q) = u`` by a recursive Newton-Euler pass written
for the planar chain (:meth:`PlanarArm.inverse_dynamics`); forward dynamics solves with the
mass matrix. The low-gain joint PD controller of the paper is
``u = u_ff + kp (q_ref - q) + kd (qd_ref - qd)`` with default ``kp = (150, 90, 15)`` Nm/rad
and ``kd = (15, 9, 0.6)`` Nm s/rad: compliant; without feed-forward torques it sags under
gravity, with an end-point RMS tracking error of 0.10-0.15 m on the reaches of
:func:`planar_arm` (the paper reports 0.153 m), and about 0.1 mm with the ideal torques.

:func:`planar_arm` builds the demonstrations: straight end-point reaches (minimum-jerk
along a line, the end link's orientation interpolated alike) from a common start posture
to the targets ``rA..rD`` (training, labels 0-3) and ``rE`` (test, label 4), pairing the
joint positions ``q1..q3`` (rad, observed) with the ideal torques ``u1..u3`` (Nm) that
track them exactly.
"""

from __future__ import annotations

import numpy as np
import torch

from ..data.demonstrations import Demonstrations
from ..data.validation import check_integer, check_number
from .checks import check_count, check_nonnegative, check_positive, check_rng_seed
from .human import as_generator, min_jerk_profile

__all__ = ["PLANAR_START", "PLANAR_TARGETS", "PlanarArm", "planar_arm"]

#: End-point targets [m]: rA..rD for training (labels 0-3), rE for testing (label 4).
PLANAR_TARGETS = {
    "rA": (0.85, 0.45), "rB": (0.45, 0.85), "rC": (0.15, 0.95), "rD": (0.95, 0.05),
    "rE": (0.62, 0.62),
}
#: Start posture [rad] of every reach (end point at about (0.81, -0.23) m, end link at 0.7 rad).
PLANAR_START = (-1.2, 1.3, 0.6)


def _rnea(xp, q, qd, qdd, lengths, com, masses, inertia, gravity):
    """Planar recursive Newton-Euler, written for numpy or torch (``xp``) arrays ``(..., 3)``.

    Forward pass: link angle ``th_i``, angular velocity ``w_i`` and acceleration ``a_i``
    (sums over joints), acceleration of each joint and centre of mass (the base accelerates
    upwards at ``g`` to account for gravity). Backward pass: the force ``f_i`` that link
    ``i - 1`` exerts on link ``i`` and the joint torque ``n_i`` (moments about joint ``i``).
    """
    th = w = al = 0.0
    ax, ay = 0.0 * q[..., 0], 0.0 * q[..., 0] + gravity
    links = []
    for i in range(3):
        th, w, al = th + q[..., i], w + qd[..., i], al + qdd[..., i]
        c, s = xp.cos(th), xp.sin(th)
        l, lc = lengths[i], com[i]
        acx = ax - al * lc * s - w * w * lc * c        # a + al x rc - w^2 rc
        acy = ay + al * lc * c - w * w * lc * s
        links.append((c, s, al, acx, acy))
        ax = ax - al * l * s - w * w * l * c
        ay = ay + al * l * c - w * w * l * s
    fx = fy = n = 0.0
    tau = [None] * 3
    for i in (2, 1, 0):
        c, s, al, acx, acy = links[i]
        l, lc = lengths[i], com[i]
        fnx, fny = fx, fy
        fx, fy = masses[i] * acx + fnx, masses[i] * acy + fny
        # n_i = I al + n_{i+1} + rc x f_i + (r - rc) x f_{i+1}
        n = (inertia[i] * al + n + lc * (c * fy - s * fx)
             + (l - lc) * (c * fny - s * fnx))
        tau[i] = n
    return xp.stack(tau, axis=-1)


class PlanarArm:
    """A 3-link planar arm in the vertical plane, batched over any leading dims.

    Args:
        lengths: link lengths ``(3,)`` [m].
        masses: link masses ``(3,)`` [kg].
        com: centre-of-mass distances from each joint ``(3,)`` [m] (default mid-links).
        inertia: link inertias about their centres of mass ``(3,)`` [kg m^2]
            (default uniform rods ``m l^2 / 12``).
        gravity: gravitational acceleration [m/s^2].
        kp: default proportional PD gains ``(3,)`` used by :meth:`rollout`.
        kd: default derivative PD gains ``(3,)`` used by :meth:`rollout`.

    All methods take and return float64 tensors ``(..., 3)`` (numpy arrays accepted).
    """

    def __init__(self, lengths=(0.5, 0.4, 0.3), masses=(2.0, 1.5, 0.8), com=None,
                 inertia=None, gravity: float = 9.81, kp=(150.0, 90.0, 15.0), kd=(15.0, 9.0, 0.6)):
        f = lambda x: torch.as_tensor(np.asarray(x, dtype=np.float64))
        self.lengths = f(lengths)
        self.masses = f(masses)
        self.com = f(com) if com is not None else 0.5 * self.lengths
        self.inertia = (f(inertia) if inertia is not None
                        else self.masses * self.lengths ** 2 / 12.0)
        self.gravity = float(gravity)
        self.kp = f(kp)
        self.kd = f(kd)

    @staticmethod
    def _t(x):
        return torch.as_tensor(x, dtype=torch.float64)

    # ------------------------------------------------------------------ kinematics
    def link_positions(self, q) -> torch.Tensor:
        """Joint and end-point positions (base, elbow, wrist, end).

        Args:
            q: ``(..., 3)`` joint angles [rad].

        Returns:
            ``(..., 4, 2)`` positions [m].
        """
        q = self._t(q)
        th = torch.cumsum(q, dim=-1)
        seg = self.lengths[:, None] * torch.stack([torch.cos(th), torch.sin(th)], dim=-1)
        pts = torch.cumsum(seg, dim=-2)                       # (..., 3, 2)
        return torch.cat([torch.zeros_like(pts[..., :1, :]), pts], dim=-2)

    def forward_kinematics(self, q) -> torch.Tensor:
        """End-point position.

        Args:
            q: ``(..., 3)`` joint angles [rad].

        Returns:
            ``(..., 2)`` end-point position [m].
        """
        return self.link_positions(q)[..., -1, :]

    def task_jacobian(self, q) -> torch.Tensor:
        """Jacobian of the task coordinates ``(x, y, phi)``, ``phi = q1 + q2 + q3``.

        Args:
            q: ``(..., 3)`` joint angles [rad].

        Returns:
            ``(..., 3, 3)`` Jacobian (rows ``x, y, phi``, columns the joints).
        """
        q = self._t(q)
        th = torch.cumsum(q, dim=-1)
        lc, ls = self.lengths * torch.cos(th), self.lengths * torch.sin(th)
        # d x / d q_j = -sum_{i >= j} l_i sin(th_i)
        jx = -torch.flip(torch.cumsum(torch.flip(ls, [-1]), -1), [-1])
        jy = torch.flip(torch.cumsum(torch.flip(lc, [-1]), -1), [-1])
        return torch.stack([jx, jy, torch.ones_like(jx)], dim=-2)

    def inverse_kinematics(self, p, phi, elbow: float = 1.0) -> torch.Tensor:
        """Analytic inverse kinematics.

        Args:
            p: ``(..., 2)`` end-point position [m].
            phi: ``(...)`` end-link angle [rad].
            elbow: ``+1`` (default) picks ``q2 > 0``, ``-1`` the other elbow.

        Returns:
            ``(..., 3)`` joint angles [rad].

        Raises:
            ValueError: a target is out of reach.
        """
        p, phi = self._t(p), self._t(phi)
        l1, l2, l3 = self.lengths
        w = p - l3 * torch.stack([torch.cos(phi), torch.sin(phi)], dim=-1)
        c2 = (w.pow(2).sum(-1) - l1 ** 2 - l2 ** 2) / (2 * l1 * l2)
        if bool((c2.abs() > 1).any()):
            raise ValueError("PlanarArm.inverse_kinematics: target out of reach")
        q2 = elbow * torch.acos(c2)
        q1 = torch.atan2(w[..., 1], w[..., 0]) - torch.atan2(l2 * torch.sin(q2),
                                                             l1 + l2 * torch.cos(q2))
        return torch.stack([q1, q2, phi - q1 - q2], dim=-1)

    # ------------------------------------------------------------------ dynamics
    def _params(self):
        f = lambda x: [float(v) for v in x]
        return (f(self.lengths), f(self.com), f(self.masses), f(self.inertia), self.gravity)

    def inverse_dynamics(self, q, qd, qdd) -> torch.Tensor:
        """Joint torques ``u = M(q) qdd + C(q, qd) qd + g(q)`` ``(..., 3)`` [Nm].

        Recursive Newton-Euler for the planar chain; gravity enters as an upward
        acceleration of the base.

        Args:
            q: ``(..., 3)`` joint angles [rad].
            qd: ``(..., 3)`` joint velocities [rad/s] (broadcast against ``q``).
            qdd: ``(..., 3)`` joint accelerations [rad/s^2] (broadcast against ``q``).

        Returns:
            ``(..., 3)`` joint torques [Nm].
        """
        q, qd, qdd = torch.broadcast_tensors(self._t(q), self._t(qd), self._t(qdd))
        return _rnea(torch, q, qd, qdd, *self._params())

    def _mass_and_bias(self, q, qd):
        """``M(q)`` ``(..., 3, 3)`` and ``C(q, qd) qd + g(q)`` ``(..., 3)`` from one batched
        Newton-Euler pass (``M e_j = ID(q, 0, e_j) - ID(q, 0, 0)``)."""
        z = torch.zeros_like(q)
        eye = torch.eye(3, dtype=torch.float64)
        Q = q.expand(5, *q.shape)
        QD = torch.stack([qd, z, z, z, z])
        QDD = torch.stack([z, z, eye[0].expand_as(q), eye[1].expand_as(q), eye[2].expand_as(q)])
        out = self.inverse_dynamics(Q, QD, QDD)
        M = (out[2:] - out[1]).movedim(0, -1)          # columns j
        return 0.5 * (M + M.transpose(-1, -2)), out[0]

    def mass_matrix(self, q) -> torch.Tensor:
        """The joint-space mass matrix ``M(q)``, symmetric positive definite.

        Args:
            q: ``(..., 3)`` joint angles [rad].

        Returns:
            ``(..., 3, 3)`` ``M(q)`` [kg m^2].
        """
        q = self._t(q)
        return self._mass_and_bias(q, torch.zeros_like(q))[0]

    def forward_dynamics(self, q, qd, u) -> torch.Tensor:
        """Joint accelerations ``qdd = M(q)^-1 (u - C(q, qd) qd - g(q))``.

        Args:
            q: ``(..., 3)`` joint angles [rad].
            qd: ``(..., 3)`` joint velocities [rad/s].
            u: ``(..., 3)`` joint torques [Nm] (the three broadcast against each other).

        Returns:
            ``(..., 3)`` joint accelerations [rad/s^2].
        """
        q, qd, u = torch.broadcast_tensors(self._t(q), self._t(qd), self._t(u))
        M, bias = self._mass_and_bias(q, qd)
        # M is symmetric positive definite; a 3x3 LU solve is exact enough and far cheaper
        # than torch's Cholesky for tiny matrices on the CPU.
        return torch.linalg.solve(M, (u - bias).unsqueeze(-1)).squeeze(-1)

    def rollout(self, q0, qd0, torques, dt: float, kp=None, kd=None, q_ref=None,
                qd_ref=None, substeps: int = 1, return_velocity: bool = False):
        """Simulate the arm under feed-forward torques plus a joint PD controller (RK4).

        ``u(t) = torques(t) + kp (q_ref(t) - q) + kd (qd_ref(t) - qd)``, with ``torques``,
        ``q_ref`` and ``qd_ref`` linearly interpolated between samples.

        Args:
            q0: initial joint positions ``(3,)`` [rad].
            qd0: initial joint velocities ``(3,)`` [rad/s].
            torques: feed-forward torques ``(T, 3)`` [Nm] at times ``k * dt``.
            dt: sample period [s].
            kp: proportional gains ``(3,)`` (default the arm's ``kp``).
            kd: derivative gains ``(3,)`` (default the arm's ``kd``).
            q_ref: reference ``(T, 3)`` [rad] for the PD, or None for no feedback.
            qd_ref: reference velocities ``(T, 3)``; default: central differences of q_ref.
            substeps: RK4 steps per sample period.
            return_velocity: also return the joint velocities.

        Returns:
            ``q (T, 3)`` with ``q[0] = q0`` (and ``qd (T, 3)`` if ``return_velocity``).
        """
        # The integration runs in NumPy (per-step torch overhead dominates for one arm).
        dt = check_number("PlanarArm.rollout: dt", dt, 0.0, lower_open=True)
        substeps = check_integer("PlanarArm.rollout: substeps", substeps, 1)
        tau = np.asarray(torques, dtype=np.float64)
        if tau.ndim != 2 or tau.shape[1] != 3:
            raise ValueError(f"PlanarArm.rollout: torques must be (T, 3), got shape "
                             f"{tau.shape}")
        T = tau.shape[0]
        kp = np.asarray(self.kp if kp is None else kp, dtype=np.float64)
        kd = np.asarray(self.kd if kd is None else kd, dtype=np.float64)
        if q_ref is not None:
            q_ref = np.asarray(q_ref, dtype=np.float64)
            qd_ref = (np.gradient(q_ref, dt, axis=0) if qd_ref is None
                      else np.asarray(qd_ref, dtype=np.float64))
        params = self._params()
        eye = np.eye(3)

        def lerp(x, k, s):
            return x[k] if k + 1 >= T else (1 - s) * x[k] + s * x[k + 1]

        def f(state, k, s):
            q, qd = state[:3], state[3:]
            u = lerp(tau, k, s)
            if q_ref is not None:
                u = u + kp * (lerp(q_ref, k, s) - q) + kd * (lerp(qd_ref, k, s) - qd)
            Q = np.broadcast_to(q, (5, 3))
            QD = np.stack([qd, 0 * qd, 0 * qd, 0 * qd, 0 * qd])
            QDD = np.concatenate([np.zeros((2, 3)), eye])
            out = _rnea(np, Q, QD, QDD, *params)
            M = (out[2:] - out[1]).T
            return np.concatenate([qd, np.linalg.solve(M, u - out[0])])

        x = np.concatenate([np.asarray(q0, dtype=np.float64).reshape(3),
                            np.asarray(qd0, dtype=np.float64).reshape(3)])
        out = [x]
        h = dt / substeps
        for k in range(T - 1):
            for j in range(substeps):
                s0, s1 = j / substeps, (j + 1) / substeps
                sm = 0.5 * (s0 + s1)
                k1 = f(x, k, s0)
                k2 = f(x + 0.5 * h * k1, k, sm)
                k3 = f(x + 0.5 * h * k2, k, sm)
                k4 = f(x + h * k3, k, s1)
                x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            out.append(x)
        X = torch.as_tensor(np.stack(out))
        return (X[:, :3], X[:, 3:]) if return_velocity else X[:, :3]

    # ------------------------------------------------------------------ reaches
    def straight_reach(self, target, duration: float = 2.0, dt: float = 0.01,
                       q_start=PLANAR_START, phi_end=None):
        """A straight end-point line from ``q_start`` to ``target`` with a minimum-jerk
        profile; the end-link angle moves from its start value to ``phi_end`` (default:
        pointing radially away from the base, ``atan2(y, x)`` of the target) alike.

        Args:
            target: ``(2,)`` end-point target [m].
            duration: reach duration [s] (> 0).
            dt: sample period [s] (> 0).
            q_start: ``(3,)`` start joint angles [rad] (default ``PLANAR_START``); its
                elbow sign is kept.
            phi_end: final end-link angle [rad] (default ``atan2(y, x)`` of the target).

        Returns:
            ``(t (T,), q, qd, qdd (T, 3))`` with ``T = round(duration / dt) + 1``.
        """
        duration = check_number("straight_reach: duration", duration, 0.0, lower_open=True)
        dt = check_number("straight_reach: dt", dt, 0.0, lower_open=True)
        if round(duration / dt) < 1:
            raise ValueError(f"straight_reach: duration ({duration} s) must be at least about "
                             f"one time step dt ({dt} s)")
        q_start = self._t(q_start)
        p0 = self.forward_kinematics(q_start)
        phi0 = q_start.sum()
        tg = self._t(target)
        phi1 = torch.atan2(tg[1], tg[0]) if phi_end is None else self._t(phi_end)
        n = round(duration / dt) + 1
        t = torch.arange(n, dtype=torch.float64) * dt
        s, ds, dds = (torch.as_tensor(v) for v in min_jerk_profile((t / t[-1]).numpy()))
        ds, dds = ds / t[-1], dds / t[-1] ** 2
        x0 = torch.cat([p0, phi0[None]])
        dx = torch.cat([tg - p0, (phi1 - phi0).reshape(1)])
        X, Xd, Xdd = x0 + s[:, None] * dx, ds[:, None] * dx, dds[:, None] * dx
        q = self.inverse_kinematics(X[:, :2], X[:, 2], elbow=float(torch.sign(q_start[1])))
        J = self.task_jacobian(q)
        qd = torch.linalg.solve(J, Xd.unsqueeze(-1)).squeeze(-1)
        th, w = torch.cumsum(q, -1), torch.cumsum(qd, -1)
        jdot_qd = torch.stack([-(self.lengths * torch.cos(th) * w ** 2).sum(-1),
                               -(self.lengths * torch.sin(th) * w ** 2).sum(-1),
                               torch.zeros_like(t)], dim=-1)
        qdd = torch.linalg.solve(J, (Xdd - jdot_qd).unsqueeze(-1)).squeeze(-1)
        return t, q, qd, qdd


def planar_arm(seed=0, split: str = "train", duration: float = 2.0, dt: float = 0.01,
               n_per_target: int = 1, target_noise: float = 0.0,
               arm: PlanarArm | None = None) -> Demonstrations:
    """Joint positions and ideal torques of straight reaches (Sect. 5.3, Fig. 20).

    Every demo starts at ``PLANAR_START`` and moves the end point along a straight line
    (minimum-jerk profile, ``duration`` s, sampled every ``dt`` s) to a target of
    ``PLANAR_TARGETS``: ``split="train"``: rA, rB, rC, rD (labels 0-3); ``"test"``: rE
    (label 4); ``"all"``: all five. The torques are the exact inverse dynamics
    ``u = M(q) qdd + C(q, qd) qd + g(q)`` of the reference, i.e. the feed-forward that makes
    the PD-controlled arm track it perfectly. As in the paper the data are noiseless; with
    ``target_noise > 0`` (std [m]) each demo's target is perturbed, and only then does
    ``seed`` matter (use it with ``n_per_target > 1``).

    Args:
        seed: numpy seed (integer >= 0, None) or ``numpy.random.Generator`` of the target
            perturbations.
        split: ``"train"`` (rA-rD), ``"test"`` (rE) or ``"all"``.
        duration: reach duration [s] (> 0).
        dt: sample period [s] (> 0).
        n_per_target: demos per target (an integer >= 1).
        target_noise: std [m] of the per-demo target perturbation (>= 0; default 0).
        arm: the :class:`PlanarArm` to simulate; default ``PlanarArm()``.

    Returns:
        Demonstrations, ``M = n_targets * n_per_target``, ``T = 201`` (defaults), ``D = 6``:
        ``q1, q2, q3`` (rad, observed), ``u1, u2, u3`` (Nm); ``labels``; ``targets``
        ``(M, 2)`` (the end points actually reached).
    """
    check_rng_seed("planar_arm", seed)
    n_per_target = check_count("planar_arm", "n_per_target", n_per_target)
    check_nonnegative("planar_arm", "target_noise", target_noise)
    check_positive("planar_arm", "duration", duration)
    check_positive("planar_arm", "dt", dt)
    rng = as_generator(seed)
    arm = PlanarArm() if arm is None else arm
    names = {"train": ["rA", "rB", "rC", "rD"], "test": ["rE"],
             "all": ["rA", "rB", "rC", "rD", "rE"]}
    if not isinstance(split, str) or split not in names:
        raise ValueError(f"planar_arm: split must be 'train', 'test' or 'all', got {split!r}")
    trajs, times, labels, targets = [], [], [], []
    all_names = list(PLANAR_TARGETS)
    for name in names[split]:
        for _ in range(n_per_target):
            tg = np.asarray(PLANAR_TARGETS[name], dtype=np.float64)
            if target_noise > 0:
                tg = tg + target_noise * rng.standard_normal(2)
            t, q, qd, qdd = arm.straight_reach(tg, duration, dt)
            u = arm.inverse_dynamics(q, qd, qdd)
            trajs.append(torch.cat([q, u], dim=-1))
            times.append(t)
            labels.append(all_names.index(name))
            targets.append(tg)
    demos = Demonstrations(trajs, times, dof_names=["q1", "q2", "q3", "u1", "u2", "u3"],
                           observed=["q1", "q2", "q3"], labels=labels)
    demos.targets = torch.as_tensor(np.stack(targets))
    return demos
