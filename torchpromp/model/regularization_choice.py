"""How much regularization a fit uses: the ``"auto"`` choice by held-out selection
(:mod:`.selection`), the analytic Ledoit-Wolf / OAS shrinkage
(:mod:`torchpromp.core.analytic_shrinkage`), presets for batched cross-validation, and the
covariance structure of the M-step (eq. 15 with shrinkage or a low-rank form).

:class:`RegularizationMixin` holds these methods of :class:`~torchpromp.InteractionProMP`;
it needs the model's buffers, constructor arguments and :class:`.fitting.FittingMixin`.
"""

from __future__ import annotations

import contextlib
import logging
from typing import TYPE_CHECKING

import torch

from ..core.analytic_shrinkage import SHRINKAGE_METHODS, AnalyticShrinkage, shrinkage_intensity
from ..core.em_result import final_log_resp
from ..core.factor import LOW_RANK_TYPES, PROVISIONAL_FACTORS, LowRankStructure, factor_grid
from ..core.mixture import coupling_factor, estimate_gaussian_parameters
from ..core.regularization import scale_regularizers
from ..data.demonstrations import Demonstrations
from .fitting import ANALYTIC_FLOOR, POOLING_DEMOS
from .selection import NOISE_GRID, REG_GRID, SCALE_GRID, select_regularization

if TYPE_CHECKING:
    from .interaction import InteractionProMP

__all__ = ["RegularizationMixin", "log_choice", "repeated_choice"]

logger = logging.getLogger(__name__)

#: while > 0 (:func:`repeated_choice`), the choice is logged at DEBUG only
_REPEATED = {"depth": 0}


@contextlib.contextmanager
def repeated_choice():
    """Within this block the held-out choice is logged at DEBUG only: for fits that repeat
    one whose choice was already logged (``train.py``'s leave-one-out score refits the same
    demos with the same settings to choose once for all its folds)."""
    _REPEATED["depth"] += 1
    try:
        yield
    finally:
        _REPEATED["depth"] -= 1


