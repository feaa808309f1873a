"""Streaming recognition and prediction: one observation at a time (recursive eq. 5, 16-20).

:class:`OnlineConditioner` keeps, per component, only the Gaussian of the observed DoFs'
weights ``(P*N)``: observations depend on nothing else, and the robot's mean trajectory at
fixed output phases follows from it through a regression matrix precomputed once. Each
update is a rank-P Kalman step on that small state; the result equals the full
conditioning of :meth:`InteractionProMP.condition` (tested), at a fraction of its cost.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..core.linalg import LOG_2PI, cholesky


class OnlineConditioner:
    """Recursive conditioning of a fitted :class:`~torchpromp.InteractionProMP`.

    Args:
        model: a fitted model.
        dofs: the P observed DoFs (indices or names); default ``model.observed``.
        out_dofs: the Q predicted DoFs; default ``model.inferred``.
        phase_out: ``(T,)`` phases at which the predicted trajectory is kept.
        noise: observation noise variance, scalar or ``(P,)``; default ``model.obs_noise_``.

    Attributes (after each :meth:`update`):
        log_likelihood: ``(K,)`` ``log p(y*_1..t | k)``; probs ``(K,)``; component (int).
    """

    def __init__(self, model, dofs=None, out_dofs=None, phase_out=None, noise=None):
        model._check_fitted()
        self.model = model
        self.dofs = model._resolve(dofs, model.observed)
        self.out_dofs = model._resolve(out_dofs, model.inferred or range(model.n_dofs))
        if phase_out is None:
            phase_out = torch.linspace(0, 1, 100, dtype=torch.float64)
        _, phi_out, self.phase_out = model._output_basis(phase_out, self.out_dofs, False)
        self._phi_out = phi_out
        P = len(self.dofs)
        dt, dev = model.dtype, model.device
        if noise is None:
            r = model.obs_noise_[self.dofs]
        else:
            r = torch.as_tensor(noise, dtype=dt, device=dev).expand(P)
        self._R = torch.diag(r)
        self._logw = torch.log(model.weights_)
        self._lconst = P * LOG_2PI
        self.reset()

    def reset(self) -> None:
        """Back to the prior (no observations)."""
        m = self.model
        N, D, K = m.n_basis, m.n_dofs, m.n_components
        P, Q, T = len(self.dofs), len(self.out_dofs), self._phi_out.shape[0]
        obs = torch.as_tensor(self.dofs, device=m.device)
        out = torch.as_tensor(self.out_dofs, device=m.device)
        mu = m.means_.reshape(K, D, N)
        cov = m.covariances_.reshape(K, D, N, D, N)
        # Observations see only the observed weights w_o, so the posterior mean of the
        # outputs is E[y_out | w_o] averaged over p(w_o | y*): y0 + B (m_o - mu_o) with
        # B = Phi_out Sigma_{q,o} Sigma_oo^{-1}. The state is then just N(m_o, S_oo).
        self._mu_o = mu[:, obs].reshape(K, P * N)
        s_oo = cov[:, obs][:, :, :, obs].reshape(K, P * N, P * N)
        c_qo = cov[:, out][:, :, :, obs].reshape(K, Q, N, P * N)
        c = torch.einsum("tn,kqnf->ktqf", self._phi_out, c_qo).reshape(K, T * Q, P * N)
        L = cholesky(s_oo, what="observed-DoF weight covariance")
        self._B = torch.cholesky_solve(c.transpose(-1, -2), L).transpose(-1, -2).contiguous()
        self._y0 = torch.einsum("tn,kqn->ktq", self._phi_out, mu[:, out]).reshape(K, T * Q)
        # the state: Z = [S_oo | m_o], (K, P*N, P*N + 1); one contraction with psi gives
        # both H S_oo and H m_o, one batched product updates both (eq. 5)
        self._Z = torch.cat([s_oo, self._mu_o.unsqueeze(-1)], -1).contiguous()
        sign = torch.ones(P * N + 1, dtype=m.dtype, device=m.device)
        sign[-1] = -1.0
        self._sign = sign
        self.log_likelihood = torch.zeros(K, dtype=m.dtype, device=m.device)
        self.probs = m.weights_.clone()
        self.component = int(self.probs.argmax())
        self._shape = (T, Q)
        basis = m.basis_module
        self._c = basis.centers.detach().cpu().double().numpy()
        self._inv2h = -0.5 / basis.width
        self._normalize = basis.normalize
        # plain attributes: nn.Module attribute lookups cost microseconds on the hot path
        self._KPN = (K, P, N)
        self._dtype, self._device = m.dtype, m.device
        self._cpu64 = m.dtype == torch.float64 and m.device.type == "cpu"

    def _psi(self, z: float) -> torch.Tensor:
        """Basis row ``psi(z)`` (eq. 1), computed with numpy: N numbers, no kernel launches."""
        d2 = (self._c - z) ** 2
        if self._normalize:
            e = np.exp((d2 - d2.min()) * self._inv2h)
            e /= e.sum()
        else:
            e = np.exp(d2 * self._inv2h)
        psi = torch.from_numpy(e)
        return psi if self._cpu64 else psi.to(dtype=self._dtype, device=self._device)

    def update(self, phase: float, value):
        """Condition on one observation of the P DoFs at ``phase`` (a rank-P Kalman step).

        Args:
            phase: a float in [0, 1]. value: ``(P,)`` observed positions (no NaN).

        Returns:
            ``(probs (K,), mean (T, Q))``: ``p(k | all observations so far)`` (eq. 16) and
            the mean trajectory of the output DoFs under the most probable component C
            (eq. 19-20). On bad input nothing of the state changes.
        """
        K, P, N = self._KPN
        PN = P * N
        y = value if (isinstance(value, torch.Tensor) and value.dtype == self._dtype
                      and value.device == self._device) else \
            torch.as_tensor(value, dtype=self._dtype, device=self._device)
        y = y.reshape(P)
        z = float(phase)
        if not 0.0 <= z <= 1.0 or not math.isfinite(float(y.sum())):
            raise ValueError(f"update: phase must be in [0, 1] and value finite; got phase {z}, "
                             f"value {y.tolist()} (use model.condition for missing entries)")
        psi = self._psi(z)
        Z = self._Z
        hz = torch.matmul(psi, Z.view(K, P, N, PN + 1))           # (K, P, PN+1): [H S_oo, H m]
        S = torch.matmul(hz[..., :PN].reshape(K, P, P, N), psi) + self._R   # H S_oo H^T + R
        r = y - hz[..., PN]                                       # innovation (K, P)
        L, _ = torch.linalg.cholesky_ex(S)
        Vz = torch.linalg.solve_triangular(L, torch.cat([hz[..., :PN], r.unsqueeze(-1)], -1),
                                           upper=False)           # [L^-1 H S_oo, L^-1 r]
        # S_oo -= V^T V and m_o += V^T z in one product (eq. 5)
        Z_new = torch.baddbmm(Z, Vz[..., :PN].transpose(-1, -2), Vz * self._sign, alpha=-1.0)
        inc = Vz[..., PN].square().sum(-1) + L.diagonal(dim1=-2, dim2=-1).prod(-1).log().mul(2)
        ll = torch.add(self.log_likelihood, inc + self._lconst, alpha=-0.5)  # eq. (18)
        probs = torch.softmax(self._logw + ll, -1)                # eq. (16)
        C = int(probs.argmax())
        if not math.isfinite(float(ll[C])):
            raise ValueError(f"update: non-finite log-likelihood at phase {z} (is the "
                             "observation noise 0 on a degenerate model?); state unchanged")
        self._Z, self.log_likelihood, self.probs, self.component = Z_new, ll, probs, C
        # y_out = y0 + B (m_o - mu_o): the deviation is small, so no cancellation (eq. 19-20)
        mean = torch.addmv(self._y0[C], self._B[C], Z_new[C, :, PN] - self._mu_o[C])
        return probs, mean.view(self._shape)

    @property
    def mean(self) -> torch.Tensor:
        """``(K, T, Q)`` current mean trajectories of the output DoFs, every component."""
        dev = self._Z[..., -1] - self._mu_o
        y = self._y0 + (self._B @ dev.unsqueeze(-1)).squeeze(-1)
        return y.reshape(-1, *self._shape)
