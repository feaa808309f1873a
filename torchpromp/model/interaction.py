"""InteractionProMP: a mixture of Interaction ProMPs as a torch module (Sect. 3.2-3.3).

``n_components=1`` is the single Interaction ProMP of Sect. 3.2. Fitted state lives in
buffers, so ``.to(device, dtype)`` and ``state_dict()`` work; ``save``/``load`` write tensors
and JSON metadata only.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import torch
from torch import nn

from ..core.basis import RBFBasis, check_phase
from ..core.conditioning import trajectory_mean, trajectory_var
from ..core.em import EMResult, fit_from, initialize
from ..core.exceptions import ConvergenceWarning, DegenerateComponentWarning
from ..core.linalg import cholesky
from ..core.mixture import coupling_factor, e_step
from ..core.projection import project_trajectories
from ..core.regularization import Regularizers, data_shift, data_sums, scale_regularizers
from ..data.demonstrations import Demonstrations
from .layout import Layout
from .posterior import Posterior, TrajectoryDistribution, condition_mixture
from .selection import select_regularization
from .serialization import BUFFERS as _BUFFERS
from .serialization import load_model, save_model

#: provisional "auto" values of the fit that yields the responsibilities for the selection
PROVISIONAL_REG = 1e-2
#: fewer effective demos than this make a component degenerate (no sample covariance)
MIN_EFFECTIVE_DEMOS = 2.0
#: velocity noise as a fraction of each DoF's velocity variance when obs_noise="auto"
VELOCITY_NOISE = 1e-3


def _integer(name: str, value, lower: int) -> int:
    """An int parameter: a float with a fraction, a bool or a string is an error."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, (float, np.floating)) and float(value).is_integer():
            value = int(value)
        else:
            raise TypeError(f"{name} must be an integer, got {value!r}")
    if int(value) < lower:
        raise ValueError(f"{name} must be >= {lower}, got {value}")
    return int(value)


