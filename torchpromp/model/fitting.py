"""Fitting an :class:`~torchpromp.InteractionProMP` (Sect. 3.3, eq. 11-15): projection of
the demos to weights (eq. 8), data-scaled regularizers and EM through the one entry point of
:mod:`torchpromp.core.em`; the amount of regularization is chosen by
:mod:`.regularization_choice`.

:class:`FittingMixin` holds these methods of the model; it needs the model's buffers and
constructor arguments and is not used on its own.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import torch

from ..core.analytic_shrinkage import SHRINKAGE_METHODS
from ..core.em import fit_from, initialize
from ..core.em_result import EMResult, final_log_resp, pooled_result
from ..core.exceptions import ConvergenceWarning
from ..core.observation_inputs import as_tensor
from ..core.phase import duration_log_std
from ..core.projection import fitted_trajectories, project_trajectories
from ..core.regularization import (
    Regularizers,
    data_shift,
    data_sums,
    data_sums_per_demo,
    scale_regularizers,
)
from ..core.threads import threads_for
from ..data.demonstrations import Demonstrations
from .fit_warnings import warn_data, warn_degenerate, warn_label_disagreement, warn_single_demo
from .odd_recordings import leave_out_odd
from .params import check_labels
from .partition import record_partition
from .serialization import BUFFERS, check_mixture_parameters
from .timing_calibration import calibrate_temperature

if TYPE_CHECKING:
    from .interaction import InteractionProMP

__all__ = ["ANALYTIC_FLOOR", "POOLING_DEMOS", "PROVISIONAL_REG", "VELOCITY_NOISE",
           "FittingMixin"]

#: provisional "auto" values of the fit that yields the responsibilities for the selection
PROVISIONAL_REG = 1e-2
#: weight, in demos, of the pooled within-component covariance given to each component
#: of the fitted mixture when reg_covar="auto" (:func:`torchpromp.core.em_result.pooled_result`,
#: after EM; the held-out selection scores the demos' own covariances): as much as a
#: typical task's own demos (the 5-20 per task this library is for), so a component of
#: fewer demos leans on the pooled estimate and one of many keeps its own (2 until
#: 2026-12-23; README "Defaults, and why"). Inside the EM iterations the same prior let
#: components empty (E4, K = 9-10), so it is applied to the result
POOLING_DEMOS = 10.0
#: velocity noise as a fraction of each DoF's velocity variance when obs_noise="auto"
VELOCITY_NOISE = 1e-3
#: reg_covar="ledoit_wolf" / "oas": the diagonal floor (of each DoF's weight variance) after
#: the shrinkage, so that a DoF without variance in a component stays positive definite
ANALYTIC_FLOOR = 1e-6


class FittingMixin:
    """The fitting methods of :class:`~torchpromp.InteractionProMP` (see there)."""

    #: the chosen multiple of ``residual_var_`` that is the default observation noise
    noise_scale_: float = 1.0
    #: the bands' multiple of it (:mod:`~torchpromp.model.band_choice`; None: noise_scale_)
    band_noise_scale_: float | None = None
    #: the chosen correction c of conditioned variances (:meth:`Layout.conditional_var`)
    variance_scale_: float = 1.0
    #: the timing model's reg and noise relative to the model's own (1: the model's)
    timing_reg_scale_: float = 1.0
    timing_noise_scale_: float = 1.0
    #: phase estimation's likelihood temperature (:mod:`~.timing_calibration`; 1: plain)
    timing_temperature_: float = 1.0
    #: values preset by :meth:`preset_selection` (None: choose per fit)
    preset_ = None
    preset_timing_ = (1.0, 1.0, 1.0)
    #: the rank of a low-rank covariance type used by the last fit (None: not low rank)
    n_factors_ = None
    #: std of the log demo durations within components (phase estimation); None: unknown
    duration_log_std_ = None
    #: each component's speed prior, centre and spread of log alpha (None: shared prior)
    speed_log_means_ = speed_log_stds_ = None
    #: per-component analytic shrinkage intensities (reg_covar="ledoit_wolf" / "oas")
    shrinkage_ = None

    def _as_demos(self, demos, observed=None, dof_names=None, times=None) -> Demonstrations:
        if isinstance(demos, Demonstrations):
            if dof_names is not None or times is not None:
                raise TypeError("fit: dof_names and times are for a list of arrays; "
                                "Demonstrations carry their own")
            if observed is not None:
                demos = Demonstrations(demos.trajectories, demos.times, demos.dof_names,
                                       observed=observed, labels=demos.labels)
            return demos
        if demos is None or isinstance(demos, (str, bytes, int, float)):
            raise TypeError(f"demos: expected Demonstrations or a list of (T, D) arrays, got "
                            f"{type(demos).__name__} (a folder of CSV files: "
                            "tp.Demonstrations.from_csv_dir(path))")
        return Demonstrations(demos, times=times, dof_names=dof_names, observed=observed)

    def project(self, demos, observed=None) -> torch.Tensor:
        """Per-demo weights by ridge regression: ``(M, D*N)`` in the layout of eq. (8).

        Args:
            demos: :class:`Demonstrations` or a list of ``(T_i, D)`` tensors (phase from
                uniform sampling).
            observed: with a list: the observed DoFs (indices or names), as in
                :class:`Demonstrations`; with :class:`Demonstrations`: replaces their
                ``observed``; default None (theirs, or the :class:`Demonstrations`
                default).

        Returns:
            ``(M, D*N)`` per-demo weights.
        """
        demos = self._as_demos(demos, observed)
        if self.dof_names and demos.n_dofs != self.n_dofs:
            raise ValueError(f"demos have {demos.n_dofs} DoFs, the model has {self.n_dofs}")
        return project_trajectories(self.basis_module, demos.trajectories, demos.phases(),
                                    self.ridge, dtype=self.dtype, device=self.device)

    def fit(self, demos, observed=None, dof_names=None, times=None,
            callback=None, labels=None, odd_demos="leave_out") -> InteractionProMP:
        """Fit the mixture (eq. 11-15) to unlabeled demonstrations; returns ``self``.

        Args:
            demos: :class:`Demonstrations`, or a list of ``(T_i, D)`` tensors/arrays.
            observed: the observed DoFs (indices or names), as in
                :class:`Demonstrations`; with :class:`Demonstrations` it replaces theirs.
            dof_names: with a list of arrays: the D DoF names (as in
                :class:`Demonstrations`); with :class:`Demonstrations` a ``TypeError``.
            times: with a list of arrays: the demos' time stamps, ``(T_i,)`` each (as in
                :class:`Demonstrations`); with :class:`Demonstrations` a ``TypeError``.
            callback: optional ``callback(iteration, lower_bound (B,), weights (B, K),
                log_resp (B, M, K))`` called after every EM iteration (logging).
            labels: optional task labels: ``(M,)`` integers in ``[0, K)`` with every
                component present, M task names, or True for ``demos.labels`` (named
                tasks are numbered among those present): EM starts from this partition
                (one M-step) instead of k-means, then iterates as usual;
                ``component_labels_`` names the components from them. Default None:
                unlabeled, the paper's setting.
            odd_demos: ``"leave_out"`` (default): a demo in other units (values or clock 30x
                the others', :mod:`~.odd_recordings`) is named, not fitted; ``"keep"``: fitted.

        Raises:
            ValueError, ComponentCollapseError, ...: the model is then left exactly as it
                was before the call (fitted or not).
        """
        demos = self._as_demos(demos, observed, dof_names, times)
        start_labels, start_names = self.check_labels(labels, demos)
        demos, start_labels = leave_out_odd(demos, start_labels, start_names, odd_demos,
                                            self.preset_ is None)  # folds: the fit's demos
        d = demos.n_dofs * self.n_basis
        work = sum(int(y.shape[0]) for y in demos.trajectories) * d + \
            len(demos) * self.n_components * d * d
        # a fit that raises (a collapsing component, an interrupt, a failing callback)
        # leaves the model as it was: the attributes and the buffer table are restored
        # (the fit assigns new tensors, it never writes into the old ones)
        before = {k: (dict(v) if k == "_buffers" else v) for k, v in self.__dict__.items()}
        try:
            self._start_labels, self._start_names = start_labels, start_names
            with threads_for(work):            # small fits run on one intra-op thread
                self._fit(demos, callback)
            del self._start_labels, self._start_names
            return self
        except BaseException:
            self.__dict__.clear()
            self.__dict__.update(before)
            raise

    def check_labels(self, labels, demos: Demonstrations):
        """``fit``'s ``labels``, checked (:func:`~torchpromp.model.params.check_labels`).

        Args:
            labels: None / False, True (``demos.labels``), M task names, or ``(M,)``
                integers in ``[0, K)`` with every component present.
            demos: the M demonstrations to fit.

        Returns:
            ``((M,) long tensor, K task names or None)``; ``(None, None)``: k-means.
        """
        return check_labels(labels, demos, self.n_components,
                            any(x is not None for x in self.init))

    def _fit(self, demos: Demonstrations, callback) -> InteractionProMP:
        """:meth:`fit` on checked demonstrations."""
        if len(demos) < self.n_components:
            raise ValueError(f"n_components={self.n_components}: fewer demonstrations "
                             f"({len(demos)}) than mixture components; give n_components <= "
                             f"{len(demos)} (tp.select_n_components chooses one)")
        self.dof_names = list(demos.dof_names)
        self.observed = list(demos.observed)
        analytic = self.reg_covar in SHRINKAGE_METHODS
        # the "auto" choices hold demos out and the analytic ones need two samples: one
        # demo keeps the provisional values (the degenerate-component warning follows)
        single = len(demos) < 2 and self.preset_ is None and (analytic or self.needs_selection())
        self.reg_covar_ = None if self.reg_covar == "auto" or analytic else self.reg_covar
        if single:
            self.reg_covar_ = PROVISIONAL_REG if self.reg_covar_ is None else self.reg_covar_
            warn_single_demo(self.reg_covar, self.obs_noise, self.reg_covar_)
        self.coupling_shrinkage_, self.noise_scale_, self.band_noise_scale_ = None, 1.0, None
        self.selection_ = None
        self.shrinkage_, self.variance_scale_, self.pooling_ = None, 1.0, None
        self.timing_reg_scale_, self.timing_noise_scale_ = 1.0, 1.0
        self.timing_temperature_ = 1.0
        self.n_factors_ = None if self.n_factors == "auto" else self.n_factors
        if self.preset_ is not None:
            self.preset_selection(self.preset_, self.preset_timing_)
        if self.timing_temperature != "auto":
            self.timing_temperature_ = float(self.timing_temperature)
        W = self.project(demos)
        shift = self.data_shift(demos, W)
        sums = self.data_sums(demos, W, shift)
        if self.preset_ is None:              # fold fits: the full fit has warned already
            warn_data(self.dof_names, demos, sums, shift, self.fitted_trajectories(demos, W))
        regs = self.regularizers(sums, shift)
        shrink = self.shrinkage_factor(analytic or single)
        spread = duration_log_std(demos.durations)
        start = None
        if analytic and not single:
            regs, shrink, start = self.analytic_shrinkage(demos, W, sums, shift, spread)
        elif self.needs_selection() and not single:
            # a provisional fit gives the responsibilities; the folds reuse them
            res = self.fit_em(W, regs, shrink, None)
            resp = final_log_resp(res, W[None], torch.ones(1, W.shape[0], dtype=W.dtype,
                                                           device=W.device))[0]
            self.set_em_result(res, regs, demos.durations.mean(), warn=False,
                               duration_log_std=spread)
            self.selection_ = self.select_regularization(demos, W, resp.exp(), sums, shift)
            regs, shrink = self.regularizers(sums, shift), self.shrinkage_factor()
        res = self.fit_em(W, regs, shrink, callback, start)
        self.set_em_result(res, regs, demos.durations.mean(), duration_log_std=spread)
        warn_degenerate(self.weights_, demos, res, W)
        ones = torch.ones(1, W.shape[0], dtype=W.dtype, device=W.device)
        log_resp = final_log_resp(res, W[None], ones)[0]                 # (M, K)
        record_partition(self, demos, log_resp.exp(), labels=self._start_labels,
                         names=self._start_names)
        if self.preset_ is None and getattr(self, "_start_labels", None) is None:
            warn_label_disagreement(log_resp.argmax(-1), demos, self.n_components)
        if self.selection_ is not None and self.timing_temperature == "auto":
            # after the final EM: the fold fits reuse the chosen values
            choice = calibrate_temperature(self, demos, W=W)
            self.timing_temperature_ = choice.temperature
            self.selection_.temperature_scores = choice.scores
        return self

    def fit_em(self, W, regs, shrink, callback, init=None):
        """EM (eq. 11-15: :func:`torchpromp.core.em.initialize` + ``fit_from``, then the
        covariance pooling of :meth:`pooling_strength`).

        Args:
            W: ``(M, D*N)`` per-demo weights (:meth:`project`).
            regs: the :class:`~torchpromp.core.regularization.Regularizers` of the fit
                (its ``reg`` ``(D*N,)`` is added to every covariance diagonal).
            shrink: the M-step structure of :meth:`shrinkage_factor`: ``(D*N, D*N)``
                cross-DoF factor, a low-rank or analytic-shrinkage structure, or None
                (full).
            callback: optional ``callback(iteration, lower_bound, weights, log_resp)``
                called after every EM iteration (see :meth:`fit`), or None.
            init: optional start ``(weights (K,), means (K, D*N), covariances
                (K, D*N, D*N))``; default :meth:`initial_guess` (k-means++ when that is
                None).

        Returns:
            the pooled :class:`~torchpromp.core.em_result.EMResult` (one problem).
        """
        given = self.initial_guess() if init is None else init
        labels = getattr(self, "_start_labels", None) if given is None else None
        start = initialize(W, None, self.n_components, regs.reg, self.generator(),
                           self.n_init, given, shrink, labels=labels)
        res = fit_from(start, W, None, regs.reg, max_iter=self.max_iter, tol=self.tol,
                       callback=callback, shrink=shrink, cholesky=False)
        n = torch.full((1,), W.shape[0], dtype=W.dtype, device=W.device)
        return pooled_result(res, n, self.pooling_strength())

    def fitted_trajectories(self, demos: Demonstrations, W: torch.Tensor) -> list:
        """Each demo's own ProMP fit ``psi(z_i)^T w_i`` (eq. 1, 8): M tensors ``(T_i, D)``.

        Args:
            demos: M demonstrations.
            W: ``(M, D*N)`` their weights (:meth:`project`).
        """
        return fitted_trajectories(self.basis_module, demos.phases(), W)

    def data_shift(self, demos: Demonstrations, W: torch.Tensor) -> torch.Tensor:
        """``(4*D + D*N,)`` common shift of :meth:`data_sums` (see
        :func:`torchpromp.core.regularization.data_shift`), taken from the first demo.

        Args:
            demos: the M demonstrations (only the first is read).
            W: ``(M, D*N)`` their weights (only ``W[:1]`` is read).

        Returns:
            ``(4*D + D*N,)`` shift of the weights, samples, velocities and fit residuals
            of each DoF, then of each weight.
        """
        first = demos[[0]]
        return data_shift(first.trajectories, first.times, W[:1], self.n_basis,
                          self.fitted_trajectories(first, W[:1]))

    def data_sums(self, demos: Demonstrations, W: torch.Tensor, shift: torch.Tensor):
        """Moment sums ``(3, 4*D + D*N)`` of the weights, samples, velocities and fit
        residuals of each DoF, then of each weight, about ``shift`` (additive over data
        shards and subsets); see :meth:`regularizers`.

        Args:
            demos: the M demonstrations.
            W: ``(M, D*N)`` their weights (:meth:`project`).
            shift: ``(4*D + D*N,)`` common shift (:meth:`data_shift`).

        Returns:
            ``(3, 4*D + D*N)`` moment sums.
        """
        return data_sums(demos.trajectories, demos.times, W, self.n_basis,
                         self.fitted_trajectories(demos, W), shift)

    def data_sums_per_demo(self, demos: Demonstrations, W: torch.Tensor,
                           shift: torch.Tensor) -> torch.Tensor:
        """:meth:`data_sums` of each demo (cross-validation folds add up their demos' rows).

        Args:
            demos: the M demonstrations.
            W: ``(M, D*N)`` their weights (:meth:`project`).
            shift: ``(4*D + D*N,)`` common shift (:meth:`data_shift`).

        Returns:
            ``(M, 3, 4*D + D*N)`` moment sums, one row per demo.
        """
        return data_sums_per_demo(demos.trajectories, demos.times, W, self.n_basis,
                                  self.fitted_trajectories(demos, W), shift)

    def regularizers(self, sums: torch.Tensor, shift: torch.Tensor) -> Regularizers:
        """Absolute regularizer ``(D*N,)`` and noise variances ``(D,)``, ``(D,)`` of a fit
        on data with moment sums ``sums`` ``(3, 4*D + D*N)`` (see
        :func:`torchpromp.core.regularization.scale_regularizers`).

        ``"auto"`` values not chosen yet (:meth:`select_regularization`) are provisional:
        ``reg_covar`` 1e-2 of the weight variance, noise 1x the residual variance.

        Args:
            sums: ``(3, 4*D + D*N)`` moment sums (:meth:`data_sums`).
            shift: ``(4*D + D*N,)`` their common shift (:meth:`data_shift`).

        Returns:
            :class:`~torchpromp.core.regularization.Regularizers` (``reg`` ``(D*N,)``,
            ``obs_noise``, ``velocity_noise`` and ``residual_var`` ``(D,)``).
        """
        chosen = self.reg_covar == "auto" or self.reg_covar in SHRINKAGE_METHODS
        reg = self.reg_covar if not chosen else (
            self.reg_covar_ if self.reg_covar_ is not None else PROVISIONAL_REG)
        # the "auto" grids are fractions of each DoF's variance; ``scaling`` is how a
        # *number* given for reg_covar / obs_noise is read, each on its own
        reg_scaling = "dof" if chosen else self.scaling
        noise_scaling = "dof" if self.obs_noise == "auto" else self.scaling
        noise = self.obs_noise if self.obs_noise != "auto" else VELOCITY_NOISE
        # "auto": band_reg, the inferred DoFs' regularizer of the fitted covariances, follows
        # their demos' variation along the movement (weight_profile, added after EM); EM,
        # the selection and the observed DoFs keep the even one (recognition, timing)
        regs = scale_regularizers(sums.to(self.dtype), shift, self.n_basis, reg, noise,
                                  reg_scaling, self.profiled_dofs())
        if noise_scaling != reg_scaling:
            other = scale_regularizers(sums.to(self.dtype), shift, self.n_basis, reg, noise,
                                       noise_scaling)
            regs.obs_noise, regs.velocity_noise = other.obs_noise, other.velocity_noise
        if self.obs_noise == "auto":
            band = self.band_noise_scale_
            regs.obs_noise = self.noise_scale_ * regs.residual_var
            regs.residual_var = (self.noise_scale_ if band is None else band) * regs.residual_var
        return regs

    def initial_guess(self):
        """The user's ``(weights_init, means_init, covariances_init)`` as tensors, or None.

        Checked: shapes ``(K,)``, ``(K, D*N)``, ``(K, D*N, D*N)`` (``D*N`` of the data once
        :meth:`fit` has seen it), weights positive and summing to 1, finite means,
        symmetric positive definite covariances.

        Raises:
            ValueError: naming the argument and what is wrong with it.
        """
        if all(x is None for x in self.init):
            return None
        if not all(x is not None for x in self.init):
            raise ValueError("weights_init, means_init and covariances_init go together")
        names = ("weights_init", "means_init", "covariances_init")
        w, m, c = (as_tensor(x, self.dtype, self.device, name)
                   for x, name in zip(self.init, names))
        K = self.n_components
        d = self.n_dofs * self.n_basis if self.n_dofs else (m.shape[-1] if m.ndim else 0)
        for t, name, shape in zip((w, m, c), names, ((K,), (K, d), (K, d, d))):
            if tuple(t.shape) != shape:
                what = f"K={K}" + (f", D*N={self.n_dofs}*{self.n_basis}={d}"
                                   if self.n_dofs else "")
                raise ValueError(f"{name}: expected shape {shape} ({what}), got "
                                 f"{tuple(t.shape)}")

        def fail(field, why):
            raise ValueError(f"{field}: {why}")

        check_mixture_parameters(fail, w, m, c, names)
        return w, m, c

    def generator(self) -> torch.Generator:
        """A fresh CPU generator seeded with ``random_state`` (k-means++ seeding)."""
        gen = torch.Generator()
        if self.random_state is not None:
            gen.manual_seed(int(self.random_state))
        else:
            gen.seed()
        return gen

    def set_em_result(self, res: EMResult, regs: Regularizers, duration,
                      index: int = 0, warn: bool = True,
                      duration_log_std: float | None = None) -> InteractionProMP:
        """Make problem ``index`` of an EM result the fitted state of this model.

        Args:
            res: :class:`~torchpromp.core.em_result.EMResult` (batch dim B).
            regs: the :class:`~torchpromp.core.regularization.Regularizers` of that fit.
            duration: mean demo duration in seconds.
            index: which of the B problems.
            warn: warn (``ConvergenceWarning``) when EM did not converge.
            duration_log_std: std of the log demo durations
                (:func:`~torchpromp.core.phase.duration_log_std`), the spread of the
                learned speed prior of phase estimation; None: unknown (flat prior).

        Returns:
            ``self``.
        """
        n = int(res.n_iter[index])
        dt, dev = self.dtype, self.device
        cov, reg = res.covariances[index], regs.reg
        if regs.band_reg is not None:       # the band's regularizer, after EM (the partition)
            cov, reg = cov + torch.diag_embed(regs.band_reg - reg).to(cov), regs.band_reg
        values = (res.weights[index], res.means[index], cov, reg, regs.obs_noise,
                  regs.velocity_noise, duration, res.lower_bounds[index, :n], regs.residual_var)
        for name, v in zip(BUFFERS, values):
            setattr(self, name, torch.as_tensor(v).to(dtype=dt, device=dev).clone())
        self.converged_, self.n_iter_ = bool(res.converged[index]), n
        self.duration_log_std_ = None if duration_log_std is None else float(duration_log_std)
        self.speed_log_means_ = self.speed_log_stds_ = None      # record_partition sets them
        self.component_labels_ = None
        self.lower_bound_ = float(res.lower_bound[index])
        if warn and not self.converged_ and self.max_iter > 0:
            warnings.warn(f"EM did not converge in max_iter={self.max_iter} iterations "
                          f"(tol={self.tol}); increase max_iter or tol", ConvergenceWarning,
                          stacklevel=3)
        return self
