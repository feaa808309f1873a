"""Discrete dynamical movement primitives (DMPs) over the phase: the pieces of eq. (21)-(22).

Time is normalized to the phase ``u = (t - t0) / tau`` in [0, 1] (``tau`` the duration), so
the transformation system of eq. (22) with the paper's speed ``1 / tau`` reads

    ``q'' = alpha_y (beta_y (g - q) - q') + f(u)``,   ``f(u) = s(u) psi(s(u))^T w``   (eq. 21)

with derivatives in phase (``q' = tau dq/dt``, ``q'' = tau^2 d^2q/dt^2``), goal ``g`` and
the canonical system ``s(u) = exp(-alpha_z u)`` (Ijspeert et al. 2013). These are the
conventions of ``movement_primitives.dmp.DMP`` (alpha_y = 25, beta_y = 6.25, alpha_z =
-log 0.01, RBF overlap 0.8), against which the tests compare.

Why not :class:`torchpromp.core.basis.RBFBasis`: the DMP basis lives in the exponentially
decaying canonical phase ``s``; its centres ``exp(-alpha_z i / (N - 1))`` crowd towards
``s = 0`` and each RBF needs its *own* width (overlap 0.8 with its neighbour), while
``RBFBasis`` has one width for all centres. The forcing term is also gated by ``s``.

Because ``f`` is linear in ``w`` and eq. (22) is linear in ``g``, an observed position
trajectory gives the linear pseudo-observation ``q'' + alpha_y q' + alpha_y beta_y q =
s psi^T w + alpha_y beta_y g`` (:func:`pseudo_observations`): Gaussian conditioning on it
is exact. Its velocities and accelerations are finite differences of the positions
(:func:`finite_differences`), which is what makes the method sensitive to sparse and noisy
observations (Sect. 3.4).
"""

from __future__ import annotations

import math

import torch

from ..data.validation import check_integer, check_number

__all__ = ["DMPBasis", "canonical_phase", "difference_matrix", "finite_differences",
           "forcing_targets", "pseudo_observations", "rollout"]

#: alpha_z such that the canonical phase decays to 0.01 at u = 1 (movement_primitives).
ALPHA_Z = -math.log(0.01)


def canonical_phase(u: torch.Tensor, alpha_z: float = ALPHA_Z) -> torch.Tensor:
    """Canonical system ``s(u) = exp(-alpha_z u)`` (solution of ``s' = -alpha_z s``, s(0)=1).

    Args:
        u: ``(...)`` normalized time in [0, 1].
        alpha_z: decay rate.

    Returns:
        ``(...)`` phase values in (0, 1].
    """
    return torch.exp(-alpha_z * u)


class DMPBasis:
    """Forcing-term features ``s psi(s) / sum psi(s)`` of eq. (21) over the canonical phase.

    Args:
        n_basis: N (>= 2), RBFs per DoF.
        alpha_z: canonical decay rate.
        overlap: value of one RBF at its neighbour's centre (sets the per-RBF widths).

    Attributes:
        centers: ``(N,)`` centres ``s(i / (N - 1))``.
        widths: ``(N,)`` ``-log(overlap) / (c_{i+1} - c_i)^2`` (the last repeats).
    """

    def __init__(self, n_basis: int = 15, alpha_z: float = ALPHA_Z, overlap: float = 0.8):
        n_basis = check_integer("DMPBasis: n_basis", n_basis, 2)
        alpha_z = check_number("DMPBasis: alpha_z", alpha_z, 0.0, lower_open=True)
        overlap = check_number("DMPBasis: overlap", overlap, 0.0, 1.0, lower_open=True,
                               upper_open=True)
        self.n_basis, self.alpha_z, self.overlap = n_basis, alpha_z, overlap
        grid = torch.linspace(0.0, 1.0, n_basis, dtype=torch.float64)
        self.centers = canonical_phase(grid, self.alpha_z)
        w = -math.log(self.overlap) / (self.centers[1:] - self.centers[:-1]) ** 2
        self.widths = torch.cat([w, w[-1:]])

    def __call__(self, u) -> torch.Tensor:
        """Features at normalized times: u ``(..., T)`` -> ``(..., T, N)``."""
        u = torch.as_tensor(u, dtype=torch.float64)
        s = canonical_phase(u, self.alpha_z)
        e = -self.widths * (s[..., None] - self.centers) ** 2
        act = torch.softmax(e, dim=-1)          # exp(e) / sum exp(e): the normalized RBFs
        return s[..., None] * act


def finite_differences(u: torch.Tensor, y: torch.Tensor):
    """First and second derivatives by finite differences (``numpy.gradient`` rule).

    Second-order central differences inside (exact for non-uniform spacing, torch's
    ``torch.gradient`` with coordinates), first-order one-sided at both ends; the second
    derivative is the difference of the first.

    Args:
        u: ``(T,)`` strictly increasing abscissae (T >= 2).
        y: ``(T, P)`` values.

    Returns:
        ``(dy (T, P), ddy (T, P))``.
    """
    dy = torch.gradient(y, spacing=(u,), dim=0)[0]
    ddy = torch.gradient(dy, spacing=(u,), dim=0)[0]
    return dy, ddy