class RegularizationMixin:
    """The regularization-choice methods of :class:`~torchpromp.InteractionProMP`."""

    def analytic_shrinkage(self, demos: Demonstrations, W: torch.Tensor, sums: torch.Tensor,
                           shift: torch.Tensor, spread: float):
        """``reg_covar="ledoit_wolf"`` / ``"oas"``: each component's covariance is
        ``(1 - rho_k) S_k + rho_k T_k`` (:mod:`torchpromp.core.analytic_shrinkage`, per-DoF
        diagonal target) plus ``ANALYTIC_FLOOR``; ``rho_k`` comes from the
        responsibilities of a provisional fit (``reg_covar`` ``PROVISIONAL_REG``) and is
        stored in ``shrinkage_`` (K,). With ``obs_noise="auto"`` the noise multiple is then
        chosen by the held-out selection with these covariances fixed.

        Args:
            demos: the M training demos.
            W: ``(M, D*N)`` their weights.
            sums: ``(3, 4*D + D*N)`` moment sums (:meth:`data_sums`).
            shift: ``(4*D + D*N,)``.
            spread: std of the log demo durations.

        Returns:
            ``(regularizers, M-step structure, EM start (weights, means, covariances))``:
            EM starts from the provisional fit so that component k keeps ``rho_k``.
        """
        if self.covariance_type != "full" or self.coupling_shrinkage != "auto":
            raise ValueError(f"reg_covar={self.reg_covar!r} shrinks toward a per-DoF diagonal "
                             "target itself: use covariance_type='full' and "
                             "coupling_shrinkage='auto' with it")
        self.reg_covar_ = None                          # the provisional fit: PROVISIONAL_REG
        regs = self.regularizers(sums, shift)
        res = self.fit_em(W, regs, None, None)
        ones = torch.ones(1, W.shape[0], dtype=W.dtype, device=W.device)
        resp = final_log_resp(res, W[None], ones)[0].exp()                  # (M, K)
        rho = shrinkage_intensity(W, resp.T, self.n_basis, self.reg_covar)
        structure = AnalyticShrinkage(rho, self.n_basis)
        self.shrinkage_ = [float(r) for r in rho]
        self.reg_covar_, self.coupling_shrinkage_ = ANALYTIC_FLOOR, 0.0
        if self.obs_noise == "auto" and self.preset_ is None:
            self.set_em_result(res, regs, demos.durations.mean(), warn=False,
                               duration_log_std=spread)
            unit = scale_regularizers(sums.to(self.dtype), shift, self.n_basis, 1.0, 1.0,
                                      "dof")
            gen = torch.Generator().manual_seed(0 if self.random_state is None
                                                else int(self.random_state))
            self.selection_ = select_regularization(
                self.layout(), demos, W, resp, unit.reg, unit.residual_var, gen,
                fixed={"reg": ANALYTIC_FLOOR, "shrinkage": 0.0, "scale": 1.0},
                structures={0: structure})
            self.noise_scale_ = self.selection_.noise
        regs = self.regularizers(sums, shift)
        nk, means, covs = estimate_gaussian_parameters(W[None], resp[None], ones,
                                                       regs.reg[None], shrink=structure)
        return regs, structure, (nk[0] / nk[0].sum(), means[0], covs[0])

    def pooling_strength(self) -> float:
        """Strength (pseudo-demos) of the pooled-covariance prior given to the fitted
        mixture after EM (:func:`torchpromp.core.em_result.pooled_result`): with
        ``reg_covar="auto"`` and a full or ``"diag"`` covariance, ``pooling_`` as the
        held-out selection chose it (``POOLING_DEMOS`` or 0;
        :func:`~torchpromp.model.selection.choose_pooling`), ``POOLING_DEMOS`` before a
        choice; else 0 (a numeric ``reg_covar`` keeps scikit-learn's M-step; low-rank types
        keep their structure)."""
        if self.reg_covar != "auto" or self.covariance_type in LOW_RANK_TYPES:
            return 0.0
        chosen = getattr(self, "pooling_", None)
        return float(POOLING_DEMOS if chosen is None else chosen)

    def needs_selection(self) -> bool:
        """Whether :meth:`fit` chooses regularization from the data (an ``"auto"`` that is
        not preset with :meth:`preset_selection`)."""
        return self.preset_ is None and (self.reg_covar == "auto" or self.obs_noise == "auto"
                                         or self.n_factors == "auto")

    def selected_values(self) -> tuple:
        """``(reg_covar_, coupling_shrinkage_, noise scale, n_factors_, variance_scale_,
        pooling_, band_noise_scale_)`` of the last fit."""
        return (self.reg_covar_, self.coupling_shrinkage_, self.noise_scale_, self.n_factors_,
                self.variance_scale_, getattr(self, "pooling_", None),
                getattr(self, "band_noise_scale_", None))

    def timing_scales(self) -> tuple:
        """``(timing_reg_scale_, timing_noise_scale_, timing_temperature_)`` of the last fit:
        the timing model's ``reg`` and noise relative to the model's own (see
        :func:`~torchpromp.model.phase_estimation.timing_parameters`) and the likelihood
        temperature of its timing posterior
        (:mod:`~torchpromp.model.timing_calibration`).

        Returns:
            ``(float, float, float)``; ``(1, 1, 1)`` is the model's own likelihood.
        """
        return (self.timing_reg_scale_, self.timing_noise_scale_, self.timing_temperature_)

    def preset_selection(self, values, timing=None) -> InteractionProMP:
        """Use ``values`` (:meth:`selected_values` of another fit) and ``timing`` (its
        :meth:`timing_scales`, default ``(1, 1, 1)``: the model's own likelihood; a
        temperature left out is 1) instead of choosing the ``"auto"`` regularization and
        timing model in the next fits (batched cross-validation chooses once on all
        demos); None restores the choice per fit.

        Args:
            values: the up to 7 values of :meth:`selected_values` (``(reg_covar_,
                coupling_shrinkage_, noise scale, n_factors_, variance_scale_, pooling_,
                band_noise_scale_)``; missing trailing entries are None), or None to choose
                again in every fit.
            timing: up to 3 numbers of :meth:`timing_scales` (``(timing_reg_scale_,
                timing_noise_scale_, timing_temperature_)``; missing ones are 1), or None
                for ``(1, 1, 1)``.

        Returns:
            ``self``.
        """
        self.preset_ = None if values is None else tuple(values) + (None,) * (7 - len(values))
        timing = (1.0, 1.0) if timing is None else tuple(map(float, timing))
        self.preset_timing_ = timing + (1.0,) * (3 - len(timing))
        if self.preset_ is not None:
            (self.reg_covar_, self.coupling_shrinkage_, self.noise_scale_,
             self.n_factors_, scale, self.pooling_, self.band_noise_scale_) = self.preset_
            self.variance_scale_ = 1.0 if scale is None else float(scale)
            (self.timing_reg_scale_, self.timing_noise_scale_,
             self.timing_temperature_) = self.preset_timing_
        return self

    def select_regularization(self, demos: Demonstrations, W: torch.Tensor,
                              resp: torch.Tensor, sums: torch.Tensor, shift: torch.Tensor):
        """Choose the ``"auto"`` values by k-fold held-out predictive likelihood and store
        them in ``reg_covar_``, ``coupling_shrinkage_`` and the noise scale.

        Args:
            demos: the M training demos.
            W: ``(M, D*N)`` their weights.
            resp: ``(M, K)`` responsibilities of a provisional fit.
            sums: ``(3, 4*D + D*N)`` moment sums (:meth:`data_sums`).
            shift: ``(4*D + D*N,)``.

        Returns:
            the :class:`~torchpromp.model.selection.Selection`.
        """
        # the even regularizer: the choice is that of the amount per DoF; its profile along
        # the movement is applied to the fitted covariances after EM (Regularizers.band_reg)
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
        if self.obs_noise != "auto" or self.reg_covar != "auto":
            fixed["scale"] = 1.0                  # a numeric value keeps its meaning
        gen = torch.Generator().manual_seed(0 if self.random_state is None
                                            else int(self.random_state))
        structures = None
        if self.covariance_type in LOW_RANK_TYPES:
            ranks = factor_grid(W.shape[-1], W.shape[0]) if self.n_factors == "auto" \
                else [self.n_factors]
            structures = {q: LowRankStructure(self.covariance_type, q) for q in ranks}
        pool = float(POOLING_DEMOS) if self.reg_covar == "auto" and \
            self.covariance_type not in LOW_RANK_TYPES else 0.0
        sel = select_regularization(self.layout(), demos, W, resp, unit.reg,
                                    unit.residual_var, gen, fixed=fixed, structures=structures,
                                    pooling=pool)
        self.pooling_ = sel.pooling
        self.reg_covar_, self.coupling_shrinkage_ = sel.reg, sel.shrinkage
        self.noise_scale_, self.variance_scale_ = sel.noise, sel.variance_scale
        self.band_noise_scale_ = sel.band_noise
        if sel.timing_reg is not None:
            self.timing_reg_scale_ = sel.timing_reg / sel.reg
            self.timing_noise_scale_ = sel.timing_noise / sel.noise
        if sel.n_factors is not None:
            self.n_factors_ = sel.n_factors
        log_choice(sel, fixed)
        return sel

    def profiled_dofs(self) -> list | None:
        """The DoFs whose regularizer follows
        :func:`~torchpromp.core.regularization.weight_profile`: the inferred ones with
        ``reg_covar="auto"`` and a ``"full"`` or ``"diag"`` covariance, else None (a number,
        the analytic shrinkage and the low-rank types keep an even fraction of each DoF's
        weight variance)."""
        if self.reg_covar != "auto" or self.covariance_type in LOW_RANK_TYPES:
            return None
        return [d for d in range(len(self.dof_names)) if d not in self.observed]

    def shrinkage_factor(self, provisional: bool = False):
        """The covariance structure of the M-step: the elementwise cross-DoF factor
        ``(D*N, D*N)`` (``"diag"``, or a coupling shrinkage), a
        :class:`~torchpromp.core.factor.LowRankStructure` (``"ppca"``, ``"factor"``), the
        :class:`~torchpromp.core.analytic_shrinkage.AnalyticShrinkage` of ``shrinkage_``
        (``reg_covar="ledoit_wolf"`` / ``"oas"``; ``provisional``: None, before its
        intensities are known), or None (full).

        Args:
            provisional: for an analytic ``reg_covar``: return the structure of the
                provisional fit (no analytic shrinkage yet) instead of raising when
                ``shrinkage_`` is unknown; default False.

        Returns:
            the structure (or None), as above. As a side effect, ``coupling_shrinkage_``
            (and, for low-rank types, a missing ``n_factors_``) is set to the value used.

        Raises:
            ValueError: for an analytic ``reg_covar`` whose intensities no :meth:`fit` has
                computed (fitting paths that bypass :meth:`fit` do not support it).
        """
        if self.reg_covar in SHRINKAGE_METHODS and not provisional:
            if self.shrinkage_ is None:
                raise ValueError(f"reg_covar={self.reg_covar!r} computes its per-component "
                                 "intensities inside fit(); this fitting path (batched "
                                 "subset or multi-process fits) does not support it: use "
                                 "fit(), or reg_covar='auto' or a number")
            return AnalyticShrinkage(torch.tensor(self.shrinkage_, dtype=self.dtype,
                                                  device=self.device), self.n_basis)
        s = self.coupling_shrinkage_
        if s is None:
            s = 1.0 if self.covariance_type == "diag" else (
                self.coupling_shrinkage if self.coupling_shrinkage != "auto" else 0.0)
        self.coupling_shrinkage_ = float(s)
        factor = None if s == 0.0 else coupling_factor(s, self.n_dofs, self.n_basis,
                                                         self.dtype, self.device)
        if self.covariance_type in LOW_RANK_TYPES:
            if self.n_factors_ is None:
                self.n_factors_ = (min(PROVISIONAL_FACTORS, self.n_dofs * self.n_basis - 1)
                                   if self.n_factors == "auto" else self.n_factors)
            return LowRankStructure(self.covariance_type, self.n_factors_, coupling=factor)
        return factor


