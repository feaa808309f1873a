"""Orientation DoFs recorded as unit quaternions: found, checked and made continuous.

A quaternion ``q`` and ``-q`` are the same orientation, and motion-capture exports often
switch between them from one frame to the next (whichever has a positive scalar part, or
the solver's choice). As DoFs of a ProMP, a flip is a jump of up to 2 in every component:
the model fits it as movement, the demos of one task disagree, and conditioning on a
flipped observation moves the prediction (a user probe, 6 tasks, a wrist quaternion among
10 observed DoFs: robot error from the first 30 % 3.56 deg with the raw export against
1.49 deg with continuous quaternions, and one held-out recording recognized as the wrong
task with p = 1.000; nothing said so).

* :func:`quaternion_groups`: four adjacent DoFs whose samples have unit norm in every demo;
* :func:`quaternion_messages`: the flips (a sign change between consecutive samples) and the
  demos whose quaternions lie in the other hemisphere than the first demo's, named;
  ``fit`` warns with them;
* :func:`continuous_quaternions`: the demos with every flip undone and every demo in the
  first demo's hemisphere (the same orientations; a copy).
"""

from __future__ import annotations

import torch

from .demonstrations import Demonstrations
from .validation import resolve_dofs

__all__ = ["GIVEN_NORM_TOLERANCE", "NORM_TOLERANCE", "adjacent_groups", "check_unit_norm",
           "continuous_quaternions", "quaternion_groups", "quaternion_messages"]

#: four adjacent DoFs are a quaternion when every sample's norm is within this of 1
NORM_TOLERANCE = 0.01
#: DoFs given as a quaternion must have every sample's norm within this of 1 (looser: a
#: noisy sensor's quaternion is still one; positions or angles are not)
GIVEN_NORM_TOLERANCE = 0.1


def quaternion_groups(demos: Demonstrations) -> list[list[int]]:
    """The groups of four adjacent DoFs that hold unit quaternions.

    Args:
        demos: :class:`Demonstrations` (trajectories ``(T_i, D)``).

    Returns:
        lists of 4 DoF indices (non-overlapping, in DoF order): every sample of every demo
        has a norm within :data:`NORM_TOLERANCE` of 1 over them, and each of the four
        changes in some demo (a constant unit entry beside a small DoF is no quaternion).
    """
    def is_quaternion(cols):
        unit = all(bool(((y[:, cols].to(torch.float64).norm(dim=-1) - 1).abs()
                         <= NORM_TOLERANCE).all()) for y in demos.trajectories)
        return unit and all(any(bool((y[:, c] != y[:1, c]).any()) for y in demos.trajectories)
                            for c in cols)                               # each one moves

    return adjacent_groups(demos.n_dofs, is_quaternion)


def adjacent_groups(n_dofs: int, accept) -> list[list[int]]:
    """Non-overlapping groups of four adjacent DoFs that ``accept`` (``cols -> bool``),
    scanned in DoF order (a group found is skipped whole, else the scan moves by one).

    Args:
        n_dofs: D.
        accept: called with 4 DoF indices.

    Returns:
        lists of 4 DoF indices.
    """
    out, d = [], 0
    while d + 4 <= n_dofs:
        cols = list(range(d, d + 4))
        if accept(cols):
            out.append(cols)
            d += 4
        else:
            d += 1
    return out


def _signs(q: torch.Tensor) -> torch.Tensor:
    """``(T,)`` +-1 that make ``q (T, 4)`` continuous: each sample's sign chosen for a
    non-negative dot product with the previous (already corrected) sample; the first is
    always +1."""
    dots = (q[1:] * q[:-1]).sum(-1)
    flips = torch.cat([dots.new_zeros(1, dtype=torch.long), (dots < 0).long()])
    return 1.0 - 2.0 * (flips.cumsum(0) % 2).to(q.dtype)


def quaternion_messages(demos: Demonstrations) -> list[str]:
    """What is wrong with the quaternion DoFs of ``demos`` (:func:`quaternion_groups`):
    sign flips inside a demo, and demos in the other hemisphere than the first demo.

    Args:
        demos: :class:`Demonstrations`.

    Returns:
        one message per group that has either (empty: none).
    """
    out = []
    for cols in quaternion_groups(demos):
        names = [demos.dof_names[c] for c in cols]
        flipped, other = [], []
        ref = None
        for i, (t, y) in enumerate(zip(demos.times, demos.trajectories)):
            q = y[:, cols].to(torch.float64)
            dots = (q[1:] * q[:-1]).sum(-1)
            if bool((dots < 0).any()):
                k = int((dots < 0).nonzero()[0]) + 1
                flipped.append((i, int((dots < 0).sum()), k, float(t[k])))
            if ref is None:                  # the first sample keeps its sign (_signs)
                ref = q[0]
            elif float(q[0] @ ref) < 0:
                other.append(i)
        if not flipped and not other:
            continue
        parts = []
        if flipped:
            i, n, k, tk = flipped[0]
            parts.append(f"{len(flipped)} demo(s) switch between q and -q (the same "
                         f"orientation) from one sample to the next: {demos.describe(i)} "
                         f"{n} time(s), first at sample {k} (t = {tk:.3f} s)")
        if other:
            parts.append(f"{len(other)} demo(s) start in the other hemisphere than demo 0 "
                         f"({', '.join(demos.describe(i) for i in other[:3])}"
                         f"{', ...' if len(other) > 3 else ''})")
        out.append(f"DoFs {names} look like a unit quaternion: {'; '.join(parts)}. The model "
                   "learns each switch as a jump of the four values and the demos of a task "
                   "disagree; make them continuous first: "
                   "tp.data.continuous_quaternions(demos) (and the same sign convention for "
                   "the observations at run time)")
    return out


