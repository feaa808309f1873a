"""Which timing candidates a stream can stop updating: those whose share of both
posteriors of phase estimation is negligible, and that the evidence is unlikely to bring
back.

The streaming phase estimator (:class:`~torchpromp.model.online_phase.
PhaseEstimatingOnlineConditioner`) keeps one Gaussian per candidate ``c = (alpha, t0)`` and
component k, and each observation updates all of them. As the human moves, the posterior
concentrates on a few of them (on a probe's 6 DoFs, 1 in 10 is within 20 nats of the best
a fifth into the movement, 1 in 40 at 40 %). A pair ``(c, k)`` is dropped when it is more
than ``margin`` nats below the best in both quantities the estimate reads (eq. 16, 18):

* recognition, ``log w_k + log p(c | k) + tau log p(y* | k, c)`` (the speed prior
  normalized over the grid; :func:`~torchpromp.core.phase_prior.recognition_terms`),
  against its largest value over all pairs;
* the timing posterior of its component, ``tau log p(y* | k, c) + log p(alpha | k) +
  log p(t0)``, against that component's largest value, for every component whose
  (tempered) recognition mass is within ``margin`` of the most probable one's;

and every component keeps its :data:`KEEP_PER_COMPONENT` best timings whatever their score,
so that evidence for a component that seemed ruled out (a task switch, a misread start) can
still raise it through them.

Both are read on the tempered scale ``tau log p`` (the likelihood temperature of the
timing, chosen by the fit from held-out demos, :mod:`torchpromp.model.timing_calibration`):
the untempered differences between candidates overstate the evidence, since a recording's
errors about the model are correlated over time, so they swing by far more than the
temperature says the evidence does (recognition itself reads them untempered, where a
dropped pair then holds even less). Each dropped pair holds less than ``e^-margin`` of the
best pair's share of either posterior, so with ``C`` candidates the probabilities and timing
moments move by at most ``C K e^-margin`` relative (``margin`` 30: ~1e-9 on the default
grid) -- unless later observations reverse the tempered evidence by more than ``margin``
nats, which then the kept candidates cannot follow. A dropped pair's log-likelihood reads
``-inf``.
"""

from __future__ import annotations

import math

import torch

from .phase_prior import recognition_terms

__all__ = ["DEFAULT_MARGIN", "KEEP_PER_COMPONENT", "kept_candidates"]

#: nats below the best under which a candidate-component pair is dropped by default
DEFAULT_MARGIN = 30.0
#: timing candidates that every component keeps whatever their score (its best ones)
KEEP_PER_COMPONENT = 16


def kept_candidates(component_log_likelihood: torch.Tensor, log_weights: torch.Tensor,
                    log_prior: torch.Tensor, offset_prior: torch.Tensor, temperature: float,
                    margin: float) -> tuple:
    """The candidate-component pairs that are not negligible.

    Args:
        component_log_likelihood: ``(A, O, K)`` ``log p(y* | k, alpha, t0)`` (-inf for
            pairs dropped before).
        log_weights: ``(K,)`` log mixture weights.
        log_prior: ``(A,)`` or ``(A, K)`` log prior of the speed candidates.
        offset_prior: ``(O,)`` log prior of the offsets.
        temperature: ``tau`` of the timing posterior.
        margin: nats (> 0) below the best under which a pair is dropped.

    Returns:
        ``(keep (A, O, K) bool, relevant (K,) bool)``: a pair with a finite score within
        ``margin`` of the best of either posterior is kept (so at least the best pair is);
        ``relevant``: the components whose timing posterior is kept whole (the others keep
        only their pairs that matter for recognition and their best
        :data:`KEEP_PER_COMPONENT` timings, so their own MAP timing is not known exactly).
    """
    ll = torch.nan_to_num(component_log_likelihood, nan=-math.inf)
    A, O, K = ll.shape
    rec = recognition_terms(temperature * ll, log_prior) + log_weights
    keep = rec >= rec.max() - margin
    lk = torch.logsumexp(rec.reshape(A * O, K), 0)                         # (K,)
    relevant = lk >= lk.max() - margin
    lp = log_prior[:, None].expand(A, K) if log_prior.ndim == 1 else log_prior
    timing = temperature * ll + lp[:, None, :] + offset_prior[None, :, None]
    flat = timing.reshape(A * O, K)
    keep |= (timing >= flat.max(0).values - margin) & relevant
    # every component keeps its best few timings, so that evidence for a component that
    # seemed ruled out (a task switch, a misread start) can still raise it
    best = flat.topk(min(KEEP_PER_COMPONENT, A * O), dim=0).indices        # (n, K)
    keep.view(A * O, K).scatter_(0, best, True)
    return keep & torch.isfinite(ll), relevant