def difference_matrix(u: torch.Tensor) -> torch.Tensor:
    """``(T, T)`` matrix ``G`` with ``G @ y`` = the first derivative of :func:`finite_differences`.

    Finite differences are linear in the values, so applying them to the identity gives
    their matrix (used to propagate position noise to the pseudo-observations).
    """
    eye = torch.eye(u.shape[0], dtype=torch.float64)
    return torch.gradient(eye, spacing=(u,), dim=0)[0]


def forcing_targets(u: torch.Tensor, y: torch.Tensor, alpha_y: float, beta_y: float,
                    final_velocity: bool = False) -> torch.Tensor:
    """Forcing values that make eq. (22) reproduce a demo: ``f = q'' - alpha_y (beta_y (g -
    q) - q')`` with ``g = q(1)`` (Ijspeert et al. 2013; ``movement_primitives``'s imitation).

    Args:
        u: ``(T,)`` normalized times in [0, 1].
        y: ``(T, P)`` positions.
        alpha_y: spring-damper gains of eq. (22).
        beta_y: spring-damper gains of eq. (22).
        final_velocity: keep the final velocity; False sets the last velocity to 0 before
            the second difference (a DMP comes to rest at its goal). The last
            acceleration is always 0.

    Returns:
        ``(T, P)`` forcing values.
    """
    dy = torch.gradient(y, spacing=(u,), dim=0)[0]
    if not final_velocity:
        dy[-1] = 0.0               # before differencing again, as movement_primitives does
    ddy = torch.gradient(dy, spacing=(u,), dim=0)[0]
    ddy[-1] = 0.0
    return ddy - alpha_y * (beta_y * (y[-1] - y) - dy)


def pseudo_observations(u: torch.Tensor, y: torch.Tensor, alpha_y: float, beta_y: float):
    """The linear observation of DMP parameters given by observed positions (eq. 21-22).

    ``r = q'' + alpha_y q' + alpha_y beta_y q = s psi(s)^T w + alpha_y beta_y g``, with the
    derivatives from :func:`finite_differences` of the positions, so at least 3 consecutive
    positions are needed.

    Args:
        u: ``(n,)`` strictly increasing normalized times of the observations.
        y: ``(n, P)`` observed positions.
        alpha_y: gains of eq. (22).
        beta_y: gains of eq. (22).

    Returns:
        ``(r (n, P), A (n, n))`` with ``r = A @ y`` (A maps positions to pseudo-observations).
    """
    G = difference_matrix(u)
    eye = torch.eye(u.shape[0], dtype=torch.float64)
    A = G @ G + alpha_y * G + alpha_y * beta_y * eye
    return A @ y, A


def rollout(basis: DMPBasis, weights: torch.Tensor, start: torch.Tensor, goal: torch.Tensor,
            u_out: torch.Tensor, alpha_y: float, beta_y: float,
            max_step: float = 0.005) -> torch.Tensor:
    """Integrate eq. (22) from rest at ``start`` (classic RK4) and return the positions.

    Args:
        basis: the forcing-term features.
        weights: ``(..., P, N)`` forcing weights.
        start: ``(..., P)`` start positions (zero start velocity).
        goal: ``(..., P)`` goals.
        u_out: ``(T,)`` normalized output times in [0, 1] (any order).
        alpha_y: gains of eq. (22).
        beta_y: gains of eq. (22).
        max_step: largest RK4 step in normalized time; the steps hit every output time.

    Returns:
        ``(..., T, P)`` positions at ``u_out``.
    """
    u_out = torch.as_tensor(u_out, dtype=torch.float64).reshape(-1)
    grid, inv = torch.unique(torch.cat([u_out.new_zeros(1), u_out]), return_inverse=True)
    knots, at = [grid[:1]], [0]
    for a, b in zip(grid[:-1].tolist(), grid[1:].tolist()):
        n = max(1, math.ceil((b - a) / max_step - 1e-9))
        knots.append(torch.linspace(a, b, n + 1, dtype=torch.float64)[1:])
        at.append(at[-1] + n)
    t = torch.cat(knots)                                             # fine grid, hits grid
    h = t[1:] - t[:-1]
    mid = 0.5 * (t[1:] + t[:-1])
    f_knot = torch.einsum("...pn,tn->...tp", weights, basis(t))     # (..., S, P)
    f_mid = torch.einsum("...pn,tn->...tp", weights, basis(mid))

    def acc(q, v, f):
        return alpha_y * (beta_y * (goal - q) - v) + f

    q, v = start.clone(), torch.zeros_like(start)
    out = [q]
    for k in range(h.shape[0]):
        dt, f0, fm, f1 = float(h[k]), f_knot[..., k, :], f_mid[..., k, :], f_knot[..., k + 1, :]
        k1v, k1a = v, acc(q, v, f0)
        k2v, k2a = v + 0.5 * dt * k1a, acc(q + 0.5 * dt * k1v, v + 0.5 * dt * k1a, fm)
        k3v, k3a = v + 0.5 * dt * k2a, acc(q + 0.5 * dt * k2v, v + 0.5 * dt * k2a, fm)
        k4v, k4a = v + dt * k3a, acc(q + dt * k3v, v + dt * k3a, f1)
        q = q + dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        v = v + dt / 6.0 * (k1a + 2 * k2a + 2 * k3a + k4a)
        out.append(q)
    traj = torch.stack(out, dim=-2)                                  # (..., S, P)
    on_grid = torch.tensor(at)                                       # grid points in t
    return traj[..., on_grid[inv[1:]], :]
