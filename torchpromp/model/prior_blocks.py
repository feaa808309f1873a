"""The blocks of a prior that conditioning reads, gathered once per DoF tuple
(:class:`PriorBlocks`, used by :class:`~torchpromp.InteractionProMP` and the
:mod:`~torchpromp.model.one_shot` path)."""

from __future__ import annotations

import torch

from ..core.cache_keys import may_cache, version
from ..core.conditioning import cov_block
from ..core.observation_rows import observed_blocks
from ..core.observations import entry_dofs

__all__ = ["PriorBlocks"]


class PriorBlocks:
    """The blocks of a prior ``N(mean_k, cov_k)`` that conditioning reads, gathered once.

    Conditioning on the DoFs ``O`` reads only ``mean[O]`` and ``cov[O, O]`` (eq. 18), and
    a posterior mean of DoFs ``R`` only ``mean[R]`` and ``cov[R, O]`` (eq. 5). A model
    conditions the same prior over and over, so these gathers are cached per DoF tuple.
    The cache belongs to one ``(mean, cov)`` pair and is stale as soon as either tensor
    is replaced or modified in place (:meth:`matches`).

    Args:
        mean: ``(K, D*N)`` prior means.
        cov: ``(K, D*N, D*N)`` prior covariances.
        D: the number of DoFs.
        N: basis functions per DoF.
    """

    def __init__(self, mean: torch.Tensor, cov: torch.Tensor, D: int, N: int):
        self.mean, self.cov, self.D, self.N = mean, cov, int(D), int(N)
        self._versions = (version(mean), version(cov))
        # blocks of a prior that requires grad carry its graph: they serve one call only
        self.grad = bool(mean.requires_grad or cov.requires_grad)
        self._means, self._covs = {}, {}
        self._keys = {}

    def _key(self, idx: torch.Tensor) -> tuple:
        """``tuple(idx.tolist())``, looked up by identity for the cached index tensors."""
        hit = self._keys.get(id(idx))
        if hit is not None and hit[0] is idx and hit[1] == version(idx):
            return hit[2]
        if len(self._keys) > 256:
            self._keys.clear()
        key = tuple(idx.tolist())
        self._keys[id(idx)] = (idx, version(idx), key)
        return key

    def matches(self, mean: torch.Tensor, cov: torch.Tensor) -> bool:
        """Whether the cache holds blocks of exactly these (unmodified) tensors."""
        return (mean is self.mean and cov is self.cov and not self.grad
                and not (mean.requires_grad or cov.requires_grad)
                and (version(mean), version(cov)) == self._versions)

    def mean_rows(self, rows: torch.Tensor) -> torch.Tensor:
        """``mean[:, rows blocks]``: ``(K, R*N)`` for ``rows`` ``(R,)`` long."""
        key = self._key(rows)
        out = self._means.get(key)
        if out is None:
            out = self.mean.reshape(-1, self.D, self.N).index_select(-2, rows).flatten(-2)
            if may_cache():
                self._means[key] = out
        return out

    def cov_rows(self, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
        """``cov[:, rows blocks, cols blocks]``: ``(K, R*N, C*N)``."""
        key = (self._key(rows), self._key(cols))
        out = self._covs.get(key)
        if out is None:
            out = cov_block(self.cov, rows, cols, self.D, self.N)
            if may_cache():
                self._covs[key] = out
        return out

    def observed_state(self, dof_list: list[int]) -> tuple:
        """What one observation of the DoFs ``dof_list`` (increasing) reads from the
        prior in :mod:`~torchpromp.model.one_shot`, cached per DoF tuple:
        ``(dof_idx (P,), blocks (P,), pos (P,), Z)`` with the entries' DoFs, the observed
        blocks (:func:`~torchpromp.core.observation_rows.observed_blocks`) and ``Z =
        [cov[O, O] | mean[O]]``, a C-contiguous float64 numpy array ``(K, P*N, P*N + 1)``:
        the observed-weights state of the streaming kernels
        (:mod:`~torchpromp.core.online_kernels`). Treat ``Z`` as read-only (the kernel
        that scores an observation, ``innovation``, does not write it; it stays writable
        so that the kernels keep one compiled specialization)."""
        key = ("state", tuple(dof_list))
        hit = self._covs.get(key)
        if hit is None:
            dof_idx = entry_dofs(dof_list, 1, self.mean.device)
            blocks, pos = observed_blocks(dof_idx)
            cov = self.cov_rows(blocks, blocks).detach().cpu().double()
            mean = self.mean_rows(blocks).detach().cpu().double()
            Z = torch.cat([cov, mean.unsqueeze(-1)], -1).numpy()
            hit = (dof_idx, blocks, pos, Z)
            if may_cache():
                self._covs[key] = hit
        return hit
