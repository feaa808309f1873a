"""Nearest-neighbour database (lookup-table) baseline of Sect. 4.4 / Fig. 13 of the paper.

The database holds every training demo resampled on a fixed phase grid. A query (the
human's observed DoFs at some phases) returns the robot trajectory paired with the demo
whose observed DoFs at those phases are closest in Euclidean distance.
"""

from __future__ import annotations

import torch

from ..core.interpolation import interpolate
from ..core.shapes import broadcast_shapes
from ..data.demonstrations import Demonstrations, resolve_dofs
from ..data.validation import as_float_tensor, check_integer

__all__ = ["NearestNeighbor"]


def _interp_grid(table: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """Interpolate tables on a uniform phase grid.

    Args:
        table: ``(..., G, D)`` values at phases ``linspace(0, 1, G)``.
        z: ``(..., n)`` phases in [0, 1]; leading dims broadcast with ``table``'s.

    Returns:
        ``(..., n, D)``.
    """
    G = table.shape[-2]
    pos = z.clamp(0.0, 1.0) * (G - 1)
    i0 = pos.floor().long().clamp(0, G - 2)
    frac = (pos - i0.to(pos.dtype))[..., None]
    batch = broadcast_shapes(table.shape[:-2], z.shape[:-1])
    table = table.expand(*batch, *table.shape[-2:])
    i0 = i0.expand(*batch, z.shape[-1])[..., None].expand(*batch, z.shape[-1], table.shape[-1])
    frac = frac.expand(*batch, z.shape[-1], 1)
    y0 = torch.gather(table, -2, i0)
    y1 = torch.gather(table, -2, i0 + 1)
    return y0 + frac * (y1 - y0)


class NearestNeighbor:
    """Lookup-table baseline: return the inferred DoFs of the nearest training demo.

    Args:
        n_phase: G, the number of points of the phase grid ``linspace(0, 1, G)`` on which
            every demo is stored.

    Attributes (after :meth:`fit`):
        phase_grid_: ``(G,)`` phase grid.
        database_: ``(M, G, D)`` every demo resampled on the grid (linear interpolation over
            its phase ``z = (t - t0) / (t_end - t0)``).
        observed_, inferred_: DoF index lists; dof_names_: the D names; labels_: or None.
    """

    def __init__(self, n_phase: int = 100):
        self.n_phase = check_integer("NearestNeighbor: n_phase", n_phase, 2)

    def fit(self, demos, observed=None) -> NearestNeighbor:
        """Store the demos on the phase grid.

        Args:
            demos: :class:`Demonstrations` (or M arrays ``(T_i, D)``, then ``observed`` says
                which DoFs are observed; default all).
            observed: overrides ``demos.observed`` (indices or names).

        Returns:
            self.
        """
        if not isinstance(demos, Demonstrations):
            demos = Demonstrations(demos, observed=observed)
        self.dof_names_ = list(demos.dof_names)
        self.observed_ = (resolve_dofs(observed, self.dof_names_, "NearestNeighbor: observed")
                          if observed is not None else list(demos.observed))
        self.inferred_ = [d for d in range(demos.n_dofs) if d not in self.observed_]
        self.phase_grid_ = torch.linspace(0.0, 1.0, self.n_phase, dtype=torch.float64)
        self.database_ = torch.stack([
            interpolate(z, y, self.phase_grid_)
            for z, y in zip(demos.phases(), demos.trajectories)])            # (M, G, D)
        self.labels_ = None if demos.labels is None else demos.labels.clone()
        return self

    def _check_fitted(self):
        if not hasattr(self, "database_"):
            raise RuntimeError("NearestNeighbor: call fit(demos) first")

    def _query(self, phase, values, dofs):
        self._check_fitted()
        cols = (list(self.observed_) if dofs is None
                else resolve_dofs(dofs, self.dof_names_, "NearestNeighbor: dofs"))
        z = as_float_tensor(phase, "NearestNeighbor: phase")
        v = as_float_tensor(values, "NearestNeighbor: values")
        if z.ndim == 0:
            z = z[None]
        if z.shape[-1] == 0:
            raise ValueError("NearestNeighbor: phase is empty: a query needs at least one "
                             "observation")
        if v.ndim == z.ndim and v.shape == z.shape and len(cols) == 1:
            v = v[..., None]
        if v.ndim < 2 or v.shape[-1] != len(cols):
            raise ValueError(f"NearestNeighbor: values must be (..., n, {len(cols)}) for dofs "
                             f"{[self.dof_names_[c] for c in cols]}, got {tuple(v.shape)}")
        if v.shape[:-1] != z.shape:
            try:
                shape = broadcast_shapes(z.shape, v.shape[:-1])
            except RuntimeError:
                raise ValueError(f"NearestNeighbor: phase {tuple(z.shape)} and values "
                                 f"{tuple(v.shape)} do not match") from None
            z = z.expand(shape)
            v = v.expand(*shape, v.shape[-1])
        if not torch.isfinite(z).all() or (z < -1e-9).any() or (z > 1 + 1e-9).any():
            raise ValueError("NearestNeighbor: phase must be finite and in [0, 1]")
        if bool(torch.isinf(v).any()):
            idx = torch.isinf(v).nonzero()[0].tolist()
            raise ValueError(f"NearestNeighbor: values: inf at index {idx} (query..., time "
                             f"step, DoF {self.dof_names_[cols[idx[-1]]]!r}); NaN marks a "
                             "missing entry, inf is refused")
        return z, v, cols

    def nearest(self, phase, values, dofs=None):
        """Index of, and distance to, the nearest demo.

        Args:
            phase: ``(..., n)`` phases in [0, 1] of the observations.
            values: ``(..., n, P)`` observed values of ``dofs``; NaN = missing entry (ignored).
            dofs: the P DoFs the columns of ``values`` hold; default the observed DoFs.

        Returns:
            ``(index, distance)``: ``(...,)`` long demo indices (ties: lowest index) and the
            ``(...,)`` Euclidean distances over the non-missing entries.

        Raises:
            ValueError: an empty query, a phase outside [0, 1], an inf value, a query with
                no observed value, or distances that overflow float64.
        """
        z, v, cols = self._query(phase, values, dofs)
        db = self.database_[..., cols]                                       # (M, G, P)
        batch = z.shape[:-1]
        flat_z = z.reshape(1, -1, z.shape[-1])                               # (1, B, n)
        pred = _interp_grid(db[:, None], flat_z)                             # (M, B, n, P)
        obs = v.reshape(1, -1, *v.shape[-2:])                                # (1, B, n, P)
        mask = ~torch.isnan(obs)
        if not mask.flatten(2).any(-1).all():
            raise ValueError("NearestNeighbor: a query has no observed (non-NaN) value")
        d2 = torch.where(mask, (obs - pred) ** 2, torch.zeros(())).sum(dim=(-2, -1))  # (M, B)
        dist, idx = d2.min(dim=0)
        if not bool(torch.isfinite(dist).all()):
            q = int((~torch.isfinite(dist)).nonzero()[0])
            raise ValueError(f"NearestNeighbor: the squared distances of query {q} overflow "
                             "float64 for every demo (values too large): the nearest demo is "
                             "undefined; give the values and demos in smaller units")
        return idx.reshape(batch), dist.sqrt().reshape(batch)

    def predict(self, phase, values, phase_out, dofs=None) -> torch.Tensor:
        """Inferred-DoF trajectory of the nearest demo (the paper's database lookup).

        Args:
            phase: ``(..., n)`` phases in [0, 1] of the observations.
            values: ``(..., n, P)`` observed values of ``dofs`` (NaN = missing).
            phase_out: ``(T_out,)`` or ``(..., T_out)`` phases at which to return the output.
            dofs: the P DoFs the columns of ``values`` hold; default the observed DoFs.

        Returns:
            ``(..., T_out, Q)`` the nearest demo's inferred (non-observed) DoFs at
            ``phase_out`` (all D DoFs when every DoF is observed).
        """
        idx, _ = self.nearest(phase, values, dofs)
        out_dofs = self.inferred_ if self.inferred_ else list(range(len(self.dof_names_)))
        zo = as_float_tensor(phase_out, "NearestNeighbor: phase_out")
        if zo.ndim == 0:
            zo = zo[None]
        if not torch.isfinite(zo).all() or (zo < -1e-9).any() or (zo > 1 + 1e-9).any():
            raise ValueError("NearestNeighbor: phase_out must be finite and in [0, 1]")
        table = self.database_[idx][..., out_dofs]                           # (..., G, Q)
        return _interp_grid(table, zo)
