"""Streaming recognition and prediction: one observation at a time (recursive eq. 5, 16-20).

:class:`OnlineConditioner` keeps, per component, only the Gaussian of the observed DoFs'
weights ``(P*N)``: observations depend on nothing else, and the robot's mean trajectory at
fixed output phases follows from it through a regression matrix precomputed once. Each
update is a rank-P Kalman step on that small state; the result equals the full
conditioning of :meth:`InteractionProMP.condition` (tested), at a fraction of its cost.
"""

from __future__ import annotations

import torch

from .linalg import LOG_2PI, cholesky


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
            phase_out = torch.linspace(0, 1, 100)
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
        self._m_o = self._mu_o.clone()
        self._S_oo = s_oo.clone()
        self.log_likelihood = torch.zeros(K, dtype=m.dtype, device=m.device)
        self.probs = m.weights_.clone()
        self.component = int(self.probs.argmax())
        self._shape = (T, Q)
        self._c = m.basis_module.centers
        self._inv2h = -0.5 / m.basis_module.width
        self._normalize = m.basis_module.normalize

    def update(self, phase: float, value):
        """Condition on one observation of the P DoFs at ``phase`` (a rank-P Kalman step).

        Args:
            phase: a float in [0, 1]. value: ``(P,)`` observed positions (no NaN).

        Returns:
            ``(probs (K,), mean (T, Q))``: ``p(k | all observations so far)`` (eq. 16) and
            the mean trajectory of the output DoFs under the most probable component C
            (eq. 19-20).
        """
        m = self.model
        N, K = m.n_basis, m.n_components
        P = len(self.dofs)
        y = torch.as_tensor(value, dtype=m.dtype, device=m.device).reshape(P)
        z = float(phase)
        if not 0.0 <= z <= 1.0 or not bool(torch.isfinite(y).all()):
            raise ValueError(f"update: phase must be in [0, 1] and value finite; got phase {z}, "
                             f"value {y.tolist()} (use model.condition for missing entries)")
        d2 = (self._c - z).square_()
        if self._normalize:                                       # eq. (1), normalized RBFs
            e = torch.exp((d2 - d2.min()) * self._inv2h)
            psi = e / e.sum()
        else:
            psi = torch.exp(d2 * self._inv2h)
        hs = torch.matmul(psi, self._S_oo.view(K, P, N, -1))     # (K, P, P*N) = H S_oo
        S = torch.matmul(hs.view(K, P, P, N), psi) + self._R      # H S_oo H^T + R
        r = y - torch.matmul(self._m_o.view(K, P, N), psi)        # innovation (K, P)
        L = torch.linalg.cholesky(S)
        Vz = torch.linalg.solve_triangular(L, torch.cat([hs, r.unsqueeze(-1)], -1), upper=False)
        V, zz = Vz[..., :-1], Vz[..., -1:]                        # (K, P, P*N), (K, P, 1)
        Vt = V.transpose(-1, -2)
        self._m_o = torch.baddbmm(self._m_o.unsqueeze(-1), Vt, zz).squeeze(-1)   # eq. (5)
        self._S_oo.baddbmm_(Vt, V, alpha=-1.0)                    # eq. (5), covariance
        self.log_likelihood = self.log_likelihood - 0.5 * (
            zz.square().sum((-1, -2)) + 2.0 * L.diagonal(dim1=-2, dim2=-1).log().sum(-1)
            + self._lconst)                                       # eq. (18), chain rule
        self.probs = torch.softmax(self._logw + self.log_likelihood, -1)   # eq. (16)
        C = int(self.probs.argmax())
        self.component = C
        mean = torch.addmv(self._y0[C], self._B[C], self._m_o[C] - self._mu_o[C])
        return self.probs, mean.view(self._shape)

    @property
    def mean(self) -> torch.Tensor:
        """``(K, T, Q)`` current mean trajectories of the output DoFs, every component."""
        y = self._y0 + (self._B @ (self._m_o - self._mu_o).unsqueeze(-1)).squeeze(-1)
        return y.reshape(-1, *self._shape)