def _auto_or_number(name: str, value, upper: float = math.inf):
    """``"auto"`` or a finite number in [0, upper]."""
    if isinstance(value, str):
        if value != "auto":
            raise ValueError(f"{name} must be 'auto' or a number, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating,
                                                         np.integer)):
        raise TypeError(f"{name} must be 'auto' or a number, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and 0 <= v <= upper):
        raise ValueError(f"{name} must be a finite number in [0, {upper}], got {value!r}")
    return v


class InteractionProMP(nn.Module):
    """Mixture of Interaction ProMPs fitted by EM on per-demo weight vectors.

    Args:
        n_components: K; 1 is the single Interaction ProMP.
        n_basis: N basis functions per DoF; weight vectors have D*N entries (eq. 8).
        reg_covar: ``"auto"`` (default) or a number added to every covariance diagonal in
            EM (scikit-learn's ``reg_covar``). A number is, with ``scaling="dof"``
            (default), a *fraction of each DoF's weight variance* across the training
            demos, so DoFs in metres and in radians, or data at 1e6 scale, are regularized
            alike; with ``scaling="none"`` it is absolute. ``"auto"`` chooses the fraction,
            and the cross-DoF shrinkage, by held-out predictive likelihood
            (:mod:`torchpromp.model.selection`); the choice is ``reg_covar_``.
        obs_noise: ``"auto"`` (default) or a number: the default observation noise variance
            ``Sigma_y*`` of conditioning. A number is, with ``scaling="dof"``, a fraction of
            each DoF's variance over all training samples. ``"auto"`` is a multiple (chosen
            as above) of the variance of the demos about their own ProMP fits (the noise a
            recording shows); the absolute values are ``obs_noise_``.
        scaling: ``"dof"`` or ``"none"`` (see above).
        covariance_type: ``"full"`` (coupling between all DoFs, the paper) or ``"diag"``
            (per-DoF N x N blocks only: no coupling between DoFs, the baseline that shows
            what coupling buys).
        coupling_shrinkage: ``"auto"`` or ``s`` in [0, 1]: the covariances are
            ``(1 - s) Sigma + s blockdiag(Sigma)`` in every M-step (``"diag"`` is s = 1).
            ``"auto"`` is chosen with ``reg_covar="auto"`` and is 0 when ``reg_covar`` is a
            number (the plain EM of scikit-learn). The value used is
            ``coupling_shrinkage_``.
        n_init: k-means++ restarts of EM; the fit with the largest lower bound is kept.
        max_iter, tol: EM stops when the change of the mean log-likelihood is below ``tol``.
        random_state: seed of the ``torch.Generator`` used by the k-means++ seeding.
        ridge: regularizer of the per-demo ridge regression (see :mod:`.projection`).
        basis_width: RBF variance in phase units (default: overlap 0.7, see :mod:`.basis`).
        weights_init, means_init, covariances_init: optional initial parameters
            ``(K,)``, ``(K, D*N)``, ``(K, D*N, D*N)`` (as scikit-learn's ``*_init``).

    Fitted attributes (after :meth:`fit`): ``weights_`` (K,), ``means_`` (K, D*N),
    ``covariances_`` (K, D*N, D*N), ``converged_``, ``n_iter_``, ``lower_bound_`` (mean
    log-likelihood of the training weights), ``lower_bounds_`` (n_iter_,), ``obs_noise_``
    (D,) absolute noise variances, ``reg_`` (D*N,) the absolute diagonal regularizer,
    ``reg_covar_`` and ``coupling_shrinkage_`` the values used, ``residual_var_`` (D,) the
    noise of a recording about its ProMP trajectory (``trajectory(..., predictive=True)``),
    ``selection_`` the score table of the ``"auto"`` choice (or None), ``duration_`` mean
    demo duration in seconds (converts phase to time derivatives).
    """

    def __init__(self, n_components: int = 1, n_basis: int = 20, reg_covar="auto",
                 obs_noise="auto", scaling: str = "dof", n_init: int = 5,
                 max_iter: int = 100, tol: float = 1e-6, random_state: int | None = 0,
                 ridge: float = 1e-8, basis_width: float | None = None, weights_init=None,
                 means_init=None, covariances_init=None, dtype=torch.float64,
                 covariance_type: str = "full", coupling_shrinkage="auto"):
        super().__init__()
        self.n_components = _integer("n_components", n_components, 1)
        if scaling not in ("dof", "none"):
            raise ValueError(f"scaling must be 'dof' or 'none', got {scaling!r}")
        if covariance_type not in ("full", "diag"):
            raise ValueError(f"covariance_type must be 'full' or 'diag', got "
                             f"{covariance_type!r}")
        self.reg_covar = _auto_or_number("reg_covar", reg_covar)
        self.obs_noise = _auto_or_number("obs_noise", obs_noise)
        self.coupling_shrinkage = _auto_or_number("coupling_shrinkage", coupling_shrinkage,
                                                  upper=1.0)
        self.covariance_type = covariance_type
        if not (isinstance(ridge, (int, float)) and math.isfinite(ridge) and ridge >= 0):
            raise ValueError(f"ridge must be a finite number >= 0, got {ridge!r}")
        self.scaling = scaling
        self.n_init = _integer("n_init", n_init, 1)
        self.max_iter = _integer("max_iter", max_iter, 1)
        if not (isinstance(tol, (int, float)) and tol >= 0):
            raise ValueError(f"tol must be a number >= 0, got {tol!r}")
        self.tol = float(tol)
        self.random_state = random_state
        self.ridge = float(ridge)
        self.init = (weights_init, means_init, covariances_init)
        self.basis_module = RBFBasis(n_basis, width=basis_width)
        self.dof_names: list[str] = []
        self.observed: list[int] = []
        self.converged_ = False
        self.n_iter_ = 0
        self.lower_bound_ = float("-inf")
        self.reg_covar_ = None
        self.coupling_shrinkage_ = None
        self.selection_ = None
        self._noise_scale = 1.0
        self._preset = None
        for b in _BUFFERS:
            self.register_buffer(b, torch.empty(0, dtype=dtype))
        self.basis_module.to(dtype)

    # ------------------------------------------------------------------ properties
    @property
    def n_basis(self) -> int:
        """N, basis functions per DoF."""
        return self.basis_module.n_basis

    @property
    def n_dofs(self) -> int:
        """D, the number of DoFs (after fit)."""
        return len(self.dof_names)

    @property
    def inferred(self) -> list[int]:
        """Indices of the DoFs that are not observed (the robot's)."""
        return [d for d in range(self.n_dofs) if d not in self.observed]

    @property
    def dtype(self) -> torch.dtype:
        return self.basis_module.centers.dtype

    @property
    def device(self) -> torch.device:
        return self.basis_module.centers.device

    def extra_repr(self) -> str:
        s = f"n_components={self.n_components}, n_basis={self.n_basis}"
        if self.dof_names:
            s += f", D={self.n_dofs}, observed={[self.dof_names[i] for i in self.observed]}"
        return s

    # ------------------------------------------------------------------ basis / weights
    def basis(self, phase) -> torch.Tensor:
        """Basis values ``psi(z)`` (eq. 1): phase ``(..., T)`` -> ``(..., T, N)``.

        Weight vectors are DoF-major (eq. 8): DoF d's weights are entries
        ``d*N .. (d+1)*N - 1``.
        """
        z = torch.as_tensor(phase, dtype=self.dtype, device=self.device)
        check_phase(z)
        return self.basis_module(z)

    def _as_demos(self, demos, observed=None, dof_names=None, times=None) -> Demonstrations:
        if isinstance(demos, Demonstrations):
            if observed is not None:
                demos = Demonstrations(demos.trajectories, demos.times, demos.dof_names,
                                       observed=observed, labels=demos.labels)
            return demos
        return Demonstrations(demos, times=times, dof_names=dof_names, observed=observed)

    def project(self, demos, observed=None) -> torch.Tensor:
        """Per-demo weights by ridge regression: ``(M, D*N)`` in the layout of eq. (8).

        Args:
            demos: :class:`Demonstrations` or a list of ``(T_i, D)`` tensors (phase from
                uniform sampling).
        """
        demos = self._as_demos(demos, observed)
        if self.dof_names and demos.n_dofs != self.n_dofs:
            raise ValueError(f"demos have {demos.n_dofs} DoFs, the model has {self.n_dofs}")
        return project_trajectories(self.basis_module, demos.trajectories, demos.phases(),
                                    self.ridge, dtype=self.dtype, device=self.device)

    # ------------------------------------------------------------------ fit
    def fit(self, demos, observed=None, dof_names=None, times=None,
            callback=None) -> InteractionProMP:
        """Fit the mixture (eq. 11-15) to unlabeled demonstrations; returns ``self``.

        Args:
            demos: :class:`Demonstrations`, or a list of ``(T_i, D)`` tensors/arrays (then
                ``observed``, ``dof_names``, ``times`` as in :class:`Demonstrations`).
            callback: optional ``callback(iteration, lower_bound (B,), weights (B, K),
                log_resp (B, M, K))`` called after every EM iteration (logging).
        """
        demos = self._as_demos(demos, observed, dof_names, times)
        if len(demos) < self.n_components:
            raise ValueError(f"fewer demonstrations ({len(demos)}) than mixture components "
                             f"({self.n_components})")
        self.dof_names = list(demos.dof_names)
        self.observed = list(demos.observed)
        self.reg_covar_ = None if self.reg_covar == "auto" else self.reg_covar
        self.coupling_shrinkage_, self._noise_scale, self.selection_ = None, 1.0, None
        if self._preset is not None:
            self.reg_covar_, self.coupling_shrinkage_, self._noise_scale = self._preset
        W = self.project(demos)
        shift = self.data_shift(demos, W)
        sums = self.data_sums(demos, W, shift)
        regs, shrink = self.regularizers(sums, shift), self.shrinkage_factor()
        if self.needs_selection():
            # a provisional fit gives the responsibilities; the folds reuse them
            res = self._em(W, regs, shrink, None)
            resp = e_step(W[None], res.weights, res.means, res.chol,
                          torch.ones(1, W.shape[0], dtype=W.dtype, device=W.device))[1][0]
            self.set_em_result(res, regs, demos.durations.mean(), warn=False)
            self.selection_ = self.select_regularization(demos, W, resp.exp(), sums, shift)
            regs, shrink = self.regularizers(sums, shift), self.shrinkage_factor()
        res = self._em(W, regs, shrink, callback)
        self.set_em_result(res, regs, demos.durations.mean())
        self.warn_degenerate(len(demos))
        return self

    def warn_degenerate(self, n_demos: int) -> None:
        """Warn (:class:`~torchpromp.DegenerateComponentWarning`) for every component with
        fewer than ``MIN_EFFECTIVE_DEMOS`` effective demos (``weights_ * n_demos``): its
        covariance is then only the regularizer, not an estimate from data."""
        counts = self.weights_ * int(n_demos)
        for k, c in enumerate(counts.tolist()):
            if c < MIN_EFFECTIVE_DEMOS:
                warnings.warn(f"mixture component {k} is responsible for {c:.2g} effective "
                              f"demonstrations (of {n_demos}); its covariance cannot be "
                              "estimated from them: use fewer components or more demos",
                              DegenerateComponentWarning, stacklevel=3)

    def _em(self, W, regs, shrink, callback):
        start = initialize(W, None, self.n_components, regs.reg, self.generator(),
                           self.n_init, self.initial_guess(), shrink)
        return fit_from(start, W, None, regs.reg, max_iter=self.max_iter, tol=self.tol,
                        callback=callback, shrink=shrink)

    def needs_selection(self) -> bool:
        """Whether :meth:`fit` chooses regularization from the data (an ``"auto"`` that is
        not preset with :meth:`preset_selection`)."""
        return self._preset is None and (self.reg_covar == "auto" or self.obs_noise == "auto")

    def selected_values(self) -> tuple:
        """``(reg_covar_, coupling_shrinkage_, noise scale)`` of the last fit."""
        return (self.reg_covar_, self.coupling_shrinkage_, self._noise_scale)

    def preset_selection(self, values) -> InteractionProMP:
        """Use ``values`` (:meth:`selected_values` of another fit) instead of choosing the
        ``"auto"`` regularization in the next fits (batched cross-validation chooses once
        on all demos); None restores the choice per fit. Returns ``self``."""
        self._preset = None if values is None else tuple(values)
        if self._preset is not None:
            self.reg_covar_, self.coupling_shrinkage_, self._noise_scale = self._preset
        return self

    def select_regularization(self, demos: Demonstrations, W: torch.Tensor,
                              resp: torch.Tensor, sums: torch.Tensor, shift: torch.Tensor):
        """Choose the ``"auto"`` values by k-fold held-out predictive likelihood and store
        them in ``reg_covar_``, ``coupling_shrinkage_`` and the noise scale.

        Args:
            demos: the M training demos.
            W: ``(M, D*N)`` their weights.
            resp: ``(M, K)`` responsibilities of a provisional fit.
            sums: ``(3, 4*D)`` moment sums (:meth:`data_sums`).
            shift: ``(4*D,)``.

        Returns:
            the :class:`~torchpromp.model.selection.Selection`.
        """
        unit = scale_regularizers(sums.to(self.dtype), shift, self.n_basis, 1.0, 1.0, "dof")
        fixed = {}
        if self.reg_covar != "auto":
            fixed["reg"] = self.reg_covar
        if self.covariance_type == "diag":
            fixed["shrinkage"] = 1.0
        elif self.coupling_shrinkage != "auto":
            fixed["shrinkage"] = self.coupling_shrinkage
        elif self.reg_covar != "auto":
            fixed["shrinkage"] = 0.0
        if self.obs_noise != "auto":
            fixed["noise"] = 1.0
        gen = torch.Generator().manual_seed(0 if self.random_state is None
                                            else int(self.random_state))
        sel = select_regularization(self.layout(), demos, W, resp, unit.reg,
                                    unit.residual_var, gen, fixed=fixed)
        self.reg_covar_, self.coupling_shrinkage_ = sel.reg, sel.shrinkage
        self._noise_scale = sel.noise
        return sel

    def shrinkage_factor(self):
        """The elementwise cross-DoF factor of the M-step ``(D*N, D*N)``, or None (full)."""
        s = self.coupling_shrinkage_
        if s is None:
            s = 1.0 if self.covariance_type == "diag" else (
                self.coupling_shrinkage if self.coupling_shrinkage != "auto" else 0.0)
        self.coupling_shrinkage_ = float(s)
        if s == 0.0:
            return None
        return coupling_factor(s, self.n_dofs, self.n_basis, self.dtype, self.device)

    def fitted_trajectories(self, demos: Demonstrations, W: torch.Tensor) -> list:
        """Each demo's own ProMP fit ``psi(z_i)^T w_i`` (eq. 1, 8): M tensors ``(T_i, D)``.

        Args:
            demos: M demonstrations.
            W: ``(M, D*N)`` their weights (:meth:`project`).
        """
        D, N = demos.n_dofs, self.n_basis
        Wr = W.reshape(-1, D, N)
        return [torch.einsum("tn,dn->td", self.basis_module(z.to(self.dtype)), Wr[i])
                for i, z in enumerate(demos.phases())]

    def data_shift(self, demos: Demonstrations, W: torch.Tensor) -> torch.Tensor:
        """``(4*D,)`` common shift of :meth:`data_sums` (see
        :func:`torchpromp.core.regularization.data_shift`)."""
        first = demos[[0]]
        return data_shift(first.trajectories, first.times, W[:1], self.n_basis,
                          self.fitted_trajectories(first, W[:1]))

    def data_sums(self, demos: Demonstrations, W: torch.Tensor, shift: torch.Tensor):
        """Moment sums ``(3, 4*D)`` of the weights, samples, velocities and fit residuals of
        each DoF about ``shift`` (additive over data shards and subsets); see
        :meth:`regularizers`."""
        return data_sums(demos.trajectories, demos.times, W, self.n_basis,
                         self.fitted_trajectories(demos, W), shift)

    def regularizers(self, sums: torch.Tensor, shift: torch.Tensor) -> Regularizers:
        """Absolute regularizer ``(D*N,)`` and noise variances ``(D,)``, ``(D,)`` of a fit
        on data with moment sums ``sums`` ``(3, 4*D)`` (see
        :func:`torchpromp.core.regularization.scale_regularizers`).

        ``"auto"`` values not chosen yet (:meth:`select_regularization`) are provisional:
        ``reg_covar`` 1e-2 of the weight variance, noise 1x the residual variance.
        """
        reg = self.reg_covar if self.reg_covar != "auto" else (
            self.reg_covar_ if self.reg_covar_ is not None else PROVISIONAL_REG)
        scaling = "dof" if self.reg_covar == "auto" else self.scaling
        noise = self.obs_noise if self.obs_noise != "auto" else VELOCITY_NOISE
        regs = scale_regularizers(sums.to(self.dtype), shift, self.n_basis, reg, noise,
                                  scaling)
        if self.obs_noise == "auto":
            regs.obs_noise = self._noise_scale * regs.residual_var
            regs.residual_var = self._noise_scale * regs.residual_var
        return regs

    def initial_guess(self):
        """The user's ``(weights_init, means_init, covariances_init)`` as tensors, or None."""
        if all(x is None for x in self.init):
            return None
        if not all(x is not None for x in self.init):
            raise ValueError("weights_init, means_init and covariances_init go together")
        return tuple(torch.as_tensor(np.asarray(x), dtype=self.dtype, device=self.device)
                     for x in self.init)

    def generator(self) -> torch.Generator:
        """A fresh CPU generator seeded with ``random_state`` (k-means++ seeding)."""
        gen = torch.Generator()
        if self.random_state is not None:
            gen.manual_seed(int(self.random_state))
        else:
            gen.seed()
        return gen

    def set_em_result(self, res: EMResult, regs: Regularizers, duration,
                      index: int = 0, warn: bool = True) -> InteractionProMP:
        """Make problem ``index`` of an EM result the fitted state of this model.

        Args:
            res: :class:`~torchpromp.core.em.EMResult` (batch dim B).
            regs: the :class:`~torchpromp.core.regularization.Regularizers` of that fit.
            duration: mean demo duration in seconds.
            index: which of the B problems.
            warn: warn (``ConvergenceWarning``) when EM did not converge.

        Returns:
            ``self``.
        """
        n = int(res.n_iter[index])
        dt, dev = self.dtype, self.device
        values = (res.weights[index], res.means[index], res.covariances[index], regs.reg,
                  regs.obs_noise, regs.velocity_noise, duration, res.lower_bounds[index, :n],
                  regs.residual_var)
        for name, v in zip(_BUFFERS, values):
            setattr(self, name, torch.as_tensor(v).to(dtype=dt, device=dev).clone())
        self.converged_, self.n_iter_ = bool(res.converged[index]), n
        self.lower_bound_ = float(res.lower_bound[index])
        if warn and not self.converged_ and self.max_iter > 0:
            warnings.warn(f"EM did not converge in max_iter={self.max_iter} iterations "
                          f"(tol={self.tol}); increase max_iter or tol", ConvergenceWarning,
                          stacklevel=3)
        return self

    # ------------------------------------------------------------------ layout
    def check_fitted(self) -> None:
        """Raise ``RuntimeError`` unless :meth:`fit` (or :meth:`load`) has run."""
        if self.means_.numel() == 0:
            raise RuntimeError("this InteractionProMP is not fitted yet: call fit(demos) first")

    def layout(self) -> Layout:
        """The :class:`~torchpromp.model.layout.Layout` (DoFs, basis, noise defaults) that
        posteriors and the online conditioner use."""
        self.check_fitted()
        res = self.residual_var_ if self.residual_var_.numel() else None
        return Layout(self.basis_module, list(self.dof_names), list(self.observed),
                      self.obs_noise_, self.velocity_noise_, float(self.duration_), res)

    def condition(self, phase, values, dofs=None, noise=None, velocities=None,
                  velocity_noise=None, duration=None) -> Posterior:
        """Condition every component on observations y* (eq. 5, 9) and recognize (16-18).

        Args:
            phase: ``(..., n)`` phases of the observations (each row its own phase, so
                observations may be sparse and asynchronous).
            values: ``(..., n, P)`` observed positions of the P DoFs ``dofs``; NaN marks a
                missing entry. Leading dims are independent queries.
            dofs: indices or names of the P observed DoFs; default the model's ``observed``.
            noise: observation noise variance: scalar, ``(P,)`` per DoF, ``(P, P)`` per time
                step, or ``(n*P, n*P)`` (time-major) for the whole sequence; default
                ``obs_noise_``.
            velocities: optional ``(..., n, P)`` observed velocities (d/dt, in units per
                second) at the same phases; ``velocity_noise`` as ``noise``.
            duration: seconds per unit phase for velocities (default ``duration_``).

        Returns:
            :class:`Posterior` with ``log_likelihood``, ``probs``, ``component`` ``(..., K)``.
        """
        lay = self.layout()
        zero = torch.zeros(self.n_components, dtype=self.dtype, device=self.device)
        return condition_mixture(lay, torch.log(self.weights_), self.means_, self.covariances_,
                                 zero, phase, values, dofs, noise, velocities, velocity_noise,
                                 duration)

    def recognize(self, phase, values, dofs=None, **kw) -> torch.Tensor:
        """``p(k | y*)`` ``(..., K)``; the same as ``condition(...).probs``."""
        return self.condition(phase, values, dofs, **kw).probs

    def predict(self, phase, values, phase_out, dofs=None, out_dofs=None, mode: str = "map",
                **kw) -> torch.Tensor:
        """Mean trajectory of the inferred DoFs given observations: ``(..., T, Q)``.

        ``out_dofs`` defaults to the DoFs that are not observed (the robot's).
        """
        post = self.condition(phase, values, dofs, **kw)
        out = post.layout.resolve(out_dofs, self.inferred or range(self.n_dofs))
        return post.trajectory(phase_out, out, mode=mode).mean

    # ------------------------------------------------------------------ prior trajectories
    def trajectory(self, phase_out, dofs=None, derivative: bool = False) -> TrajectoryDistribution:
        """Prior trajectory distribution of every component (eq. 4, 10).

        Returns:
            :class:`TrajectoryDistribution` with mean/std ``(K, T, Q)``.
        """
        dof_list, phi, z = self.layout().output_basis(phase_out, dofs, derivative)
        idx = torch.as_tensor(dof_list, device=self.device)
        D, N = self.n_dofs, self.n_basis
        mu = trajectory_mean(self.means_, phi, idx, D, N)
        var = trajectory_var(self.covariances_, None, phi, idx, D, N)
        return TrajectoryDistribution(z, mu, var, [self.dof_names[d] for d in dof_list])

    def sample(self, n: int, phase_out, generator: torch.Generator | None = None) -> torch.Tensor:
        """Sample ``n`` trajectories of all D DoFs from the mixture: ``(n, T, D)``.

        Components are drawn with probabilities ``weights_``, weights from
        ``N(mu_k, Sigma_k)`` via Cholesky factors; ``generator`` is a CPU generator.
        """
        _, phi, _ = self.layout().output_basis(phase_out, None, False)
        k = torch.multinomial(self.weights_.cpu().double(), int(n), replacement=True,
                              generator=generator).to(self.device)
        eps = torch.randn(int(n), self.means_.shape[-1], generator=generator,
                          dtype=torch.float64).to(dtype=self.dtype, device=self.device)
        L = cholesky(self.covariances_, what="component covariance")
        w = self.means_[k] + torch.einsum("sde,se->sd", L[k], eps)
        return torch.einsum("tn,sdn->std", phi, w.reshape(int(n), self.n_dofs, self.n_basis))

    # ------------------------------------------------------------------ files
    def get_params(self, deep: bool = True) -> dict:
        """Constructor arguments (scikit-learn's ``get_params``), JSON-serializable except
        the ``*_init`` arrays (omitted)."""
        return {"n_components": self.n_components, "n_basis": self.n_basis,
                "reg_covar": self.reg_covar, "obs_noise": self.obs_noise,
                "scaling": self.scaling, "n_init": self.n_init, "max_iter": self.max_iter,
                "tol": self.tol, "random_state": self.random_state, "ridge": self.ridge,
                "basis_width": self.basis_module.width, "covariance_type": self.covariance_type,
                "coupling_shrinkage": self.coupling_shrinkage}

    def save(self, path) -> None:
        """Write tensors, a SHA-256 checksum and JSON metadata (no pickled objects),
        atomically; see :mod:`torchpromp.model.serialization`."""
        save_model(self, path)

    @classmethod
    def load(cls, path, map_location="cpu") -> InteractionProMP:
        """Read a file written by :meth:`save` (``torch.load(weights_only=True)``), verify
        its checksum and the consistency of every field; a damaged or foreign file raises
        ``ValueError`` naming the file and the field, and executes nothing."""
        return load_model(cls, path, map_location)
