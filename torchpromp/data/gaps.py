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

__all__ = ["LONG_GAP_SHARE", "MISSING_MODES", "fill_gaps", "long_gap_message", "longest_gap"]

#: what :class:`~torchpromp.data.Demonstrations` does with NaN samples
MISSING_MODES = ("error", "interpolate")
#: a filled gap longer than this share of its demo's duration is warned about: with the
#: default 20 basis functions such a gap hands five or more weights of that DoF to the
#: interpolated straight line (a probe: one marker occluded for 40 % of one demo switched
#: the coupling off, cond./prior 0.91 -> 1.00; its ordinary occlusions, 0.05-0.2 s of 1.5-3
#: s, stay below it; docs/notes/reliability.md, seventeenth audit)
LONG_GAP_SHARE = 0.25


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


def long_gap_message(gaps: list, durations: list, describe, dof_names,
                     share: float = LONG_GAP_SHARE) -> str | None:
    """The warning for demos whose longest filled gap exceeds ``share`` of their duration.

    Args:
        gaps: per demo, :func:`longest_gap`'s ``(seconds, dof, first step)``.
        durations: per demo, its duration [s].
        describe: ``i -> str``, how messages name demo ``i``.
        dof_names: the DoF names.
        share: the share of a demo's duration above which a gap is named.

    Returns:
        the message naming up to 3 such demos (DoF, length, share, first step), or None.
    """
    long = [(i, g) for i, (g, d) in enumerate(zip(gaps, durations))
            if d > 0 and g[0] > share * d]
    if not long:
        return None
    said = "; ".join(f"{describe(i)}, DoF {dof_names[g[1]]!r}: {g[0]:.3g} s "
                     f"({100 * g[0] / durations[i]:.0f} % of the demo) from time step {g[2]}"
                     for i, g in long[:3])
    more = f"; and {len(long) - 3} more demo(s)" if len(long) > 3 else ""
    return (f"gaps longer than {100 * share:.0f} % of their demo were filled by linear "
            f"interpolation: {said}{more}. There the DoF's weights follow the straight "
            "line, not the movement: drop such a demo (or the DoF) if the gap covers a part "
            "of the movement that matters")
