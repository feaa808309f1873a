"""The layout of a fitted model: its DoFs, basis and default noise, shared with posteriors.

A :class:`Layout` is all a :class:`~torchpromp.model.posterior.Posterior` or an
:class:`~torchpromp.model.online.OnlineConditioner` needs of the model: which DoF is
which, how phases become basis rows, and the default observation noise. It holds no
reference to the model itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..core.basis import RBFBasis, check_phase
from ..core.cache_keys import may_cache, version
from ..core.observation_inputs import as_tensor, check_has_values, phase_in_range
from ..core.observations import Observations, build_observations, entry_dofs
from ..data.demonstrations import resolve_dofs

#: output bases of recent ``phase_out`` tensors (:meth:`Layout.output_basis`), keyed by the
#: tensor's identity and checked against its version counter; bounded
_OUT_BASIS_CACHE: dict = {}
#: resolved DoF lists of recent plain lists/tuples of indices or names (:meth:`Layout.resolve`)
_RESOLVE_CACHE: dict = {}


@dataclass
class Layout:
    """DoFs, basis and noise defaults of a fitted model.

    Attributes:
        basis: the N-function basis (eq. 1).
        dof_names: the D DoF names; weights are DoF-major (eq. 8).
        observed: indices of the observed (human) DoFs.
        obs_noise: ``(D,)`` default position noise variances.
        velocity_noise: ``(D,)`` default velocity noise variances.
        duration: mean demo duration [s] (phase -> time derivatives).
        residual_var: ``(D,)`` variance of the demos about their own fitted trajectories
            (the noise a new observation of a DoF shows; see ``predictive``), or None.
        conditional_scale: ``c >= 1``: conditioned variances are ``min(prior, c *
            posterior)`` (:meth:`conditional_var`; the ``"auto"`` selection's
            ``variance_scale_``), 1 for the plain eq. (19).
    """

    basis: RBFBasis
    dof_names: list
    observed: list
    obs_noise: torch.Tensor
    velocity_noise: torch.Tensor
    duration: float
    residual_var: torch.Tensor | None = None
    conditional_scale: float = 1.0

    @property
    def n_dofs(self) -> int:
        """D."""
        return len(self.dof_names)

    @property
    def n_basis(self) -> int:
        """N."""
        return self.basis.n_basis

    @property
    def inferred(self) -> list[int]:
        """Indices of the DoFs that are not observed."""
        return [d for d in range(self.n_dofs) if d not in self.observed]

    def resolve(self, dofs, default) -> list[int]:
        """DoF indices from names/indices ``dofs``, or ``list(default)`` when None.

        Args:
            dofs: DoF names and/or indices, or None.
            default: the indices to return for ``dofs=None``.

        Returns:
            list of DoF indices.
        """
        if dofs is None:
            return list(default)
        key = None
        if isinstance(dofs, (list, tuple)) and all(type(d) in (int, str) for d in dofs):
            key = (tuple(dofs), tuple(self.dof_names))
            hit = _RESOLVE_CACHE.get(key)
            if hit is not None:
                return list(hit)
        out = resolve_dofs(dofs, self.dof_names)
        if len(out) == 0:
            raise ValueError("observations for no DoF: dofs is empty")
        if key is not None:
            if len(_RESOLVE_CACHE) > 256:
                _RESOLVE_CACHE.clear()
            _RESOLVE_CACHE[key] = tuple(out)
        return out

    def output_basis(self, phase_out, dofs=None, derivative: bool = False):
        """Basis rows at output phases.

        Args:
            phase_out: ``(T,)``, or ``(..., T)`` one row of phases per query.
            dofs: output DoFs (names or indices); default all D.
            derivative: ``psi'(z) / duration`` (velocities) instead of ``psi(z)``.

        Returns:
            ``(dof_list, phi (..., T, N), phase (..., T))``; for a ``phase_out`` tensor
            the basis is cached (the same ``phi`` while neither the tensor, the basis nor
            ``phi`` is modified): treat ``phi`` as read-only.
        """
        dof_list = self.resolve(dofs, range(self.n_dofs))
        c = self.basis.centers
        key = None
        if isinstance(phase_out, torch.Tensor) and not phase_out.requires_grad and may_cache():
            key = (id(phase_out), id(self.basis), bool(derivative),
                   float(self.duration) if derivative else None)
            hit = _OUT_BASIS_CACHE.get(key)
            if hit is not None:
                src, v, cen, cv, conf, z, phi, pv = hit
                if (version(src) == v and self.basis.centers is cen and version(cen) == cv
                        and conf == (self.basis.width, self.basis.normalize)
                        and version(phi) == pv):
                    return dof_list, phi, z
        z = as_tensor(phase_out, c.dtype, c.device, "phase_out")
        if z.ndim == 0:
            z = z[None]
        if not phase_in_range(z):
            if bool(torch.isnan(z).any()):
                raise ValueError("phase_out: contains NaN")
            check_phase(z, "phase_out")
        phi = self.basis.derivative(z) / self.duration if derivative else self.basis(z)
        if key is not None:
            if len(_OUT_BASIS_CACHE) > 16:
                _OUT_BASIS_CACHE.clear()
            _OUT_BASIS_CACHE[key] = (phase_out, version(phase_out), c, version(c),
                                     (self.basis.width, self.basis.normalize), z, phi,
                                     version(phi))
        return dof_list, phi, z

    def recording_var(self, dofs: torch.Tensor, predictive, derivative: bool = False):
        """The variance a new recording adds to the trajectory marginals of ``dofs``.

        Args:
            dofs: ``(Q,)`` long DoF indices.
            predictive: ``True`` (``residual_var`` of those DoFs), ``False`` (0), or
                ``None``: ``True`` for positions when ``residual_var`` is known.
            derivative: whether the marginals are of velocities (no residual variance
                known for them).

        Returns:
            ``(Q,)`` variances, or the float 0.0.
        """
        if predictive is None:
            predictive = self.residual_var is not None and not derivative
        if not predictive:
            return 0.0
        if derivative:
            raise ValueError("predictive=True is the band of a new recorded position: it "
                             "needs derivative=False (velocities have no recording noise "
                             "here; give predictive=False for their band)")
        if self.residual_var is None:
            raise ValueError("predictive=True needs residual_var_, which this model lacks "
                             "(a file of an older version): refit the model")
        return self.residual_var[dofs]

    def conditional_var(self, prior_var, posterior_var):
        """Conditioned marginal variances corrected for the fit's optimism.

        A covariance estimated from few demos is unbiased for the marginal variance, but
        the variance it leaves after conditioning (what the observed DoFs do not explain)
        is biased low: the regression on the observed DoFs was fitted to the same demos
        (the in-sample R^2 exceeds the out-of-sample one). The explained part is therefore
        shrunk: ``min(prior_var, c * posterior_var)``, which is the prior without
        observations and ``c`` times the posterior where they explain most.

        Args:
            prior_var: ``(..., T, Q)`` marginal variances before conditioning.
            posterior_var: ``(..., T, Q)`` after (eq. 19).

        Returns:
            ``(..., T, Q)``; ``posterior_var`` itself when ``conditional_scale == 1``.
        """
        if self.conditional_scale == 1.0:
            return posterior_var
        return torch.minimum(prior_var, float(self.conditional_scale) * posterior_var)

    def observations(self, phase, values, dofs=None, noise=None, velocities=None,
                     velocity_noise=None, duration=None,
                     compress: float | None = None) -> tuple[list[int], Observations]:
        """The entries of ``y*`` (eq. 9) for observations of DoFs ``dofs``.

        Args:
            phase: ``(..., n)``.
            values: ``(..., n, P)``, NaN = missing.
            dofs: the P DoFs; default the observed ones.
            noise: None (the layout's ``obs_noise``), a scalar, ``(P,)``, ``(P, P)`` or
                ``(..., n*P, n*P)`` variance (see
                :func:`torchpromp.core.observations.noise_matrix`).
            velocities: optional ``(..., n, P)``.
            velocity_noise: as ``noise``.
            duration: seconds per unit phase (default the model's).
            compress: None, or a bound on the entries' predicted variances
                (:func:`~torchpromp.core.compression.predicted_var_bound`): long position
                sequences may then be compressed to their sufficient statistics
                (``Observations.log_constant`` is set; see
                :func:`~torchpromp.core.observations.build_observations`).

        Returns:
            ``(dof_list, Observations)``.
        """
        dof_list = self.resolve(dofs, self.observed)
        check_has_values(duration, "duration")
        dur = float(duration) if duration is not None else float(self.duration)
        sel = entry_dofs(dof_list, 1, self.obs_noise.device)
        vel_default = None if velocities is None else self.velocity_noise.index_select(0, sel)
        obs = build_observations(self.basis, phase, dof_list, self.dof_names, values, noise,
                                 self.obs_noise.index_select(0, sel), velocities,
                                 velocity_noise, vel_default, dur, compress)
        return dof_list, obs
