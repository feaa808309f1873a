"""Demonstrations that do not fit with the others: a file in other units or a clock in ms.

A units mistake scales a recording (millimetres for metres: its values 1000x), and a clock
in milliseconds makes one demo last 1000x longer; the fit then gives that demo a component
of its own, or stretches the mean duration that phase estimation reads. Nothing is wrong
with each value, so no check of a value catches it. :func:`odd_demos` compares each demo
with the others, on the scale of its values and on its duration:

* **too large**, per DoF: the RMS of the demo's values (offset included) over the RMS of
  the same DoF over every *other* demo's samples, above ``factor``: a file (or some of its
  columns) in a unit 30x or more smaller. Pooling the other demos' samples keeps an agent
  that stays still in most tasks (a robot at its home pose, values near 0) from making the
  demos of the task in which it moves look odd. Several such files hide each other in that
  pool, so a small group of demos (at most an eighth of them, from 16 demos on) whose
  values in a DoF are each ``factor`` times those of the demos outside it is named too,
  unless its demos are one another's nearest neighbours in the other DoFs (a task in which
  an otherwise still agent moves).
* **too small**, in every DoF at once: the demo's RMS below ``1 / factor`` of the median
  demo's in every DoF that varies (metres among millimetres). Per DoF this could not be
  told from a still agent.
* **duration**: the demo's duration over the median duration, against the same factor.

With fewer than :data:`MIN_DEMOS` demos there is no majority to compare with.

:func:`clock_columns` names the DoF columns of a CSV folder that are clocks, not DoFs: in
every demo they rise in integer steps (a frame counter, frames may be dropped) or exactly
linearly in time (a second clock; a DoF moving at exactly constant speed is named too).
"""

from __future__ import annotations

import math

import torch

__all__ = [
    "CLOCK_MIN_SAMPLES",
    "KEPT_ADVICE",
    "LONG_DEMO",
    "MIN_DEMOS",
    "NOISE_SHARE",
    "ODD_FACTOR",
    "RESIDUAL_RELEVANCE",
    "clock_columns",
    "odd_demo_list",
    "odd_demos",
    "residual_outliers",
]

#: a demo is named when it is this many times larger (or smaller) than the median demo;
#: unit mistakes are 10^3 (mm/m, ms/s), 100 (cm) or 60 (min/s); real demos of one data
#: set differ in scale and duration by far less
ODD_FACTOR = 30.0
#: a demo named by :func:`residual_outliers` that lasts this many times the median demo or
#: more is told about its length too (rest, or a recording left running)
LONG_DEMO = 3.0

#: the fewest demos with which a median demo means something
MIN_DEMOS = 4

#: a demo whose residuals raise a DoF's pooled residual variance (its noise estimate) this
#: many times over the other demos' is named by :func:`residual_outliers`
NOISE_SHARE = 2.0

#: residual variances below this fraction of the largest DoF variance are never named
RESIDUAL_RELEVANCE = 1e-6

#: the fewest demos (moving in a DoF) among which :func:`residual_outliers` names one
RESIDUAL_MIN_DEMOS = 8

#: the fewest samples per demo with which a column is named a clock (a few samples of any
#: smooth DoF can rise evenly)
CLOCK_MIN_SAMPLES = 10


def _ratio_words(ratio: float) -> str:
    return f"{ratio:.3g}x" if ratio >= 1 else f"1/{1 / ratio:.3g}"


