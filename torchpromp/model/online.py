"""Streaming recognition and prediction: one observation at a time (recursive eq. 5, 16-20).

:class:`OnlineConditioner` keeps, per component, only the Gaussian of the observed DoFs'
weights ``(P*N)``: observations depend on nothing else, and the robot's mean trajectory at
fixed output phases follows from it through a regression matrix precomputed once. Each
update is a rank-P Kalman step on that small state; the result equals the full
conditioning of :meth:`InteractionProMP.condition` (tested to 1e-10), at a fraction of its
cost.

Performance: the state is set up with the torch kernels of :mod:`torchpromp.core` at
:meth:`~OnlineConditioner.reset` and then held as float64 numpy arrays on the CPU, whatever
the model's device: each torch operator would cost several microseconds of dispatch on its
own (a GPU launch even more; and with 2 intra-op threads on a loaded CPU, milliseconds).
An update is the basis row ``psi(z)`` (:meth:`RBFBasis.row_numpy`) and two compiled loops
of :mod:`~torchpromp.core.online_kernels` on preallocated buffers: one scores the
observation under every component and checks it (the state untouched on failure), one
applies it and writes the robot's mean trajectory. It runs no torch operator, so it is
independent of ``torch.set_num_threads``, and it releases the GIL. Those kernels are the
*only* implementation of the online update; they are tested equal to the batch torch
kernel and to a dense numpy reference (1e-10).
"""

from __future__ import annotations

import threading

import numpy as np
import torch

from ..core.basis import RBFBasis
from ..core.conditioning import EXACT_NOISE_EPS
from ..core.linalg import cholesky
from ..core.observation_inputs import check_has_values, max_magnitude

__all__ = ["OnlineConditioner"]


def _kernels():
    """The compiled step (:mod:`~torchpromp.core.online_kernels`), imported on first use, so
    that numba's import (~0.3 s) is paid only by programs that stream, not by ``import
    torchpromp``."""
    from ..core import online_kernels

    return online_kernels


def _noise_vector(noise, P: int, default: torch.Tensor, dof_names: list) -> np.ndarray:
    """Per-DoF observation noise variances ``(P,)`` as float64 numpy, checked."""
    if noise is None:
        r = default.detach().cpu().double().numpy().copy()
    else:
        if isinstance(noise, bool) or not isinstance(noise, (int, float, np.ndarray,
                                                             torch.Tensor, list, tuple,
                                                             np.floating, np.integer)):
            raise TypeError(f"noise: expected a number or ({P},) numbers per DoF, got "
                            f"{type(noise).__name__}")
        t = noise.detach().cpu() if isinstance(noise, torch.Tensor) else noise
        r = np.asarray(t, dtype=np.float64)
        if r.ndim > 1 or (r.ndim == 1 and r.shape[0] not in (1, P)):
            raise ValueError(f"noise: expected a scalar or ({P},) per DoF {dof_names}, got "
                             f"shape {tuple(r.shape)}")
        r = np.broadcast_to(r, (P,)).copy()
    if not np.isfinite(r).all():
        raise ValueError(f"noise: must be finite (no NaN or inf), got {r.tolist()}")
    if (r < 0).any():
        raise ValueError(f"noise: variances must be >= 0, got {r.tolist()}")
    return r


#: the values an observation may not hold (NaN marks a missing entry)
_INFINITE = (float("inf"), float("-inf"))

#: updates after a reset whose values are checked against the training range
UNIT_CHECKS = 3
#: larger values overflow when squared (eq. 18)
_HUGE = max_magnitude(torch.float64)