def log_choice(sel, fixed: dict) -> None:
    """Log the held-out choice: at INFO when a chosen value is at the top of its grid (the
    held-out score may still have been rising there: the data ask for more
    regularization, noise or band width than the grid offers), naming it; else at DEBUG.

    Args:
        sel: the :class:`~torchpromp.model.selection.Selection`.
        fixed: the values the user fixed (not chosen, never reported at an edge).
    """
    top = [name for name, key, value, grid in (
        ("reg_covar", "reg", sel.reg, REG_GRID), ("obs_noise", "noise", sel.noise, NOISE_GRID),
        ("variance_scale", "scale", sel.variance_scale, SCALE_GRID),
        ("the bands' noise", "noise", getattr(sel, "band_noise", None), NOISE_GRID))
        if key not in fixed and value is not None and value >= max(grid)]
    logger.log(logging.INFO if top and not _REPEATED["depth"] else logging.DEBUG,
               "regularization chosen by held-out likelihood: reg_covar_=%g, "
               "coupling_shrinkage_=%g, noise %g x the demos' residual variance, "
               "variance_scale_=%g%s%s%s", sel.reg, sel.shrinkage, sel.noise, sel.variance_scale,
               "" if getattr(sel, "band_noise", None) is None
               else f", the bands' noise {sel.band_noise:g} x (on the pooled covariances)",
               f" (at the top of its grid: {', '.join(top)})" if top else "",
               "" if getattr(sel, "pooling", None) is None
               else f", pooled prior of {sel.pooling:g} demos")
    if "shrinkage" not in fixed and sel.shrinkage >= 1.0 and not _REPEATED["depth"]:
        logger.warning(
            "coupling_shrinkage_=1 chosen: the held-out demos showed no gain from the "
            "coupling between DoFs, so within each component the inferred DoFs' prediction "
            "is the component's mean; the observed DoFs only recognize the component. Right "
            "where the inferred DoFs do not depend on the observed ones; with few demos per "
            "task a real coupling can look like noise: record more, or give "
            "coupling_shrinkage=0.5 and compare on held-out recordings")
