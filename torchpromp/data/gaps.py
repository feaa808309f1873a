"""Missing samples of a recording (NaN: an occluded marker, a dropped sensor packet).

Motion capture loses markers behind a body or an object for a few frames to a second;
such a recording holds NaN where a DoF was not measured. The ProMP weights of a demo
(eq. 2-3) need every DoF at every time step of the demo, so :class:`Demonstrations`
refuses NaN by default (``missing="error"``) and, with ``missing="interpolate"``, fills
each gap of a DoF by :func:`fill_gaps`: linear interpolation in time between the last
sample before the gap and the first after it, and the nearest measured value before the
first / after the last one. Every measured value is kept exactly. An infinite value is
not a missing sample but a corrupt one, and stays an error; so does a DoF that has no
measured sample at all in a demo (nothing to interpolate from).
"""

from __future__ import annotations

import torch

from ..core.interpolation import interpolate

__all__ = ["MISSING_MODES", "fill_gaps", "longest_gap"]

#: what :class:`~torchpromp.data.Demonstrations` does with NaN samples
MISSING_MODES = ("error", "interpolate")


def fill_gaps(times: torch.Tensor, values: torch.Tensor, where: str = "demo",
              dof_names=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Fill the NaN entries of one recording, per DoF, linearly in time.

    Args:
        times: ``(T,)`` strictly increasing sample times.
        values: ``(T, D)`` samples, NaN = not measured.
        where: the recording's name in error messages (``"demo 3 (take_3.csv)"``).
        dof_names: optional D names of the DoFs, for error messages.

    Returns:
        ``(filled (T, D), mask (T, D))``: a new tensor with every NaN replaced and the
        boolean mask of the replaced entries (``values`` itself is not modified).

    Raises:
        ValueError: an infinite value (naming the time step and DoF), or a DoF with no
            finite sample in this recording.
    """
    if values.ndim != 2 or times.ndim != 1 or times.shape[0] != values.shape[0]:
        raise ValueError(f"{where}: expected times (T,) and values (T, D), got "
                         f"{tuple(times.shape)} and {tuple(values.shape)}")
    names = list(dof_names) if dof_names is not None else [f"dof{d}" for d in
                                                            range(values.shape[1])]
    infinite = torch.isinf(values)
    if infinite.any():
        step, dof = (int(v) for v in infinite.nonzero()[0])
        raise ValueError(f"{where}: infinite value {values[step, dof].item()} at time step "
                         f"{step}, DoF {dof} ({names[dof]!r}): a corrupt sample, not a "
                         "missing one (NaN); fix or remove it")
    mask = torch.isnan(values)
    if not mask.any():
        return values, mask
    filled = values.clone()
    t = times.to(torch.float64)
    for dof in mask.any(0).nonzero().flatten().tolist():
        known = ~mask[:, dof]
        if not known.any():
            raise ValueError(f"{where}: DoF {dof} ({names[dof]!r}) has no measured sample "
                             f"(all {values.shape[0]} are NaN); there is nothing to "
                             "interpolate from: drop this demo or this DoF")
        tk, yk = t[known], values[known, dof].to(torch.float64)
        tq = t[~known]
        fill = interpolate(tk, yk, tq)               # held beyond the measured ends
        filled[~known, dof] = fill.to(values.dtype)
    return filled, mask


def longest_gap(times: torch.Tensor, mask: torch.Tensor) -> tuple[float, int, int]:
    """The longest run of missing samples of one recording.

    Args:
        times: ``(T,)`` sample times.
        mask: ``(T, D)`` missing entries.

    Returns:
        ``(seconds, dof, first step)``: the time from the last measured sample before the
        run to the first after it (or to the recording's end), its DoF and first step;
        ``(0.0, -1, -1)`` without missing samples.
    """
    best = (0.0, -1, -1)
    T = mask.shape[0]
    edge = torch.zeros(1, mask.shape[1], dtype=torch.int8)
    step = torch.diff(torch.cat([edge, mask.to(torch.int8), edge]), dim=0)   # (T + 1, D)
    for dof in mask.any(0).nonzero().flatten().tolist():
        starts = (step[:, dof] == 1).nonzero().flatten()         # first missing step
        ends = (step[:, dof] == -1).nonzero().flatten()          # first step after the run
        spans = times[ends.clamp(max=T - 1)] - times[(starts - 1).clamp(min=0)]
        i = int(spans.argmax())
        if float(spans[i]) > best[0]:
            best = (float(spans[i]), dof, int(starts[i]))
    return best
