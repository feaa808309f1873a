"""Normalized Gaussian radial basis functions over the phase (eq. 1-3) and their derivative.

``psi_b(z) = exp(-(z - c_b)^2 / (2 h)) / sum_j exp(-(z - c_j)^2 / (2 h))`` with centres
``c_b`` (default ``linspace(0, 1, N)``) and width ``h`` (a variance in phase units). The
default width is the one of ``movement_primitives`` (overlap 0.7 between neighbours):
``h = -1 / (8 N^2 log 0.7)``.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

PHASE_TOL = 1e-9


def check_phase(phase: torch.Tensor, what: str = "phase") -> None:
    """Raise ``ValueError`` if a phase is non-finite or outside [0, 1] (NaN allowed = missing).

    Args:
        phase: ``(...)`` phases (any shape).
        what: the argument's name, used in the message.
    """
    finite = phase[~torch.isnan(phase)]
    if finite.numel() == 0:
        return
    if not bool(torch.isfinite(finite).all()):
        raise ValueError(f"{what}: contains inf")
    lo, hi = float(finite.min()), float(finite.max())
    if lo < -PHASE_TOL or hi > 1 + PHASE_TOL:
        bad = ((phase < -PHASE_TOL) | (phase > 1 + PHASE_TOL)).nonzero()[0].tolist()
        raise ValueError(
            f"{what}: phase must lie in [0, 1] (z = (t - t0) / (t_end - t0)); got values in "
            f"[{lo:.6g}, {hi:.6g}], first bad entry at index {bad}")


class RBFBasis(nn.Module):
    """Normalized Gaussian RBF basis ``psi(z)`` of eq. (1) over the phase z in [0, 1].

    Args:
        n_basis: N, the number of basis functions per DoF.
        width: h, the variance of each Gaussian in phase units; default
            ``-1 / (8 N^2 log 0.7)`` (neighbouring bases overlap by 0.7).
        centers: ``(N,)`` centres; default ``linspace(0, 1, N)``.
        normalize: divide by the sum of activations (the usual ProMP choice).
    """

    def __init__(self, n_basis: int = 20, width: float | None = None, centers=None,
                 normalize: bool = True):
        super().__init__()
        if int(n_basis) < 1:
            raise ValueError(f"n_basis must be >= 1, got {n_basis}")
        self.n_basis = int(n_basis)
        if centers is None:
            c = torch.linspace(0.0, 1.0, self.n_basis, dtype=torch.float64)
        else:
            c = torch.as_tensor(centers, dtype=torch.float64).reshape(-1).clone()
            if c.shape[0] != self.n_basis:
                raise ValueError(f"centers has {c.shape[0]} entries, n_basis is {self.n_basis}")
        if width is not None and (isinstance(width, (str, bytes, bool))
                                  or not isinstance(width, (int, float, np.number))):
            raise TypeError(f"width (basis_width): expected a number > 0 or None, got "
                            f"{width!r}")
        self.width = float(width) if width is not None else -1.0 / (
            8.0 * self.n_basis ** 2 * math.log(0.7))
        if not self.width > 0:
            raise ValueError(f"width (basis_width) must be > 0, got {self.width}")
        self.normalize = bool(normalize)
        self.register_buffer("centers", c)
        self._row_cache = None

    def config(self) -> dict:
        """JSON-serializable constructor arguments."""
        return {"n_basis": self.n_basis, "width": self.width,
                "centers": self.centers.tolist(), "normalize": self.normalize}

    def _raw(self, phase: torch.Tensor):
        z = torch.as_tensor(phase, dtype=self.centers.dtype, device=self.centers.device)
        d = z.unsqueeze(-1) - self.centers  # (..., T, N)
        # Subtracting the row max of the exponent keeps the normalization finite far from
        # every centre; it cancels in psi and psi'.
        e = -d.pow(2) / (2.0 * self.width)
        if self.normalize:
            e = e - e.amax(-1, keepdim=True)
        return d, torch.exp(e)

    def row_numpy(self, phase: float) -> np.ndarray:
        """``psi(z)`` (eq. 1) at one float phase as a new float64 numpy array ``(N,)``.

        The streaming hot path calls this per observation: a handful of numpy calls on N
        numbers (``exp(-(z - c)^2 / (2 h))``, then one division by the sum), no torch
        operator. For a phase in [0, 1] whose nearest centre is close enough that no
        activation underflows (checked once per basis), the row-max shift of
        :meth:`forward` is skipped: it cancels in the normalization. It does not check the
        phase (a NaN phase gives a NaN row). Equal to :meth:`forward` (tested to 1e-12).

        Args:
            phase: z, a Python float (or anything ``float()`` accepts).

        Returns:
            ``(N,)`` float64 basis values (summing to 1 when ``normalize``).
        """
        cache = self._row_cache
        if cache is None:
            cache = self._row_cache = self._numpy_row_setup()
        c, inv2h, unshifted = cache
        z = float(phase)
        d2 = c - z
        d2 *= d2
        if not self.normalize:
            d2 *= inv2h
            return np.exp(d2, out=d2)
        if unshifted and 0.0 <= z <= 1.0:
            d2 *= inv2h
        else:
            d2 -= d2.min()
            d2 *= inv2h
        e = np.exp(d2, out=d2)
        e /= e.sum()
        return e

    def _numpy_row_setup(self):
        """``(centres (N,) float64 numpy, -1 / (2 h), unshifted ok on [0, 1])``."""
        c = np.ascontiguousarray(self.centers.detach().cpu().double().numpy()).copy()
        inv2h = -0.5 / self.width
        # the farthest any phase in [0, 1] lies from its nearest centre: at 0, 1 or a
        # midpoint of two neighbouring centres; within -600 the nearest activation stays a
        # normal float64 (exp(-708) underflows), so the shift is not needed
        s = np.sort(c)
        cand = np.clip(np.concatenate([[0.0, 1.0], 0.5 * (s[1:] + s[:-1])]), 0.0, 1.0)
        far = float(np.min((cand[:, None] - c) ** 2, axis=1).max())
        return c, inv2h, far * inv2h > -600.0

    def row(self, phase: float) -> torch.Tensor:
        """``psi(z)`` (eq. 1) at one float phase, in the centres' dtype and device.

        :meth:`row_numpy` as a tensor. Equal to ``forward`` (tested to 1e-12).

        Args:
            phase: one phase in [0, 1], a Python float (scalar).

        Returns:
            ``(N,)`` basis values.
        """
        out = torch.from_numpy(self.row_numpy(phase))
        cen = self.centers
        if cen.dtype == torch.float64 and cen.device.type == "cpu":
            return out
        return out.to(dtype=cen.dtype, device=cen.device)

    def forward(self, phase) -> torch.Tensor:
        """Basis values ``psi(z)`` (eq. 1; divided by their sum unless
        ``normalize=False``).

        Args:
            phase: ``(..., T)`` phases (tensor, array or number; not range-checked here).

        Returns:
            ``(..., T, N)`` basis values.
        """
        _, g = self._raw(phase)
        if self.normalize:
            g = g / g.sum(-1, keepdim=True)
        return g

    def derivative(self, phase) -> torch.Tensor:
        """Analytic ``d psi / dz``.

        Velocities in time follow as ``dq/dt = psi'(z)^T w / duration`` (eq. 1).

        Args:
            phase: ``(..., T)`` phases (tensor, array or number).

        Returns:
            ``(..., T, N)`` derivatives of the basis values with respect to the phase.
        """
        d, g = self._raw(phase)
        dg = -d / self.width * g
        if not self.normalize:
            return dg
        s = g.sum(-1, keepdim=True)
        ds = dg.sum(-1, keepdim=True)
        return (dg * s - g * ds) / s.pow(2)
