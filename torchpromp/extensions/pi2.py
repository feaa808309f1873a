"""PI^2 over the robot's ProMP weights, with an obstacle cost (Sect. 5.2, Fig. 18d-f, 19).

:func:`pi2_optimize` is Policy Improvement with Path Integrals (Theodorou, Buchli and
Schaal, JMLR 2010) in its episodic form, with one cost per rollout (as the cost here is a
function of the whole trajectory; the same form is analysed as PI^BB by Stulp and Sigaud,
ICML 2012). Each iteration:

1. draws ``n_samples`` exploration offsets ``eps_s ~ N(0, (noise_scale * decay^i)^2 Sigma)``
   (``Sigma`` the exploration covariance, e.g. the ProMP's prior or posterior weight
   covariance, so exploration stays in the directions the demonstrations vary in);
2. evaluates the costs ``S_s = cost(theta + eps_s)`` (one batched call);
3. weights them by the exponentiated normalized costs
   ``P_s = softmax_s(-(S_s - min S) / (temperature * (max S - min S)))`` (the probability
   of a path under the path-integral formulation; ``temperature = 1 / h`` with ``h = 10``
   the customary eliteness);
4. updates ``theta <- theta + sum_s P_s eps_s``.

:class:`CircularObstacleCost` is the cost of the paper's letter-"a" problem: penetration of
the trajectory into a disc (circle) plus the deviation of the weights from the prior mean.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
import torch

from ..core.linalg import cholesky, solve_lower, symmetrize
from ..core.trajectory import basis_product
from ..data.validation import as_float64, as_float_tensor, check_integer, check_number

__all__ = ["CircularObstacleCost", "PI2Result", "exploration_factor", "path_weights", "pi2_optimize"]


@dataclass
class PI2Result:
    """Outcome of :func:`pi2_optimize`.

    Attributes
    ----------
    mean : torch.Tensor, shape (d,)
        The parameters after the last update.
    costs : torch.Tensor, shape (n_iter + 1,)
        Cost of the (noise-free) parameters before the first update and after each one.
    means : torch.Tensor, shape (n_iter + 1, d)
        The parameters at each of those points.
    sample_costs : torch.Tensor, shape (n_iter, n_samples)
        Costs of the exploration rollouts of every iteration.
    """

    mean: torch.Tensor
    costs: torch.Tensor
    means: torch.Tensor
    sample_costs: torch.Tensor


def _positive_float(name: str, value, upper: float = math.inf) -> float:
    return check_number(name, value, 0.0, upper, lower_open=True)


def _finite(name: str, value, ndim: int) -> torch.Tensor:
    """``value`` as float64 with ``ndim`` dimensions and no NaN/inf (else ValueError)."""
    t = as_float64(value, name)
    if t.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimension(s), got shape {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        idx = (~torch.isfinite(t)).nonzero()[0].tolist()
        raise ValueError(f"{name} must be finite, got {float(t[tuple(idx)])} at index {idx}")
    return t


def path_weights(costs: torch.Tensor, temperature: float) -> torch.Tensor:
    """PI^2 probabilities of rollouts from their costs (exponentiated normalized costs).

    Parameters
    ----------
    costs : torch.Tensor, shape (S,)
        Rollout costs.
    temperature : float
        ``lambda`` in ``exp(-(S - min S) / (lambda (max S - min S)))``; small values
        weight the best rollouts more (``1 / lambda`` is PI^2's eliteness ``h``).

    Returns
    -------
    torch.Tensor, shape (S,)
        Non-negative weights summing to 1 (uniform when all costs are equal).

    Raises
    ------
    ValueError
        Costs that are empty, not 1-D or not finite, or a temperature that is not > 0.
    """
    temperature = _positive_float("path_weights: temperature", temperature)
    if not isinstance(costs, torch.Tensor):
        costs = as_float_tensor(costs, "path_weights: costs")
    if costs.ndim != 1 or costs.numel() == 0:
        raise ValueError(f"path_weights: costs must be a non-empty (S,) vector, got shape "
                         f"{tuple(costs.shape)}")
    if not bool(torch.isfinite(costs).all()):
        raise ValueError(f"path_weights: costs must be finite, got {costs.tolist()}")
    span = costs.max() - costs.min()
    if not bool(span > 0):
        return torch.full_like(costs, 1.0 / costs.numel())
    return torch.softmax(-(costs - costs.min()) / (temperature * span), dim=0)


def exploration_factor(cov: torch.Tensor) -> torch.Tensor:
    """A factor ``L`` with ``L L^T = cov`` for drawing the exploration offsets.

    The Cholesky factor where ``cov`` is positive definite; otherwise, for a positive
    semidefinite ``cov`` (e.g. a posterior covariance that observations made singular), the
    symmetric square root ``U diag(sqrt(max(lambda, 0)))``: PI^2 then explores only the
    directions with variance.

    Args:
        cov: ``(d, d)`` finite exploration covariance.

    Returns:
        ``(d, d)`` factor.

    Raises:
        ValueError: ``cov`` is zero (nothing to explore) or has a clearly negative
            eigenvalue (not a covariance).
    """
    S = symmetrize(cov)
    L, info = torch.linalg.cholesky_ex(S)
    if int(info) == 0:
        return L
    evals, evecs = torch.linalg.eigh(S)
    top = float(evals.max())
    if top <= 0.0:
        raise ValueError("cov (the exploration covariance) has no positive variance: PI^2 "
                         "explores by sampling from it, so give it variance, e.g. the "
                         "ProMP's weight covariance")
    low = float(evals.min())
    if low < -math.sqrt(torch.finfo(S.dtype).eps) * top:
        raise ValueError(f"cov (the exploration covariance) is not positive semidefinite: "
                         f"smallest eigenvalue {low:.3g} (largest {top:.3g})")
    return evecs * evals.clamp_min(0.0).sqrt()


def pi2_optimize(mean, cov, cost_fn, n_iter: int = 20, n_samples: int = 20,
                 noise_scale: float = 1.0, temperature: float = 0.1, decay: float = 1.0,
                 generator: torch.Generator | None = None) -> PI2Result:
    """Minimize ``cost_fn`` over parameters with episodic PI^2 (see the module docstring).

    Parameters
    ----------
    mean : array-like, shape (d,)
        Initial parameters (e.g. the robot's prior or posterior ProMP weight mean, or the
        weights of a straight line).
    cov : array-like, shape (d, d)
        Exploration covariance (symmetric positive (semi-)definite; factorized by
        Cholesky with jitter where needed), e.g. the ProMP's weight covariance.
    cost_fn : callable
        ``cost_fn(theta (S, d)) -> (S,)`` costs of a batch of parameter vectors.
    n_iter : int
        Number of updates.
    n_samples : int
        Exploration rollouts per update.
    noise_scale : float
        Standard-deviation multiplier of the exploration noise (> 0).
    temperature : float
        See :func:`path_weights` (> 0).
    decay : float
        Per-iteration factor of the exploration standard deviation, in (0, 1].
    generator : torch.Generator, optional
        CPU generator of the exploration noise; the result is a deterministic function of
        its state. Default: a generator seeded with 0 (an int seed is a ``TypeError``:
        pass ``torch.Generator().manual_seed(seed)``).

    Returns
    -------
    PI2Result
        Final parameters, the cost by iteration and the history.

    Raises
    ------
    ValueError
        On mismatched shapes, non-finite inputs, a cost function that does not return
        ``(S,)`` finite costs, or parameters out of range.
    TypeError
        If ``cost_fn`` is not callable, an integer parameter is not an integer or
        ``generator`` is not a ``torch.Generator``.
    """
    if not callable(cost_fn):
        raise TypeError(f"cost_fn must be callable, got {type(cost_fn).__name__}")
    if generator is not None and not isinstance(generator, torch.Generator):
        raise TypeError(f"generator must be a torch.Generator (e.g. torch.Generator()."
                        f"manual_seed(0)) or None, got {type(generator).__name__} {generator!r}")
    n_iter = check_integer("n_iter", n_iter, 1)
    n_samples = check_integer("n_samples", n_samples, 1)
    noise_scale = _positive_float("noise_scale", noise_scale)
    temperature = _positive_float("temperature", temperature)
    decay = _positive_float("decay", decay, upper=1.0)
    # a tensor or array keeps its dtype; Python numbers are float64, the library's default
    theta = (torch.as_tensor(mean) if isinstance(mean, (torch.Tensor, np.ndarray))
             else torch.as_tensor(mean, dtype=torch.float64))
    theta = theta.to(torch.float64) if not theta.is_floating_point() else theta.clone()
    if theta.ndim != 1 or theta.numel() == 0 or not bool(torch.isfinite(theta).all()):
        raise ValueError(f"mean must be a finite, non-empty 1-D vector, got shape "
                         f"{tuple(theta.shape)}" + ("" if theta.ndim != 1 or not theta.numel()
                                                    else " with non-finite entries"))
    d = theta.shape[0]
    cov = torch.as_tensor(cov, dtype=theta.dtype, device=theta.device)
    if cov.shape != (d, d) or not bool(torch.isfinite(cov).all()):
        raise ValueError(f"cov must be a finite ({d}, {d}) matrix, got shape {tuple(cov.shape)}"
                         + ("" if cov.shape != (d, d) else " with non-finite entries"))
    L = exploration_factor(cov)
    if generator is None:
        generator = torch.Generator().manual_seed(0)

    def evaluate(x):
        c = torch.as_tensor(cost_fn(x))
        if c.shape != (x.shape[0],) or not bool(torch.isfinite(c).all()):
            raise ValueError(f"cost_fn must return ({x.shape[0]},) finite costs, got shape "
                             f"{tuple(c.shape)}" + ("" if c.shape != (x.shape[0],) else
                                                   " with non-finite entries"))
        return c.to(theta.dtype)

    costs, means, sample_costs = [evaluate(theta[None])[0]], [theta.clone()], []
    for it in range(n_iter):
        z = torch.randn(n_samples, d, generator=generator, dtype=torch.float64)
        eps = (noise_scale * decay ** it) * (z.to(theta.dtype).to(theta.device) @ L.T)
        S = evaluate(theta[None] + eps)
        theta = theta + path_weights(S, temperature) @ eps
        sample_costs.append(S)
        costs.append(evaluate(theta[None])[0])
        means.append(theta.clone())
    return PI2Result(theta, torch.stack(costs), torch.stack(means), torch.stack(sample_costs))


class CircularObstacleCost:
    """Collision with a circular obstacle plus deviation from a reference (Sect. 5.2).

    For robot weights ``w`` (DoF-major, R DoFs x N basis functions, eq. 8) the path is
    ``p_t = fixed_t`` with the coordinates ``robot_dims`` replaced by ``psi(z_t)^T w_r``
    (e.g. letter "a": ``x_t`` from the observed agent, ``y_t`` from the robot), and

    ``cost(w) = collision_weight * sum_t max(0, 1 - |p_t - c| / r) / T
    + deviation_weight * dev(w)``,

    i.e. the mean penetration depth into the disc as a fraction of its radius (0 when the
    path stays outside, 1 for a path through the centre), and
    ``dev(w) = (w - mu)^T Sigma^{-1} (w - mu)`` (``deviation="mahalanobis"``: the squared
    Mahalanobis distance to the prior, by Cholesky solves) or ``|w - mu|^2``
    (``"euclidean"``, in squared data units per weight).

    Parameters
    ----------
    center : array-like, shape (P,)
        Centre of the obstacle in the coordinates of the path (finite, P >= 1).
    radius : float
        Radius (> 0; a negative or zero radius is a ``ValueError``).
    basis : torch.Tensor, shape (T, N)
        Basis values ``psi(z_t)`` at the T phases of the path.
    fixed : torch.Tensor, shape (T, P), optional
        The path's coordinates that the robot does not control; default none (P = R).
    robot_dims : int or list of int, optional
        Which of the P coordinates the R robot DoFs fill; default ``range(R)`` with R the
        number of coordinates not given by ``fixed`` (R = P when ``fixed`` is None).
    reference_mean : torch.Tensor, shape (R*N,), optional
        ``mu``, the prior mean; None drops the deviation term.
    reference_cov : torch.Tensor, shape (R*N, R*N), optional
        ``Sigma``, the prior covariance (needed for ``"mahalanobis"``; only together with
        ``reference_mean``). ``basis``, ``fixed``, ``center`` and ``reference_mean`` must
        be finite (NaN/inf are a ``ValueError``).
    deviation : {"mahalanobis", "euclidean"}
        The deviation measure.
    collision_weight, deviation_weight : float
        Non-negative weights of the two terms.
    """

    def __init__(self, center, radius, basis, fixed=None, robot_dims=None,
                 reference_mean=None, reference_cov=None, deviation: str = "mahalanobis",
                 collision_weight: float = 1.0, deviation_weight: float = 1.0):
        radius = check_number("obstacle radius", radius, 0.0, lower_open=True)
        if deviation not in ("mahalanobis", "euclidean"):
            raise ValueError(f"deviation must be 'mahalanobis' or 'euclidean', got "
                             f"{deviation!r}")
        collision_weight = check_number("collision_weight", collision_weight, 0.0)
        deviation_weight = check_number("deviation_weight", deviation_weight, 0.0)
        self.basis = _finite("basis", basis, 2)
        T = self.basis.shape[0]
        self.center = _finite("center", as_float64(center, "center").reshape(-1), 1)
        P = self.center.numel()
        if P == 0:
            raise ValueError("center must have at least one coordinate")
        self.fixed = None if fixed is None else _finite("fixed", fixed, 2)
        if self.fixed is not None and self.fixed.shape != (T, P):
            raise ValueError(f"fixed must be (T, P) = ({T}, {P}), got "
                             f"{tuple(self.fixed.shape)}")
        if robot_dims is None:
            robot_dims = list(range(P)) if self.fixed is None else [P - 1]
        elif isinstance(robot_dims, numbers.Integral):
            robot_dims = [robot_dims]
        self.robot_dims = [check_integer("robot_dims", r) for r in robot_dims]
        if (not self.robot_dims or len(set(self.robot_dims)) != len(self.robot_dims)
                or any(not 0 <= r < P for r in self.robot_dims)):
            raise ValueError(f"robot_dims must be distinct indices in [0, {P}), got {robot_dims}")
        if self.fixed is None and len(self.robot_dims) != P:
            raise ValueError("without fixed coordinates the robot must fill all "
                             f"{P} coordinates of the obstacle's centre")
        self.radius = float(radius)
        self.deviation = deviation
        self.collision_weight = float(collision_weight)
        self.deviation_weight = float(deviation_weight)
        self.n_weights = len(self.robot_dims) * self.basis.shape[1]
        self.reference_mean = None
        if reference_mean is None and reference_cov is not None:
            raise ValueError("reference_cov is given without reference_mean: the deviation "
                             "term needs both (pass reference_mean, the prior mean)")
        if reference_mean is not None:
            self.reference_mean = _finite("reference_mean", reference_mean, 1)
            if self.reference_mean.shape != (self.n_weights,):
                raise ValueError(f"reference_mean must be ({self.n_weights},), got "
                                 f"{tuple(self.reference_mean.shape)}")
            if deviation == "mahalanobis":
                if reference_cov is None:
                    raise ValueError("deviation='mahalanobis' needs reference_cov")
                S = torch.as_tensor(reference_cov, dtype=torch.float64)
                if S.shape != (self.n_weights, self.n_weights):
                    raise ValueError(f"reference_cov must be ({self.n_weights}, "
                                     f"{self.n_weights}), got {tuple(S.shape)}")
                self._chol = cholesky(symmetrize(S), what="reference covariance")

    def path(self, weights) -> torch.Tensor:
        """The path of robot weights: ``(..., R*N)`` -> ``(..., T, P)``."""
        w = torch.as_tensor(weights, dtype=torch.float64)
        if w.shape[-1] != self.n_weights:
            raise ValueError(f"weights must end in {self.n_weights} entries "
                             f"(R={len(self.robot_dims)} DoFs x N={self.basis.shape[1]}), got "
                             f"{tuple(w.shape)}")
        robot = basis_product(self.basis, w.reshape(*w.shape[:-1], len(self.robot_dims), -1))
        if self.fixed is None:
            return robot[..., torch.argsort(torch.tensor(self.robot_dims))]
        p = self.fixed.expand(*robot.shape[:-1], self.fixed.shape[-1]).clone()
        p[..., self.robot_dims] = robot
        return p

    def terms(self, weights) -> dict:
        """The unweighted terms ``{"collision": (...,), "deviation": (...,)}``."""
        w = torch.as_tensor(weights, dtype=torch.float64)
        dist = (self.path(w) - self.center).norm(dim=-1)
        collision = (1.0 - dist / self.radius).clamp_min(0).mean(-1)
        if self.reference_mean is None:
            return {"collision": collision, "deviation": torch.zeros_like(collision)}
        diff = w - self.reference_mean
        if self.deviation == "euclidean":
            dev = diff.pow(2).sum(-1)
        else:
            L = self._chol.expand(*diff.shape[:-1], *self._chol.shape)
            dev = solve_lower(L, diff.unsqueeze(-1)).squeeze(-1).pow(2).sum(-1)
        return {"collision": collision, "deviation": dev}

    def __call__(self, weights) -> torch.Tensor:
        """Total cost ``(...,)`` of robot weights ``(..., R*N)``."""
        t = self.terms(weights)
        return self.collision_weight * t["collision"] + self.deviation_weight * t["deviation"]
