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
        P, N, D, K = len(self.dofs), model.n_basis, model.n_dofs, model.n_components
        dt, dev = model.dtype, model.device
        if noise is None:
            r = model.obs_noise_[self.dofs]
        else:
            r = torch.as_tensor(noise, dtype=dt, device=dev).expand(P)
        self._R = torch.diag(r)
        self._logw = torch.log(model.weights_)
        self._lconst = P * LOG_2PI
        self.reset()
        del D, K

    def reset(self) -> None:
        """Back to the prior (no observations)."""
        m = self.model
        N, D, K = m.n_basis, m.n_dofs, m.n_components
        P, Q, T = len(self.dofs), len(self.out_dofs), self._phi_out.shape[0]
        obs = torch.as_tensor(self.dofs, device=m.device)
        out = torch.as_tensor(self.out_dofs, device=m.device)
        mu = m.means_.reshape(K, D, N)
        cov = m.covariances_.reshape(K, D, N, D, N)
        self._m_o = mu[:, obs].reshape(K, P * N).clone()
        self._S_oo = cov[:, obs][:, :, :, obs].reshape(K, P * N, P * N).clone()
        # outputs y_out = Phi_out w_q for the Q output DoFs, flattened (T*Q) time-major
        self._y = torch.einsum("tn,kqn->ktq", self._phi_out, mu[:, out]).reshape(K, T * Q)
        c_oq = cov[:, out][:, :, :, obs].reshape(K, Q, N, P * N)
        self._C = torch.einsum("tn,kqnf->ktqf", self._phi_out, c_oq).reshape(K, T * Q, P * N)
        self.log_likelihood = torch.zeros(K, dtype=m.dtype, device=m.device)
        self.probs = m.weights_.clone()
        self.component = int(self.probs.argmax())
        self._shape = (T, Q)

    def update(self, phase: float, value):
        """Condition on one observation of the P DoFs at ``phase``.

        Args:
            phase: a float in [0, 1]. value: ``(P,)`` observed positions (no NaN).

        Returns:
            ``(probs (K,), mean (T, Q))``: ``p(k | all observations so far)`` and the mean
            trajectory of the output DoFs under the most probable component (eq. 19-20).
        """
        m = self.model
        N, K = m.n_basis, m.n_components
        P = len(self.dofs)
        y = torch.as_tensor(value, dtype=m.dtype, device=m.device).reshape(P)
        z = float(phase)
        if not 0.0 <= z <= 1.0 or not bool(torch.isfinite(y).all()):
            raise ValueError(f"update: phase must be in [0, 1] and value finite; got phase {z}, "
                             f"value {y.tolist()} (use model.condition for missing entries)")
        psi = m.basis_module(torch.tensor([z], dtype=m.dtype, device=m.device))[0]   # (N,)
        hs = torch.einsum("n,kpnf->kpf", psi, self._S_oo.view(K, P, N, P * N))     # H S_oo
        S = torch.einsum("kpqn,n->kpq", hs.view(K, P, P, N), psi) + self._R
        r = y - self._m_o.view(K, P, N) @ psi
        L = torch.linalg.cholesky(S)
        ch = torch.einsum("kfpn,n->kpf", self._C.view(K, -1, P, N), psi)         # H C^T
        V = torch.linalg.solve_triangular(L, torch.cat([hs, ch], -1), upper=False)
        zz = torch.linalg.solve_triangular(L, r.unsqueeze(-1), upper=False)        # (K, P, 1)
        PN = P * N
        Vo, Vy = V[..., :PN], V[..., PN:]
        self._m_o = self._m_o + (Vo.transpose(1, 2) @ zz).squeeze(-1)
        self._S_oo = self._S_oo - Vo.transpose(1, 2) @ Vo
        self._y = self._y + (Vy.transpose(1, 2) @ zz).squeeze(-1)
        self._C = self._C - Vy.transpose(1, 2) @ Vo
        logdet = 2.0 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
        self.log_likelihood = self.log_likelihood - 0.5 * (zz.squeeze(-1).pow(2).sum(-1)
                                                           + logdet + self._lconst)
        self.probs = mixture_probs(self._logw, self.log_likelihood)
        self.component = int(self.probs.argmax())
        return self.probs, self._y[self.component].view(self._shape)

    @property
    def mean(self) -> torch.Tensor:
        """``(K, T, Q)`` current mean trajectories of the output DoFs, every component."""
        return self._y.view(-1, *self._shape)
