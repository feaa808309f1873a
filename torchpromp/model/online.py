"""Streaming recognition and prediction: one observation at a time (recursive eq. 5, 16-20).

:class:`OnlineConditioner` keeps, per component, only the Gaussian of the observed DoFs'
weights ``(P*N)``: observations depend on nothing else, and the robot's mean trajectory at
fixed output phases follows from it through a regression matrix precomputed once. Each
update is a rank-P Kalman step on that small state; the result equals the full
conditioning of :meth:`InteractionProMP.condition` (tested), at a fraction of its cost.
"""

from __future__ import annotations

import math

import torch

from ..core.conditioning import innovation, mixture_probs
from ..core.linalg import cholesky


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
        lay = model.layout()
        self.model = model
        self.layout = lay
        self.dofs = lay.resolve(dofs, lay.observed)
        self.out_dofs = lay.resolve(out_dofs, lay.inferred or range(lay.n_dofs))
        if phase_out is None:
            phase_out = torch.linspace(0, 1, 100, dtype=torch.float64)
        _, phi_out, self.phase_out = lay.output_basis(phase_out, self.out_dofs, False)
        if phi_out.ndim != 2:
            raise ValueError(f"phase_out: expected (T,), got {tuple(self.phase_out.shape)}")
        self._phi_out = phi_out
        P = len(self.dofs)
        dt, dev = model.dtype, model.device
        if noise is None:
            r = lay.obs_noise[self.dofs]
        else:
            r = torch.as_tensor(noise, dtype=dt, device=dev)
            if not bool(torch.isfinite(r).all()) or bool((r < 0).any()):
                raise ValueError(f"noise: must be finite and non-negative, got {r.tolist()}")
            if r.ndim > 1 or (r.ndim == 1 and r.shape[0] not in (1, P)):
                raise ValueError(f"noise: expected a scalar or ({P},) per DoF, got shape "
                                 f"{tuple(r.shape)}")
            r = r.expand(P)
        self._R = torch.diag(r)
        self._logw = torch.log(model.weights_)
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
        self._basis = m.basis_module
        # plain attributes: nn.Module attribute lookups cost microseconds on the hot path
        self._KPN = (K, P, N)
        self._dtype, self._device = m.dtype, m.device
        self._cpu64 = m.dtype == torch.float64 and m.device.type == "cpu"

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
        if y.numel() != P:
            raise ValueError(f"update: value must hold {P} numbers (DoFs "
                             f"{[self.layout.dof_names[d] for d in self.dofs]}), got shape "
                             f"{tuple(y.shape)}")
        y = y.reshape(P)
        z = float(phase)
        if not 0.0 <= z <= 1.0 or not math.isfinite(float(y.sum())):
            raise ValueError(f"update: phase must be in [0, 1] and value finite; got phase {z}, "
                             f"value {y.tolist()} (use model.condition for missing entries)")
        psi = self._basis.row(z)
        Z = self._Z
        hz = torch.matmul(psi, Z.view(K, P, N, PN + 1))           # (K, P, PN+1): [H S_oo, H m]
        S = torch.matmul(hz[..., :PN].reshape(K, P, P, N), psi) + self._R   # H S_oo H^T + R
        # the kernel of eq. (18): factor, whiten the innovation, score it
        L, zr, inc = innovation(S, y - hz[..., PN], checked=False)
        V = torch.linalg.solve_triangular(L, hz[..., :PN], upper=False)   # L^-1 H S_oo
        Vz = torch.cat([V, zr.unsqueeze(-1)], -1)
        # S_oo -= V^T V and m_o += V^T z in one product (eq. 5)
        Z_new = torch.baddbmm(Z, V.transpose(-1, -2), Vz * self._sign, alpha=-1.0)
        ll = self.log_likelihood + inc                            # eq. (18), chain rule
        probs = mixture_probs(self._logw, ll)                     # eq. (16)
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
