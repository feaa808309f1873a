"""InteractionProMP: a mixture of Interaction ProMPs as a torch module (Sect. 3.2-3.3).

``n_components=1`` is the single Interaction ProMP of Sect. 3.2. Fitted state lives in
buffers, so ``.to(device, dtype)`` and ``state_dict()`` work; ``save``/``load`` write tensors
and JSON metadata only. The fitting methods live in :mod:`.fitting`, the inference methods
in :mod:`.inference`.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..core.basis import RBFBasis
from ..core.factor import LOW_RANK_TYPES
from ..core.observation_inputs import as_phase
from .fitting import FittingMixin
from .inference import InferenceMixin
from .layout import Layout
from .params import check_auto_or_number, check_integer, check_number, check_seed
from .regularization_choice import RegularizationMixin
from .serialization import (
    BUFFERS,
    load_model,
    metadata_from_tensor,
    metadata_tensor,
    prepare_state_dict_load,
    restore_metadata,
    save_model,
)

__all__ = ["COVARIANCE_TYPES", "InteractionProMP"]

#: the accepted ``covariance_type`` values
COVARIANCE_TYPES = ("full", "diag", *LOW_RANK_TYPES)


class InteractionProMP(FittingMixin, RegularizationMixin, InferenceMixin, nn.Module):
    """Mixture of Interaction ProMPs fitted by EM on per-demo weight vectors.

    Args:
        n_components: K; 1 is the single Interaction ProMP.
        n_basis: N basis functions per DoF; weight vectors have D*N entries (eq. 8).
        reg_covar: ``"auto"`` (default) or a number added to every covariance diagonal in
            EM (scikit-learn's ``reg_covar``). A number is, with ``scaling="dof"``
            (default), a *fraction of each DoF's weight variance* across the training
            demos, so DoFs in metres and in radians, or data at 1e6 scale, are regularized
            alike; with ``scaling="none"`` it is absolute. ``"auto"`` chooses the fraction,
            the cross-DoF shrinkage and a correction ``c`` of the conditioned variances
            (``min(prior, c posterior)``: what few demos leave unexplained is biased low)
            by held-out predictive likelihood (:mod:`torchpromp.model.selection`); the
            choices are ``reg_covar_``, ``coupling_shrinkage_``, ``variance_scale_``.
            ``"ledoit_wolf"`` / ``"oas"``: analytic shrinkage of each component toward a
            per-DoF diagonal target (:mod:`torchpromp.core.analytic_shrinkage`), the
            intensities are ``shrinkage_`` (a list of K floats).
        obs_noise: ``"auto"`` (default) or a number: the default observation noise variance
            ``Sigma_y*`` of conditioning. A number is, with ``scaling="dof"``, a fraction of
            each DoF's variance over all training samples. ``"auto"`` is a multiple (chosen
            as above) of the variance of the demos about their own ProMP fits (the noise a
            recording shows); the absolute values are ``obs_noise_``.
        scaling: ``"dof"`` or ``"none"`` (see above): how a *number* given for ``reg_covar``
            or ``obs_noise`` is read, each on its own (the ``"auto"`` grids are relative).
        covariance_type: ``"full"`` (coupling between all DoFs, the paper) or ``"diag"``
            (per-DoF N x N blocks only: no coupling between DoFs, the baseline that shows
            what coupling buys), or a low-rank-plus-diagonal covariance per component:
            ``"ppca"`` (``W W^T + sigma^2 I``, mixtures of probabilistic PCA) or
            ``"factor"`` (``Lambda Lambda^T + Psi``, mixtures of factor analysers) with
            ``n_factors`` directions (:mod:`torchpromp.core.factor`).
        n_factors: rank ``q`` of the ``"ppca"`` / ``"factor"`` covariances (< D*N), or
            ``"auto"``: chosen from 1, 2, 4, 8, 16 (below D*N and the number of demos) with
            the regularization, by the same held-out predictive likelihood; the rank used
            is ``n_factors_``.
        coupling_shrinkage: ``"auto"`` or ``s`` in [0, 1]: the covariances are
            ``(1 - s) Sigma + s blockdiag(Sigma)`` in every M-step (``"diag"`` is s = 1).
            ``"auto"`` is chosen with ``reg_covar="auto"`` and is 0 when ``reg_covar`` is a
            number (the plain EM of scikit-learn). The value used is
            ``coupling_shrinkage_``.
        n_init: k-means++ restarts of EM; the fit with the largest lower bound is kept.
            With fewer demos than weights the restarts are the ``n_init`` distinct
            partitions with the largest lower bound among ``n_init * SCREENED_STARTS``
            k-means++ runs (:func:`torchpromp.core.em.initialize`).
        max_iter: the most EM iterations of each restart (an integer >= 1).
        tol: EM stops when the change of the mean log-likelihood is below ``tol`` (>= 0).
        random_state: seed of the ``torch.Generator`` used by the k-means++ seeding.
        ridge: regularizer of the per-demo ridge regression (see :mod:`.projection`).
        basis_width: RBF variance in phase units (default: overlap 0.7, see :mod:`.basis`).
        weights_init: optional initial mixture weights ``(K,)`` (as scikit-learn's
            ``weights_init``).
        means_init: optional initial component means ``(K, D*N)`` (as scikit-learn's
            ``means_init``).
        covariances_init: optional initial component covariances ``(K, D*N, D*N)`` (as
            scikit-learn's ``*_init``).
        dtype: floating type of every buffer and of the results: ``torch.float64``
            (default) or ``torch.float32``, or its name as a string (``"float32"``); any
            other type raises ``TypeError``. ``.to(dtype)`` converts a model later.
        timing_temperature: ``"auto"`` (default) or a number > 0: the likelihood
            temperature ``tau`` of phase estimation's timing posterior
            ``p(c) p(y* | C, c)^tau`` (the likelihood of eq. 18;
            :func:`~torchpromp.model.phase_estimation.resolve_temperature`).
            ``"auto"`` chooses it on held-out demos when the fit runs the ``"auto"``
            selection (:mod:`~torchpromp.model.timing_calibration`), else uses 1; the
            value used is ``timing_temperature_``.

    Fitted attributes (after :meth:`fit`): ``weights_`` (K,), ``means_`` (K, D*N),
    ``covariances_`` (K, D*N, D*N), ``converged_``, ``n_iter_``, ``lower_bound_`` (mean
    log-likelihood of the training weights), ``lower_bounds_`` (n_iter_,), ``obs_noise_``
    (D,) absolute noise variances, ``reg_`` (D*N,) the absolute diagonal regularizer,
    ``reg_covar_`` and ``coupling_shrinkage_`` the values used, ``variance_scale_`` the
    correction ``c`` of conditioned variances (``min(prior, c posterior)``, 1 unless
    ``"auto"`` chose more; :meth:`Layout.conditional_var`),
    ``residual_var_`` (D,) the
    noise of a recording about its ProMP trajectory (``trajectory(..., predictive=True)``;
    under ``obs_noise="auto"`` the demos' residual variance times ``band_noise_scale_``,
    the multiple chosen for the bands on the pooled covariances where the pooled prior is
    kept, else ``noise_scale_``, i.e. ``obs_noise_``),
    ``selection_`` the score table of the ``"auto"`` choice (or None), ``duration_`` mean
    demo duration in seconds (converts phase to time derivatives), ``speed_log_means_`` /
    ``speed_log_stds_`` (K floats each) and ``duration_log_std_`` each component's speed
    prior of phase estimation (:func:`~torchpromp.core.phase_prior.duration_log_stats`),
    ``timing_reg_scale_`` and ``timing_noise_scale_`` the timing model of phase estimation
    relative to the model's own ``reg_`` and ``obs_noise_`` (chosen by the held-out density
    of the observed DoFs; 1 unless ``"auto"`` chose otherwise;
    :func:`~torchpromp.model.phase_estimation.timing_parameters`), ``timing_temperature_``
    the likelihood temperature of phase estimation's timing posterior (constructor
    ``timing_temperature``: ``"auto"`` chooses it on held-out demos whenever the fit runs
    the ``"auto"`` selection, :mod:`~torchpromp.model.timing_calibration`, else 1; or a
    number > 0).

    The user API is the methods of the README's table (``fit``, ``condition``,
    ``trajectory``, ``recognize``, ``predict``, ``sample``, ``score``, ``bic``, ``save``, ...).
    The other public methods (``fit_em``, ``data_sums``, ``layout``, ``prior_blocks``,
    ``preset_selection``, ...) are public because the library's other modules call them, and
    they may change between versions.
    """

    def __init__(self, n_components: int = 1, n_basis: int = 20, reg_covar="auto",
                 obs_noise="auto", scaling: str = "dof", n_init: int = 5,
                 max_iter: int = 100, tol: float = 1e-6, random_state: int | None = 0,
                 ridge: float = 1e-8, basis_width: float | None = None, weights_init=None,
                 means_init=None, covariances_init=None, dtype=torch.float64,
                 covariance_type: str = "full", coupling_shrinkage="auto",
                 n_factors: int | str | None = None, timing_temperature="auto"):
        super().__init__()
        if isinstance(dtype, str) and isinstance(getattr(torch, dtype, None), torch.dtype):
            dtype = getattr(torch, dtype)                           # "float64" -> torch.float64
        if dtype not in (torch.float64, torch.float32):
            raise TypeError(f"dtype must be torch.float64 (default) or torch.float32, got "
                            f"{dtype!r}")
        self.n_components = check_integer("n_components", n_components, 1)
        if scaling not in ("dof", "none"):
            raise ValueError(f"scaling must be 'dof' or 'none', got {scaling!r}")
        if covariance_type not in COVARIANCE_TYPES:
            raise ValueError(f"covariance_type must be one of {COVARIANCE_TYPES}, got "
                             f"{covariance_type!r}")
        if covariance_type in LOW_RANK_TYPES:
            if n_factors is None:
                raise ValueError(f"covariance_type={covariance_type!r} needs n_factors (the "
                                 "rank of each component's covariance), e.g. n_factors=5")
            if isinstance(n_factors, str) and n_factors != "auto":
                raise ValueError(f"n_factors must be 'auto' or an integer >= 1, got "
                                 f"{n_factors!r}")
            if n_factors != "auto":
                n_factors = check_integer("n_factors", n_factors, 1)
        elif n_factors is not None:
            raise ValueError(f"n_factors is for covariance_type 'ppca' or 'factor', not "
                             f"{covariance_type!r}")
        self.n_factors = n_factors
        self.timing_temperature = check_auto_or_number("timing_temperature",
                                                       timing_temperature, positive=True)
        self.reg_covar = check_auto_or_number("reg_covar", reg_covar)
        self.obs_noise = check_auto_or_number("obs_noise", obs_noise)
        self.coupling_shrinkage = check_auto_or_number("coupling_shrinkage", coupling_shrinkage,
                                                  upper=1.0)
        self.covariance_type = covariance_type
        ridge = check_number("ridge", ridge, 0.0)
        self.scaling = scaling
        self.n_init = check_integer("n_init", n_init, 1)
        self.max_iter = check_integer("max_iter", max_iter, 1)
        self.tol = check_number("tol", tol, 0.0)
        self.random_state = check_seed("random_state", random_state)
        self.ridge = float(ridge)
        self.init = (weights_init, means_init, covariances_init)
        self.basis_module = RBFBasis(check_integer("n_basis", n_basis, 1), width=basis_width)
        self.dof_names: list[str] = []
        self.observed: list[int] = []
        self.converged_ = False
        self.n_iter_ = 0
        self.lower_bound_ = float("-inf")
        self.reg_covar_ = None
        self.coupling_shrinkage_ = None
        self.selection_ = None
        self.noise_scale_ = 1.0
        self.band_noise_scale_ = None
        self.variance_scale_ = 1.0
        self.timing_reg_scale_ = 1.0
        self.timing_noise_scale_ = 1.0
        self.timing_temperature_ = 1.0
        self.preset_ = None
        for b in BUFFERS:
            self.register_buffer(b, torch.empty(0, dtype=dtype))
        self.basis_module.to(dtype)
        self.register_load_state_dict_pre_hook(_state_dict_pre_hook)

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

    def _apply(self, fn, *args, **kwargs):
        """``nn.Module``'s conversion (``.to``, ``.half()``, ...), refused before any buffer
        changes when it would give a floating type other than float32 / float64, or move
        the values to the meta device (which keeps shapes only)."""
        probe = fn(torch.zeros((), dtype=self.dtype))
        if probe.device.type == "meta":
            raise TypeError("InteractionProMP holds its fitted values in its tensors; the "
                            "meta device holds none (to('meta') would discard them): keep "
                            "the model on 'cpu' or 'cuda'")
        if (probe.is_floating_point() or probe.is_complex()) and \
                probe.dtype not in (torch.float32, torch.float64):
            raise TypeError(f"InteractionProMP holds float64 or float32 (Cholesky "
                            f"factorizations need them); {probe.dtype} was asked for")
        return super()._apply(fn, *args, **kwargs)

    @property
    def dtype(self) -> torch.dtype:
        """The floating type of the buffers and results (constructor ``dtype``, or the
        type of the last ``.to(dtype)``): ``torch.float64`` or ``torch.float32``."""
        return self.basis_module.centers.dtype

    @property
    def device(self) -> torch.device:
        """The device the buffers live on (CPU until ``.to(device)``); inputs are moved
        there and results are returned there."""
        return self.basis_module.centers.device

    def extra_repr(self) -> str:
        """The line ``nn.Module`` prints inside ``InteractionProMP(...)`` for nested
        modules: K, N and, once fitted, D and the observed DoFs."""
        s = f"n_components={self.n_components}, n_basis={self.n_basis}"
        if self.dof_names:
            s += f", D={self.n_dofs}, observed={[self.dof_names[i] for i in self.observed]}"
        return s

    def __repr__(self) -> str:
        head = (f"InteractionProMP(n_components={self.n_components}, n_basis={self.n_basis}, "
                f"covariance_type={self.covariance_type!r}")
        if self.means_.numel() == 0:
            return head + ", not fitted)"
        names = self.dof_names
        obs = [names[i] for i in self.observed]
        inf = [names[i] for i in self.inferred]
        status = (f"converged in {self.n_iter_} EM iterations" if self.converged_ else
                  f"NOT converged after {self.n_iter_} EM iterations")
        band = getattr(self, "band_noise_scale_", None)
        noise = (f"noise {self.noise_scale_:.3g}x the residual variance"
                 + (f" (bands {band:.3g}x)" if band is not None else "")
                 if self.obs_noise == "auto" else f"obs_noise={self.obs_noise!r}")
        return (f"{head},\n  D={self.n_dofs} DoFs: observed {obs}, inferred {inf},\n"
                f"  weights {[round(w, 3) for w in self.weights_.tolist()]}, "
                f"reg_covar_={self.reg_covar_}, coupling_shrinkage_={self.coupling_shrinkage_},"
                f"\n  {noise}, variance_scale_="
                f"{self.variance_scale_:.3g}, timing_temperature_={self.timing_temperature_:.3g}"
                f"{f', pooled prior {self.pooling_strength():g} demos' if self.n_components > 1 else ''}"
                f"\n  fitted: {status}, lower bound {self.lower_bound_:.4g})")

    # ------------------------------------------------------------------ basis / weights
    def basis(self, phase) -> torch.Tensor:
        """Basis values ``psi(z)`` (eq. 1) at the given phases.

        Weight vectors are DoF-major (eq. 8): DoF d's weights are entries
        ``d*N .. (d+1)*N - 1``.

        Args:
            phase: phases in [0, 1], a scalar or ``(..., T)`` (tensor, array or list).

        Returns:
            ``(..., T, N)`` basis values (``(N,)`` for a scalar phase), in the model's
            dtype and on its device.
        """
        z = as_phase(phase, self.dtype, self.device)
        psi = self.basis_module(z)
        return psi[0] if np.ndim(phase) == 0 else psi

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
                      self.obs_noise_, self.velocity_noise_, float(self.duration_), res,
                      float(self.variance_scale_))

    # ------------------------------------------------------------------ files
    def get_params(self, deep: bool = True) -> dict:
        """Constructor arguments (scikit-learn's ``get_params``), JSON-serializable except
        the ``*_init`` arrays (omitted).

        Args:
            deep: accepted for scikit-learn compatibility; there are no nested estimators,
                so it changes nothing.

        Returns:
            dict of constructor argument name -> value.
        """
        return {"n_components": self.n_components, "n_basis": self.n_basis,
                "reg_covar": self.reg_covar, "obs_noise": self.obs_noise,
                "scaling": self.scaling, "n_init": self.n_init, "max_iter": self.max_iter,
                "tol": self.tol, "random_state": self.random_state, "ridge": self.ridge,
                "basis_width": self.basis_module.width, "covariance_type": self.covariance_type,
                "coupling_shrinkage": self.coupling_shrinkage, "n_factors": self.n_factors,
                "timing_temperature": self.timing_temperature}

    def save(self, path) -> None:
        """Write tensors, a SHA-256 checksum and JSON metadata (no pickled objects),
        atomically; see :mod:`torchpromp.model.serialization`.

        Args:
            path: the file (its folder is created if needed).

        Raises:
            RuntimeError: the model is not fitted (nothing to save; an existing file at
                ``path`` is left as it is).
        """
        self.check_fitted()
        save_model(self, path)

    def get_extra_state(self) -> torch.Tensor:
        """The metadata (configuration, DoFs, scalar fitted attributes) that ``state_dict()``
        carries next to the buffers, as a uint8 tensor of JSON bytes; with it,
        ``InteractionProMP(n_components=K, n_basis=N).load_state_dict(sd)`` restores a
        fitted model (the state is checked as by :meth:`load`)."""
        return metadata_tensor(self)

    def set_extra_state(self, state) -> None:
        """Restore the metadata of :meth:`get_extra_state` (called by ``load_state_dict``).

        Args:
            state: the uint8 tensor of JSON bytes that :meth:`get_extra_state` returned.

        Raises:
            ValueError: a field is missing or inconsistent (the message names it).
        """
        def fail(field, why):
            raise ValueError(f"InteractionProMP.load_state_dict: field {field!r}: {why}")

        restore_metadata(fail, self, metadata_from_tensor(fail, state))

    @classmethod
    def load(cls, path, map_location="cpu") -> InteractionProMP:
        """Read a file written by :meth:`save` (``torch.load(weights_only=True)``), verify
        its checksum and the consistency of every field; a damaged or foreign file raises
        ``ValueError`` naming the file and the field, and executes nothing.

        Args:
            path: the file written by :meth:`save`.
            map_location: where to put the tensors (``torch.load``'s ``map_location``);
                default ``"cpu"``.

        Returns:
            the fitted :class:`InteractionProMP`.
        """
        return load_model(cls, path, map_location)


def _state_dict_pre_hook(module, state_dict, prefix, local_metadata, strict, missing_keys,
                         unexpected_keys, error_msgs) -> None:
    prepare_state_dict_load(module, state_dict, prefix)
