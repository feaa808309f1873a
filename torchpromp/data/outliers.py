"""Demonstrations that do not fit with the others: a file in other units or a clock in ms.

A units mistake scales a whole recording (millimetres for metres: every value 1000x), and a
clock in milliseconds makes one demo last 1000x longer; the fit then gives that demo a
component of its own, or stretches the mean duration that phase estimation reads. Nothing
is wrong with each value, so no single check of a value catches it. :func:`odd_demos`
compares each demo with the median demo, on the scale of its values and on its duration:

* **scale**: per DoF, the RMS of the demo's values (offset included) over the median of
  the demos' RMS; the demo is named when the *median over its DoFs* of that ratio is above
  ``factor`` or below ``1 / factor`` -- most DoFs off together, as a changed unit does. One
  task in which the human keeps still changes only some DoFs and is not named.
* **duration**: the demo's duration over the median duration, against the same factor.

With fewer than :data:`MIN_DEMOS` demos there is no median to compare with.

:func:`clock_columns` names the DoF columns of a CSV folder that are clocks, not DoFs: in
every demo they rise in equal steps (a frame counter) or exactly linearly in time (a
second clock).
"""

from __future__ import annotations

import math

import torch

__all__ = ["MIN_DEMOS", "ODD_FACTOR", "clock_columns", "odd_demos"]

#: a demo is named when it is this many times larger (or smaller) than the median demo;
#: unit mistakes are 10^3 (mm/m, ms/s), 100 (cm) or 60 (min/s); real demos of one data
#: set differ in scale and duration by far less
ODD_FACTOR = 30.0

#: the fewest demos with which a median demo means something
MIN_DEMOS = 4


def _ratio_words(ratio: float) -> str:
    return f"{ratio:.3g}x" if ratio >= 1 else f"1/{1 / ratio:.3g}"


def odd_demos(demos, factor: float = ODD_FACTOR) -> list[str]:
    """Messages naming the demos whose values or duration are off by a unit's factor.

    Args:
        demos: :class:`~torchpromp.Demonstrations` (M demos, ``(T_i, D)`` each).
        factor: the ratio to the median demo above which (or below 1/factor) a demo is
            named.

    Returns:
        one message per odd demo (naming the demo, its file when known, the ratio and the
        likely cause); empty when every demo fits with the others or M < :data:`MIN_DEMOS`.
    """
    M = len(demos)
    if M < MIN_DEMOS:
        return []
    rms = torch.stack([y.to(torch.float64).pow(2).mean(0).sqrt() for y in demos.trajectories])
    med = rms.median(0).values                                   # (D,)
    usable = med > 0
    out = []
    if bool(usable.any()):
        ratio = (rms[:, usable] / med[usable]).median(1).values  # (M,) over the DoFs
        for i, r in enumerate(ratio.tolist()):
            if r > factor or r < 1 / factor:
                guess = 1000.0 if r > 1 else 1e-3
                hint = (" (millimetres for metres?)" if abs(math.log10(r / guess)) < 0.5
                        else "")
                out.append(f"{demos.describe(i)}: its values are {_ratio_words(r)} those of "
                           f"the median demo in most DoFs{hint}; a recording in other units "
                           "gets a mixture component of its own. Convert it to the units of "
                           "the others")
    dur = demos.durations.to(torch.float64)
    med_d = float(dur.median())
    if med_d > 0:
        for i, d in enumerate(dur.tolist()):
            r = d / med_d
            if r > factor or r < 1 / factor:
                hint = " (time in milliseconds?)" if 300 < r < 3000 else ""
                out.append(f"{demos.describe(i)} lasts {d:.4g} s, {_ratio_words(r)} the median "
                           f"demo's {med_d:.4g} s{hint}; durations set the phase and the "
                           "speed prior of phase estimation. Give its times in seconds")
    return out


def clock_columns(demos, rtol: float = 1e-9) -> list[str]:
    """The DoFs that rise in equal steps, or exactly linearly in time, in every demo.

    Args:
        demos: :class:`~torchpromp.Demonstrations`.
        rtol: the relative tolerance of "equal" / "exactly linear".

    Returns:
        their names (a frame counter or a second clock read as a DoF).
    """
    out = []
    for d, name in enumerate(demos.dof_names):
        clock = True
        for t, y in zip(demos.times, demos.trajectories):
            v, t = y[:, d].to(torch.float64), t.to(torch.float64)
            step = v.diff()
            if len(v) < 3 or not bool((step > 0).all()):
                clock = False
                break
            span = float(v[-1] - v[0])
            even = float(step.max() - step.min()) <= rtol * span
            slope = span / float(t[-1] - t[0])
            line = float((v - v[0] - slope * (t - t[0])).abs().max()) <= rtol * span
            if not (even or line):
                clock = False
                break
        if clock:
            out.append(str(name))
    return out