def _large_groups(trajectories: list, sq: torch.Tensor, n: torch.Tensor, rms: torch.Tensor,
                  factor: float):
    """Demos ``factor`` times larger, per DoF, than the rest once a few large ones are set
    aside.

    Several files in other units hide each other from the one-demo test (3 of 48 demos in
    degrees make the pooled RMS of the "others" of each ~12x the radians', their own 57x
    only ~5x that). Per DoF, with the s largest demos set aside (``2 <= s <= M // 8``, so
    none below 16 demos), those of them above ``factor`` x the pooled RMS of the other M - s
    are named (a rest that is zero up to roundoff has no scale to compare with), unless
    they are a task in which an otherwise still agent moves: their nearest neighbours in
    the other DoFs are then among the s (:func:`_is_a_task`), while a file in other units
    has its own task's demos in the rest.

    Returns:
        ``((M, D) ratio to the rest, 0 where not named; {demo: the others named with it})``.
    """
    M, D = rms.shape
    found = []                                             # (d, named, set aside, refs)
    for d in range(D):
        order = rms[:, d].argsort(descending=True).tolist()
        top = float(rms[order[0], d])
        for size in range(2, M // 8 + 1):
            rest = order[size:]
            ref = math.sqrt(float(sq[rest, d].sum()) / float(n[rest].sum()))
            if ref <= 1e-12 * top:
                continue
            big = [i for i in order[:size] if float(rms[i, d]) > factor * ref]
            if big:
                found.append((d, big, set(order[:size]), ref))
    candidate = torch.zeros_like(rms, dtype=torch.bool)
    for d, big, _, _ in found:
        candidate[big, d] = True
    out = torch.zeros_like(rms)
    mates: dict = {}
    shapes = _resampled(trajectories) if found else None
    for d, big, aside, ref in found:
        if _is_a_task(shapes, big, aside, candidate[sorted(aside)].any(0)):
            continue
        for i in big:
            out[i, d] = max(float(out[i, d]), float(rms[i, d]) / ref)
            mates.setdefault(i, set()).update(j for j in big if j != i)
    return out, mates


def _resampled(trajectories: list) -> torch.Tensor:
    """``(M, 32, D)``: each demo linearly resampled to 32 points (shapes of any length)."""
    return torch.stack([torch.nn.functional.interpolate(
        y.to(torch.float64).T[None], size=32, mode="linear", align_corners=True)[0].T
        for y in trajectories])


def _is_a_task(shapes: torch.Tensor, named: list, aside: set, flagged: torch.Tensor) -> bool:
    """Whether most of the ``named`` demos have their nearest neighbour among the ``aside``
    ones, by the DoFs not ``flagged`` of their resampled ``shapes`` ``(M, 32, D)``, or by
    every DoF scaled by each demo's own RMS when all are flagged."""
    keep = ~flagged
    if bool(keep.any()):
        X = shapes[:, :, keep]
    else:
        X = shapes / shapes.pow(2).mean((1, 2), keepdim=True).sqrt().clamp_min(1e-300)
    X = X.reshape(X.shape[0], -1)
    dist = torch.cdist(X[named], X)
    dist[range(len(named)), named] = math.inf
    inside = sum(int(row.argmin()) in aside for row in dist)
    return 2 * inside >= len(named)


def odd_demos(demos, factor: float = ODD_FACTOR) -> list[str]:
    """Messages naming the demos whose values or duration are off by a unit's factor.

    Args:
        demos: :class:`~torchpromp.Demonstrations` (M demos, ``(T_i, D)`` each).
        factor: the ratio to the other demos above which (or below 1/factor) a demo is
            named.

    Returns:
        one message per odd demo (naming the demo, its file when known, the DoFs, the ratio
        and the likely cause); empty when every demo fits with the others or M <
        :data:`MIN_DEMOS`.
    """
    return [finding + advice for _, _, finding, advice in odd_demo_list(demos, factor)]


#: what :func:`odd_demos` says of a demo in other units that the fit keeps
KEPT_ADVICE = ("; a recording in other units gets a mixture component of its own. Convert it "
               "to the units of the others")


def odd_demo_list(demos, factor: float = ODD_FACTOR) -> list[tuple[int, bool, str, str]]:
    """:func:`odd_demos` with each message's demo index and whether the whole recording is
    off: every DoF (a file in other units) or its duration (a clock in other units), rather
    than some DoFs (a column in other units, or an agent that moves in this demo only).

    Args:
        demos: :class:`~torchpromp.Demonstrations` (M demos, ``(T_i, D)`` each).
        factor: as :func:`odd_demos`.

    Returns:
        ``[(i, whole, finding, advice), ...]``, values before durations (a demo may be
        named twice); :func:`odd_demos`' message is ``finding + advice`` (``advice``:
        :data:`KEPT_ADVICE` for values, empty for a duration, whose finding says it all).
    """
    M = len(demos)
    if M < MIN_DEMOS:
        return []
    sq = torch.stack([y.to(torch.float64).pow(2).sum(0) for y in demos.trajectories])  # (M, D)
    n = torch.tensor([float(y.shape[0]) for y in demos.trajectories], dtype=torch.float64)
    rms = (sq / n[:, None]).sqrt()
    others = ((sq.sum(0) - sq).clamp_min(0) / (n.sum() - n)[:, None]).sqrt()   # (M, D)
    names = list(demos.dof_names)
    out = []
    flags = (others > 0) & (rms > factor * others)                               # (M, D)
    ratio = torch.where(flags, rms / others.clamp_min(1e-300), 0.0)
    group, mates = _large_groups(demos.trajectories, sq, n, rms, factor)
    for i in (flags | (group > 0)).any(1).nonzero().flatten().tolist():
        big = (flags[i] | (group[i] > 0)).nonzero().flatten().tolist()
        r = float(torch.where(flags[i, big], ratio[i, big], group[i, big]).median())
        which = ("every DoF" if len(big) == len(names) else
                 "DoF(s) " + ", ".join(repr(names[d]) for d in big[:4])
                 + (f" and {len(big) - 4} more" if len(big) > 4 else ""))
        hint = " (millimetres for metres?)" if abs(math.log10(r / 1000.0)) < 0.5 else ""
        co = sorted(mates.get(i, ()))
        also = (f" (so are demo(s) {', '.join(str(j) for j in co[:6])}"
                f"{' ...' if len(co) > 6 else ''}: each compared with the demos outside this "
                "group)" if co else "")
        out.append((i, len(big) == len(names), (f"{demos.describe(i)}: its values are "
                    f"{_ratio_words(r)} those of the other demos in {which}{also}{hint}"),
                    KEPT_ADVICE))
    med = rms.median(0).values
    varies = med > 0
    if bool(varies.any()):
        small = (rms[:, varies] * factor < med[varies]).all(1)
        for i in small.nonzero().flatten().tolist():
            r = float((rms[i, varies] / med[varies]).median())
            hint = " (metres for millimetres?)" if abs(math.log10(r / 1e-3)) < 0.5 else ""
            out.append((i, True, (f"{demos.describe(i)}: its values are {_ratio_words(r)} "
                        f"those of the median demo in every DoF{hint}"), KEPT_ADVICE))
    dur = demos.durations.to(torch.float64)
    med_d = float(dur.median())
    if med_d > 0:
        for i, d in enumerate(dur.tolist()):
            r = d / med_d
            if r > factor or r < 1 / factor:
                hint = " (time in milliseconds?)" if 300 < r < 3000 else ""
                message = (f"{demos.describe(i)} lasts {d:.4g} s, {_ratio_words(r)} the "
                           f"median demo's {med_d:.4g} s{hint}; durations set the phase and the "
                           "speed prior of phase estimation. Give its times in seconds")
                out.append((i, True, message, ""))
    return out


def residual_outliers(demos, fitted: list, factor: float = ODD_FACTOR,
                      share: float = NOISE_SHARE) -> list[str]:
    """Messages naming the demos whose samples lie far from their own fitted trajectory.

    The noise of a DoF (``obs_noise_``, the band's recording noise) is a multiple of the
    residual variance of the demos' samples about their own ProMP fits, pooled over every
    sample. One demo with a glitch (a marker swap, an 11 cm jump of one sample, a joint
    wrapping by 2 pi) can set most of it: its noise estimate then widens every band and
    weakens conditioning on that DoF. A demo is named for a DoF when its residual variance
    there is above ``factor`` x the median of the demos that move in it (and above
    :data:`RESIDUAL_RELEVANCE` x the largest DoF variance) *and* it raises the pooled residual variance ``share`` times over
    that of the other demos.

    Args:
        demos: :class:`~torchpromp.Demonstrations` (M demos, ``(T_i, D)`` each).
        fitted: M tensors ``(T_i, D)``, each demo's own fitted trajectory (eq. 1, 8).
        factor: the ratio to the median residual variance of the demos that move.
        share: the ratio of the pooled residual variance with the demo to that without it.

    Returns:
        one message per such demo (naming the demo, its file when known, the DoFs, the
        largest deviation and its time); none for a DoF in which fewer than
        :data:`RESIDUAL_MIN_DEMOS` demos move.
    """
    M = len(demos)
    if M < RESIDUAL_MIN_DEMOS:
        return []
    # the fits live on the model's device, the demos where they were loaded
    res = [y.to(torch.float64) - f.detach().to(y.device, torch.float64)
           for y, f in zip(demos.trajectories, fitted)]
    ss = torch.stack([r.pow(2).sum(0) for r in res])                            # (M, D)
    n = torch.tensor([float(r.shape[0]) for r in res], dtype=torch.float64,
                     device=ss.device)[:, None]
    ms = ss / n
    y = torch.cat([t.to(torch.float64) for t in demos.trajectories])
    # residuals below 1e-6 of the largest DoF variance matter nowhere (a DoF fitted exactly
    # by most demos, e.g. an agent at rest, has a median residual of ~0)
    floor = RESIDUAL_RELEVANCE * float(y.var(0, correction=0).max())
    # compared with the demos that move in the DoF (an agent at rest in most demos fits
    # them exactly); a DoF in which fewer move has no majority to compare with
    moves = torch.stack([t.to(torch.float64).var(0, correction=0) for t in demos.trajectories])
    moves = moves.to(ms.device) > floor                                          # (M, D)
    med = torch.where(moves, ms, torch.nan).nanmedian(0).values.nan_to_num(floor)
    med = med.clamp_min(floor)
    pooled = ss.sum(0) / n.sum()
    others = 1.0 - torch.eye(M, dtype=ss.dtype, device=ss.device)   # no cancellation
    without = (others @ ss) / (n.sum() - n)                                      # (M, D)
    enough = moves.sum(0) >= RESIDUAL_MIN_DEMOS
    flags = (ms > factor * med) & (pooled > share * without) & (without > 0) & enough
    names = list(demos.dof_names)
    out = []
    durations = demos.durations.to(torch.float64)
    median_duration = float(durations.median())
    for i in flags.any(1).nonzero().flatten().tolist():
        dofs = flags[i].nonzero().flatten().tolist()
        worst = max(dofs, key=lambda d: float(ms[i, d] / med[d].clamp_min(1e-300)))
        t = int(res[i][:, worst].abs().argmax())
        which = ", ".join(repr(names[d]) for d in dofs[:4]) + (
            f" and {len(dofs) - 4} more" if len(dofs) > 4 else "")
        out.append(
            f"{demos.describe(i)}: its samples lie far from its own fitted trajectory in "
            f"DoF(s) {which} (residual variance {float(ms[i, worst] / med[worst]):.3g}x the "
            f"median moving demo's; the largest deviation {float(res[i][t, worst]):.3g} at sample "
            f"{t}, t = {float(demos.times[i][t]):.4g} s, in {names[worst]!r}): a glitch, a "
            f"jump or a swapped marker? This demo raises the DoF's noise estimate "
            f"{float(pooled[worst] / without[i, worst]):.3g}x over the other demos', which "
            "widens every band and weakens conditioning on it. Mark the bad samples NaN "
            "(with Demonstrations(..., missing='interpolate')) or "
            "leave the demo out" + _long_demo_note(float(durations[i]), median_duration))
    return out


def _long_demo_note(duration: float, median: float) -> str:
    """What to add to a residual message for a demo that lasts :data:`LONG_DEMO` times the
    median or more (rest, or a recording left running: its N basis functions then spread
    over far more than the movement, and the residuals come from there)."""
    if not median > 0 or duration < LONG_DEMO * median:
        return ""
    return (f". It also lasts {duration:.3g} s, {duration / median:.3g}x the median demo's "
            f"{median:.3g} s: rest before or after the movement, or a recording left "
            "running? Cut the rest (tp.data.trim_rest, from_csv_dir(rest='trim'), "
            "data.rest=trim) or the extra time")


def clock_columns(demos, rtol: float = 1e-9) -> list[str]:
    """The DoFs that rise in integer steps, or exactly linearly in time, in every demo.

    Args:
        demos: :class:`~torchpromp.Demonstrations`.
        rtol: the relative tolerance of "exactly linear".

    Returns:
        their names (a frame counter or a second clock read as a DoF); none when some demo
        has fewer than :data:`CLOCK_MIN_SAMPLES` samples.
    """
    out = []
    for d, name in enumerate(demos.dof_names):
        clock = True
        for t, y in zip(demos.times, demos.trajectories):
            v, t = y[:, d].to(torch.float64), t.to(torch.float64)
            step = v.diff()
            if len(v) < CLOCK_MIN_SAMPLES or not bool((step > 0).all()):
                clock = False
                break
            counter = bool((v == v.round()).all())
            span = float(v[-1] - v[0])
            slope = span / float(t[-1] - t[0])
            line = float((v - v[0] - slope * (t - t[0])).abs().max()) <= rtol * span
            if not (counter or line):
                clock = False
                break
        if clock:
            out.append(str(name))
    return out
