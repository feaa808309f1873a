"""The Gaussians that streaming phase estimation keeps: one per timing candidate
``c = (alpha, t0)`` and component k, of the observed DoFs' weights, with the
log-likelihood of the observations so far (recursive eq. 5 and 18; used by
:class:`~torchpromp.model.online_phase.PhaseEstimatingOnlineConditioner`).

Two things keep it smaller than ``C x K`` Gaussians:

* a candidate whose start time is still ahead of every observation has read them all at
  phase 0, so the Gaussians of all such candidates are the same: one *rest* Gaussian per
  component stands for them until their movement starts (exact), when a pair gets a copy;
* :meth:`CandidateStates.prune` drops the pairs a caller finds negligible
  (:mod:`torchpromp.core.candidate_pruning`): their log-likelihood reads ``-inf`` from then
  on, and their rows leave the state once at most :data:`COMPACT_SHARE` of them are kept.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from ..core.conditioning import condition_gaussians
from ..core.posterior_update import downdate_, factor_mean, update_factor

__all__ = ["COMPACT_SHARE", "LOOKAHEAD", "SYMMETRIZE_EVERY", "CandidateStates"]

#: the state is compacted to the kept pairs once at most this share of its rows is kept
COMPACT_SHARE = 0.7
#: when a candidate's movement starts, the candidates of this share of the offsets' range
#: ahead of it get their own Gaussians too (the state grows in a few copies, not one per
#: update)
LOOKAHEAD = 0.1
#: the covariances are symmetrized at every this many-th update; in between the downdate
#: keeps them symmetric to rounding (:func:`~torchpromp.core.posterior_update.downdate_`),
#: at about half the cost (the 12 observed DoFs of ``two_agent``: 0.22 -> 0.11 s per update)
SYMMETRIZE_EVERY = 8


class CandidateStates:
    """The per-pair Gaussians of a timing grid (flat pair index ``c * K + k``).

    Args:
        mean: ``(K, PN)`` prior means of the observed DoFs' weights.
        cov: ``(K, PN, PN)`` their prior covariances (the timing model's; copied before
            any change).
    """

    def __init__(self, mean: torch.Tensor, cov: torch.Tensor):
        K, PN = mean.shape
        self.K = K
        self.rest_mean, self.rest_cov = mean, cov
        self.rest_ll = torch.zeros(K, dtype=mean.dtype, device=mean.device)
        self.mean = mean.new_empty(0, 1, PN)                 # one row per started pair
        self.cov = mean.new_empty(0, 1, PN, PN)
        self.active = torch.zeros(0, dtype=torch.long, device=mean.device)
        self.started = self.dropped = None                   # (C*K,) bool, at the 1st step
        self.ll = None                                       # (C*K,)
        self.commits = 0                                     # updates applied
        self.buffer = None                  # the rows self.cov views, with room to grow

    @property
    def n_states(self) -> int:
        """Pairs with a Gaussian of their own (started, not dropped)."""
        return int(self.active.numel())

    def n_active(self, n_pairs: int) -> int:
        """Pairs not dropped, of the grid's ``n_pairs``."""
        return n_pairs if self.dropped is None else int((~self.dropped).sum())

    def step(self, t: torch.Tensor, z: torch.Tensor, t0: torch.Tensor, span: float,
             observe: Callable, P: int, N: int):
        """Condition every pair on one observation (eq. 5, 18), without changing anything.

        Args:
            t: ``(1,)`` the observation's time (the grid's clock).
            z: ``(C,)`` its phase under each candidate.
            t0: ``(C*K,)`` each pair's start time (the same clock).
            span: the range of the candidates' start times (for :data:`LOOKAHEAD`).
            observe: ``phases (R, 1) -> Observations`` of the observation at those phases
                (:func:`~torchpromp.core.observations.build_observations`).
            P: observed DoFs.
            N: basis functions per DoF.

        Returns:
            ``(ll, commit)``: ``(C*K,)`` log-likelihoods of all observations so far
            (``-inf`` for dropped pairs), and a function that applies the step (call it
            only if ``ll`` is acceptable: until then the state is unchanged).
        """
        K = self.K
        started, dropped = self.started, self.dropped
        if started is None:
            started = torch.zeros(t0.shape[0], dtype=torch.bool, device=t0.device)
            dropped = torch.zeros_like(started)
        waiting = ~started & ~dropped
        mean, cov, active, buffer = self.mean, self.cov, self.active, self.buffer
        if bool((waiting & (t0 < t)).any()):     # their movement starts: a rest copy each
            new = (waiting & (t0 < t + LOOKAHEAD * span)).nonzero().flatten()
            cov, buffer = self.appended(self.rest_cov[new % K][:, None], t0.shape[0])
            mean = torch.cat([mean, self.rest_mean[new % K][:, None]])
            active = torch.cat([active, new])
            started = started.clone().index_fill_(0, new, True)
        local = torch.arange(P, device=z.device)
        ll = torch.zeros(t0.shape[0], dtype=mean.dtype, device=mean.device) \
            if self.ll is None else self.ll.clone()
        cond = rest = rest_ll = None
        if active.numel():
            ob = observe(z[active // K][:, None])
            cond = condition_gaussians(mean, cov, ob.phi, local, ob.y, ob.mask, ob.noise, P, N,
                                       keep_products=True)                 # eq. (5), (18)
            ll[active] += cond.log_likelihood[:, 0]
        waiting = ~started & ~dropped
        if bool(waiting.any()):                  # the rest Gaussians, at phase 0
            ob = observe(z.new_zeros(1, 1))
            rest = condition_gaussians(self.rest_mean[None], self.rest_cov[None], ob.phi,
                                       local, ob.y, ob.mask, ob.noise, P, N,
                                       keep_products=True)
            rest_ll = self.rest_ll + rest.log_likelihood[0]
            ll[waiting] = rest_ll[waiting.nonzero().flatten() % K]
        ll = ll.masked_fill(dropped, -math.inf)

        def commit() -> None:
            nonlocal mean
            sym = self.commits % SYMMETRIZE_EVERY == SYMMETRIZE_EVERY - 1
            if cond is not None:
                V = update_factor(cov, cond, None, P, N)                 # (Q, 1, m, PN)
                mean = factor_mean(mean, V, cond)                        # eq. (5)
                downdate_(cov, V, symmetrize=sym)                        # eq. (5)
            if rest is not None:
                V0 = update_factor(self.rest_cov[None], rest, None, P, N)
                self.rest_mean = factor_mean(self.rest_mean[None], V0, rest)[0]
                self.rest_cov = self.rest_cov.clone()
                downdate_(self.rest_cov[None], V0, symmetrize=sym)
                self.rest_ll = rest_ll
            self.commits += 1
            self.mean, self.cov, self.active, self.buffer = mean, cov, active, buffer
            self.started, self.dropped, self.ll = started, dropped, ll

        return ll, commit

    def appended(self, rows: torch.Tensor, limit: int):
        """``self.cov`` with ``rows`` appended, as the leading rows of a buffer with room to
        grow (doubling, at most ``limit`` rows): the start of new candidates copies only
        their rows, and the whole state only when the buffer is full (a concatenation
        copied all of it at every start: ~11 % of a 12-DoF live stream's compute). The
        state is unchanged (rows past ``self.cov``'s are not part of it).

        Args:
            rows: ``(q, 1, PN, PN)`` the new pairs' covariances.
            limit: the most rows there can be (``C * K``).

        Returns:
            ``(view (n + q, 1, PN, PN), buffer)``.
        """
        n, q = self.cov.shape[0], rows.shape[0]
        buf = self.buffer
        if buf is None or buf.shape[0] < n + q:
            buf = rows.new_empty((min(limit, max(2 * (n + q), q)), *rows.shape[1:]))
            buf[:n] = self.cov
        buf[n:n + q] = rows
        return buf[:n + q], buf

    def prune(self, keep: torch.Tensor) -> None:
        """Drop the pairs that ``keep`` (``(C*K,)`` bool) leaves out: those that have not
        started at once (they never will), the started ones when at most
        :data:`COMPACT_SHARE` of the rows are kept (until then they are still updated)."""
        dropped = self.dropped | (~keep & ~self.started)
        rows = keep[self.active].nonzero().flatten()
        if rows.numel() <= COMPACT_SHARE * self.active.numel():
            dropped[self.active[~keep[self.active]]] = True
            self.mean, self.cov = self.mean[rows], self.cov[rows]
            self.active, self.buffer = self.active[rows], None
        self.dropped = dropped
        self.ll = self.ll.masked_fill(dropped, -math.inf)
