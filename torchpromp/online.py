"""Streaming recognition and prediction: one observation at a time (recursive eq. 5, 16-20).

:class:`OnlineConditioner` keeps, per component, only what an online robot controller
needs: the Gaussian of the observed DoFs' weights ``(P*N)`` and its cross-covariance with
the robot's trajectory at fixed output phases ``(T*Q)``. Each update is a rank-P Kalman
step on that reduced state, which is exactly the recursive form of the full conditioning
(the posterior of the full weight vector, projected), at a fraction of its cost.
"""

from __future__ import annotations

import torch

from .linalg import LOG_2PI
from .posterior import mixture_probs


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
        # state u = [w_o (P*N); y_out (T*Q, time-major)] per component: its mean, and its
        # covariance with w_o (all an observation of the P DoFs needs), G = Cov(u, w_o)
        m_o = mu[:, obs].reshape(K, P * N)
        y = torch.einsum("tn,kqn->ktq", self._phi_out, mu[:, out]).reshape(K, T * Q)
        s_oo = cov[:, obs][:, :, :, obs].reshape(K, P * N, P * N)
        c_oq = cov[:, out][:, :, :, obs].reshape(K, Q, N, P * N)
        c = torch.einsum("tn,kqnf->ktqf", self._phi_out, c_oq).reshape(K, T * Q, P * N)
        self._mean = torch.cat([m_o, y], -1)                     # (K, P*N + T*Q)
        self._G = torch.cat([s_oo, c], -2).contiguous()          # (K, P*N + T*Q, P*N)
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
        PN = P * N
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
        gh = self._G.view(K, -1, P, N) @ psi                      # (K, R, P) = Cov(u, H w)
        S = gh[:, :PN].reshape(K, P, N, P).transpose(-1, -2) @ psi + self._R   # H S_oo H^T + R
        r = y - self._mean[:, :PN].reshape(K, P, N) @ psi         # innovation (K, P)
        L = torch.linalg.cholesky(S)
        V = torch.linalg.solve_triangular(L, gh.transpose(-1, -2), upper=False)   # (K, P, R)
        zz = torch.linalg.solve_triangular(L, r.unsqueeze(-1), upper=False)      # (K, P, 1)
        Vt = V.transpose(-1, -2)
        self._mean = self._mean + (Vt @ zz).squeeze(-1)           # eq. (5), mean
        self._G = torch.baddbmm(self._G, Vt, V[..., :PN], alpha=-1.0)   # eq. (5), covariance
        self.log_likelihood = self.log_likelihood - 0.5 * (
            zz.square().sum((-1, -2)) + 2.0 * L.diagonal(dim1=-2, dim2=-1).log().sum(-1)
            + self._lconst)                                       # eq. (18), chain rule
        self.probs = mixture_probs(self._logw, self.log_likelihood)
        self.component = int(self.probs.argmax())
        return self.probs, self._mean[self.component, PN:].view(self._shape)

    @property
    def mean(self) -> torch.Tensor:
        """``(K, T, Q)`` current mean trajectories of the output DoFs, every component."""
        PN = len(self.dofs) * self.model.n_basis
        return self._mean[:, PN:].reshape(-1, *self._shape)