def continuous_quaternions(demos: Demonstrations, dofs=None,
                           reference: Demonstrations | None = None) -> Demonstrations:
    """A copy of ``demos`` whose quaternion DoFs are continuous and share one hemisphere:
    each sample's sign is chosen for a non-negative dot product with the previous sample,
    and a demo whose first sample then points away from demo 0's first sample (or from
    ``reference``'s) is negated as a whole. The orientations are unchanged (``q`` and
    ``-q`` are one rotation).

    Args:
        demos: :class:`Demonstrations`.
        dofs: the quaternion DoFs, 4 per quaternion (names or indices, in groups of four
            adjacent entries); default every group of :func:`quaternion_groups`.
        reference: the set whose first demo sets the hemisphere (e.g. the training demos
            when ``demos`` are test recordings), made continuous the same way; default
            ``demos`` itself.

    Returns:
        a new :class:`Demonstrations` (times, labels, sources and names kept).

    Raises:
        TypeError: ``demos`` or ``reference`` is not a :class:`Demonstrations`.
        ValueError: ``dofs`` are not groups of 4 DoFs of unit norm in every sample (named:
            the demo, the sample and its norm), or ``reference`` lacks one of them (by
            name).
    """
    for name, value in (("demos", demos), ("reference", reference)):
        if not isinstance(value, Demonstrations) and (name == "demos" or value is not None):
            raise TypeError(f"continuous_quaternions: {name} must be Demonstrations, got "
                            f"{type(value).__name__}")
    if dofs is None:
        groups = quaternion_groups(demos)
    else:
        idx = resolve_dofs(dofs, demos.dof_names, "dofs")
        if not idx or len(idx) % 4:
            raise ValueError(f"dofs: {len(idx)} DoFs given; a quaternion is 4 DoFs, give "
                             "4 per quaternion (e.g. ['qw', 'qx', 'qy', 'qz'])")
        groups = [idx[j:j + 4] for j in range(0, len(idx), 4)]
        for cols in groups:
            check_unit_norm(demos, cols)
    trajs = [y.clone() for y in demos.trajectories]
    for cols in groups:
        ref = None
        if reference is not None:            # its first sample keeps its sign (_signs)
            names = [demos.dof_names[c] for c in cols]
            lacking = [n for n in names if n not in reference.dof_names]
            if lacking:
                raise ValueError(f"reference: has no DoF {lacking} of the quaternion {names} "
                                 f"(its DoFs: {list(reference.dof_names)}); give the "
                                 "demonstrations whose quaternion DoFs have these names")
            ref = reference.trajectories[0][0, [reference.dof_names.index(n) for n in names]]
        for y in trajs:
            q = y[:, cols]
            q = q * _signs(q.to(torch.float64)).to(q.dtype)[:, None]
            if ref is None:
                ref = q[0]
            elif float(q[0] @ ref) < 0:
                q = -q
            y[:, cols] = q
    out = Demonstrations(trajs, demos.times, dof_names=demos.dof_names,
                         observed=demos.observed, labels=demos.labels,
                         sources=demos.sources, label_names=demos.label_names)
    if demos.filled is not None:
        out.filled = demos.filled
    return out


def check_unit_norm(demos: Demonstrations, cols: list) -> None:
    """Raise when the DoFs ``cols`` are not a unit quaternion in every sample of every demo.

    Args:
        demos: :class:`Demonstrations`.
        cols: 4 DoF indices.

    Raises:
        ValueError: naming the first demo and sample whose norm differs from 1 by more
            than :data:`GIVEN_NORM_TOLERANCE`, and its norm.
    """
    names = [demos.dof_names[c] for c in cols]
    for i, (t, y) in enumerate(zip(demos.times, demos.trajectories)):
        norm = y[:, cols].to(torch.float64).norm(dim=-1)
        bad = ~((norm - 1).abs() <= GIVEN_NORM_TOLERANCE)               # NaN: bad too
        bad = bad.nonzero().flatten()
        if bad.numel():
            k = int(bad[0])
            raise ValueError(f"dofs {names} are not a unit quaternion: {demos.describe(i)} "
                             f"sample {k} (t = {float(t[k]):.3f} s) has norm "
                             f"{float(norm[k]):.4g} ({bad.numel()} such samples in this demo); "
                             "give the 4 DoFs of each quaternion, normalized (a sign flip of "
                             "other DoFs would change them)")