class OnlineConditioner:
    """Recursive conditioning of a fitted :class:`~torchpromp.InteractionProMP`.

    Thread safety: :meth:`update` and :meth:`reset` hold an internal lock, so a
    conditioner shared by several threads loses no update (the updates are applied one
    after the other; conditioning is order-invariant up to rounding). For independent
    streams use one conditioner per stream.

    Args:
        model: a fitted model.
        dofs: the P observed DoFs (indices or names); default ``model.observed``.
        out_dofs: the Q predicted DoFs; default ``model.inferred``.
        phase_out: ``(T,)`` phases in [0, 1] at which the predicted trajectory is kept
            (default 100 evenly spaced); NaN or a 2-D array raises ``ValueError``.
        noise: observation noise variance, a number >= 0 or ``(P,)`` per DoF; default
            ``model.obs_noise_``. NaN, inf or negative values raise ``ValueError``.

    Attributes (after each :meth:`update`):
        log_likelihood: ``(K,)`` ``log p(y*_1..t | k)`` (eq. 18, chain rule).
        probs: ``(K,)`` ``p(k | y*_1..t)`` (eq. 16).
        component: int, the most probable component C (eq. 20).
    """

    def __init__(self, model, dofs=None, out_dofs=None, phase_out=None, noise=None):
        lay = model.layout()
        self._lock = threading.Lock()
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
        self._dof_names = [lay.dof_names[d] for d in self.dofs]
        self._r = _noise_vector(noise, len(self.dofs), lay.obs_noise[self.dofs],
                                self._dof_names)
        # a CPU float64 copy of the basis: its numpy row is the observation's H (eq. 9)
        self._basis = RBFBasis(**lay.basis.config())
        self._k = _kernels()
        self._k.warm_up()                 # compiled / loaded here, not at the first update
        self.reset()

    def __getstate__(self) -> dict:
        """Picklable (to another process, e.g. a controller started with
        ``multiprocessing``): the lock and the compiled kernels' module are rebuilt on
        load, the model and the state travel."""
        state = self.__dict__.copy()
        del state["_lock"], state["_k"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()
        self._k = _kernels()

    def reset(self) -> None:
        """Back to the prior (no observations).

        Raises:
            RuntimeError: the model was refitted (or loaded) since this conditioner was
                built: its DoFs, noise and output phases belong to the old fit.
        """
        with self._lock:
            if hasattr(self, "_fits_of"):
                self._check_model()
            self._reset()
            self._unit_checks = 0

    def _check_model(self) -> None:
        if self.model.means_ is not self._fits_of:
            raise RuntimeError("OnlineConditioner: the model was refitted, reloaded or moved after "
                               "this conditioner was built; build a new OnlineConditioner "
                               "for the new fit")

    def _reset(self) -> None:
        m = self.model
        N, D, K = m.n_basis, m.n_dofs, m.n_components
        P, Q, T = len(self.dofs), len(self.out_dofs), self._phi_out.shape[0]
        obs = torch.as_tensor(self.dofs, device=m.device)
        out = torch.as_tensor(self.out_dofs, device=m.device)
        mu = m.means_.reshape(K, D, N)
        cov = m.covariances_.reshape(K, D, N, D, N)
        # Observations see only the observed weights w_o, so the posterior mean of the
        # output weights is E[w_q | w_o] averaged over p(w_o | y*): mu_q + B (m_o - mu_o)
        # with B = Sigma_{q,o} Sigma_oo^{-1}. The state is then just N(m_o, S_oo).
        mu_o = mu[:, obs].reshape(K, P * N)
        s_oo = cov[:, obs][:, :, :, obs].reshape(K, P * N, P * N)
        c_qo = cov[:, out][:, :, :, obs].reshape(K, Q * N, P * N)
        L = cholesky(s_oo, what="observed-DoF weight covariance")
        B = torch.cholesky_solve(c_qo.transpose(-1, -2), L).transpose(-1, -2)

        def np64(t):
            return np.ascontiguousarray(t.detach().cpu().double().numpy())

        self._mu_o = np64(mu_o)
        # basis-major output layouts (N, Q), so the compiled mean is a contiguous axpy
        self._mu_q = np64(mu[:, out].permute(0, 2, 1)).reshape(K, N * Q)
        self._Bt = np64(B.reshape(K, Q, N, P * N).permute(0, 3, 2, 1)).reshape(K, P * N, -1)
        self._phi = np64(self._phi_out.T)                                  # (N, T)
        # the state Z = [S_oo | m_o] (K, P*N, P*N + 1); buffers of the compiled step
        self._Z = np.concatenate([np64(s_oo), self._mu_o[..., None]], -1)
        self._W = np.empty((K, P, P * N + 1))
        self._X = np.empty((K, P, P * N + 1))
        self._chol, self._alpha = np.empty((K, P, P)), np.empty((K, P))
        # exact (zero-noise) DoFs: their prior variances psi^T Sigma_pp psi are the scale
        # below which an innovation variance is round-off (a repeated phase), as in batch
        self._exact = np.flatnonzero(self._r <= 0.0)
        self._prior_blocks = np64(cov[:, obs][:, :, :, obs].diagonal(dim1=1, dim2=3)
                                  .permute(0, 3, 1, 2)[:, self._exact]) \
            if self._exact.size else None                                # (K, E, N, N)
        self._fits_of = m.means_
        self._logw = np64(torch.log(m.weights_))
        self._ll = np.zeros(K)
        self._KPN, self._shape = (K, P, N), (T, Q)
        self._row = self._basis.row_numpy
        self._out = (m.dtype, m.device, m.dtype == torch.float64 and m.device.type == "cpu")
        self.probs = m.weights_.detach().clone()
        self.component = int(self.probs.argmax())

    def _tensor(self, a: np.ndarray) -> torch.Tensor:
        dtype, device, native = self._out
        t = torch.from_numpy(a)
        return t if native else t.to(dtype=dtype, device=device)

    def _value(self, value) -> np.ndarray:
        """The observation as a float64 numpy ``(P,)``, checked."""
        P = self._KPN[1]
        if isinstance(value, torch.Tensor) and (value.dtype == torch.bool or value.is_complex()) \
                or isinstance(value, np.ndarray) and value.dtype.kind in "bc":
            raise TypeError(f"update: value must be {P} real numbers, got {value.dtype} values")
        check_has_values(value, "update: value")
        if isinstance(value, torch.Tensor):
            y = value.detach() if value.requires_grad else value
            y = (y if y.dtype == torch.float64 and y.is_cpu
                 else y.to("cpu", torch.float64)).numpy()
        else:
            try:
                y = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError) as err:
                raise TypeError(f"update: value must be {P} numbers, got "
                                f"{type(value).__name__} ({err})") from None
        if y.shape == (P,):   # contiguous, writable: the compiled step's one specialization
            return y if y.flags.c_contiguous and y.flags.writeable else np.array(y)
        if y.shape != (1, P) and not (P == 1 and y.ndim == 0):
            raise ValueError(f"update: value must have shape ({P},), one position per "
                             f"observed DoF {self._dof_names}; got shape {tuple(y.shape)}")
        return np.array(y.reshape(P))                     # a fresh contiguous copy

    def update(self, phase: float, value):
        """Condition on one observation of the P DoFs at ``phase`` (a rank-P Kalman step).

        Args:
            phase: a float in [0, 1] (NaN or outside raises ``ValueError``).
            value: ``(P,)`` observed positions of the DoFs ``dofs``; NaN = not observed at
                this step (an occluded marker): the step conditions on the other entries
                exactly, and one with every entry NaN changes nothing.

        Returns:
            ``(probs (K,), mean (T, Q))``: ``p(k | all observations so far)`` (eq. 16) and
            the mean trajectory of the output DoFs under the most probable component C
            (eq. 19-20), in the model's dtype and device. On bad input nothing of the state
            changes.
        """
        y = self._value(value)
        if isinstance(phase, bool) or isinstance(phase, torch.Tensor) and phase.dtype == torch.bool:
            raise TypeError(f"update: phase must be one float in [0, 1], got {phase!r}")
        try:
            z = float(phase.detach() if isinstance(phase, torch.Tensor) else phase)
        except (TypeError, ValueError, RuntimeError):
            raise TypeError(f"update: phase must be one float in [0, 1], got "
                            f"{phase!r}") from None
        if not 0.0 <= z <= 1.0:                                          # NaN fails too
            raise ValueError(f"update: phase must be in [0, 1] and not NaN, got {z}")
        if any(v in _INFINITE for v in y.tolist()):                      # NaN: missing
            raise ValueError(f"update: value must be finite or NaN (missing); got "
                             f"{y.tolist()}")
        psi = self._row(z)                                               # (N,), eq. (1)
        with self._lock:
            self._check_model()
            out = self._step(z, psi, y)
        if self.__dict__.get("_unit_checks", UNIT_CHECKS) < UNIT_CHECKS:
            # the first valid updates after a reset: values in other units than the
            # training data's are warned about (model.warn_far_outside; a few us each)
            self._unit_checks += 1
            self.model.warn_far_outside(y[None], self.dofs)
        return out

    def _step(self, z: float, psi: np.ndarray, y: np.ndarray):
        K = self._KPN[0]
        probs, ll_new = np.empty(K), np.empty(K)
        # score first (eq. 16, 18); the state is written only once the step is valid
        C = self._k.innovation(self._Z, psi, y, self._r, self._ll, self._logw, self._W,
                               self._X, ll_new, probs, self._chol, self._alpha)
        if C < 0 and C != -(K + 1):
            raise ValueError(f"update: the innovation covariance H Sigma H^T + R at phase "
                             f"{z} of component {-C - 1} is not positive definite "
                             f"(observation noise {self._r.tolist()} too small for the "
                             "state: use noise > 0); state unchanged")
        if C < 0 and (np.abs(y) > _HUGE).any():
            raise ValueError(f"update: value {y.tolist()} is too large: its square "
                             "overflows float64. Give the values in the units of the "
                             "demonstrations; state unchanged")
        if C < 0:
            raise ValueError(f"update: non-finite log-likelihood at phase {z} (is the "
                             "observation noise 0 on a degenerate model?); state unchanged")
        if self._exact.size:
            self._check_exact(z, psi, y)
        out = np.empty(self._shape)
        self._k.commit(self._Z, self._X, self._ll, ll_new, C, self._mu_o, self._mu_q,
                       self._Bt, self._phi, out)                                 # eq. (5)
        self.probs = self._tensor(probs)
        self.component = C
        return self.probs, self._tensor(out)                             # eq. (19-20)

    def _check_exact(self, z: float, psi: np.ndarray, y: np.ndarray) -> None:
        """Refuse a zero-noise entry whose innovation variance is round-off: the phase
        repeats an exact observation of that DoF (or they outnumber its N weights), and
        the round-off would then decide ``p(k | y*)`` (as
        :func:`~torchpromp.core.conditioning.check_exact_observations` in batch)."""
        pivots = np.einsum("kii->ki", self._chol)[:, self._exact] ** 2      # (K, E)
        prior = np.einsum("n,kenm,m->ke", psi, self._prior_blocks, psi)      # (K, E)
        tol = EXACT_NOISE_EPS * np.finfo(np.float64).eps * np.maximum(prior, 1e-300)
        bad = (pivots <= tol) & ~np.isnan(y[self._exact])[None]
        if bad.any():
            k, e = (int(v[0]) for v in np.nonzero(bad))
            raise ValueError(f"update: DoF {self._dof_names[int(self._exact[e])]!r} has zero "
                             f"noise and its innovation variance at phase {z} (component {k})"
                             " is round-off: exact observations cannot repeat a phase or "
                             "outnumber the basis weights of a DoF, and the round-off would "
                             "decide p(k | y*). Give a noise variance > 0 (e.g. the model's "
                             "obs_noise_, the default); state unchanged")

    def _trajectory(self, k: int) -> np.ndarray:
        """The output DoFs' mean ``psi(z_out)^T (mu_q + B (m_o - mu_o))`` (eq. 19) of
        component ``k``: ``(T, Q)``."""
        out = np.empty(self._shape)
        self._k.output_mean(self._Z, k, self._mu_o, self._mu_q, self._Bt, self._phi, out)
        return out

    @property
    def mean(self) -> torch.Tensor:
        """``(K, T, Q)`` current mean trajectories of the output DoFs, every component."""
        with self._lock:
            y = np.stack([self._trajectory(k) for k in range(self._KPN[0])])
        return self._tensor(y)

    @property
    def log_likelihood(self) -> torch.Tensor:
        """``(K,)`` ``log p(y*_1..t | k)`` of the observations so far (eq. 18)."""
        return self._tensor(self._ll.copy())
