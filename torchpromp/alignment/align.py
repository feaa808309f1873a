"""Time alignment of demonstrations (Appendix of the paper, eqs. 25–27) and classic DTW.

Every demo is aligned to a *reference* demo: for each of the ``K = T_ref`` reference steps
we find a (fractional) sample index into the demo, the *warp* ``w(k)``, and the aligned
demo is the original linearly interpolated at those indices, ``(T_ref, D)``.

``method="smooth"`` (the paper's method, :mod:`.smooth`) fits a smooth, strictly
increasing warp by gradient descent on the cumulative absolute difference to the
reference (eq. 25). ``method="dtw"`` (:mod:`.dtw`) is classic dynamic time warping
(Sakoe and Chiba 1978), which repeats and skips samples (Fig. 21a of the paper).
"""

from __future__ import annotations

from ..data.demonstrations import Demonstrations
from .dtw import DTW_KEYWORDS, fit_dtw
from .smooth import SMOOTH_KEYWORDS, fit_smooth
from .warp import prepare_trajectories, warp_trajectory

__all__ = ["align"]

_METHODS = {"smooth": (SMOOTH_KEYWORDS, fit_smooth), "dtw": (DTW_KEYWORDS, fit_dtw)}


def align(trajectories, reference=0, method: str = "smooth", **kw):
    """Time-align demonstrations to a reference demo (Appendix of the paper).

    Args:
        trajectories: M arrays/tensors ``(T_i, D)`` (ragged) or a :class:`Demonstrations`.
        reference: index of the reference demo, a scalar int (negative indices allowed);
            its length ``T_ref`` and phase are the common clock.
        method: ``"smooth"`` — the paper's smooth monotone warp fitted by gradient descent
            (eqs. 25–27, :func:`smooth_warps`); or ``"dtw"`` — dynamic time warping
            (:func:`dtw_warps`).
        **kw: the keywords of the method. ``"smooth"``: those of :func:`smooth_warps`
            (``n_basis=12, n_iter=500, lr=0.1, dofs=None, normalize=True, loss="l1",
            init_shift=1e-3``); ``"dtw"``: those of :func:`dtw_warps` (``window=None,
            step_pattern="symmetric1", dofs=None, normalize=True``). Both take
            ``progress=True``: a ``tqdm`` bar (rank 0 only; see :mod:`torchpromp.progress`);
            ``progress=False`` turns it off. Another keyword raises ``TypeError``.

    Returns:
        ``(aligned, warps)``. ``warps``: M float64 tensors ``(T_ref,)``, for each reference step
        the fractional sample index into the original demo (strictly increasing for
        "smooth", non-decreasing with repeats for "dtw"). ``aligned``: the M demos
        interpolated at their warps, each ``(T_ref, D)``; for a :class:`Demonstrations` input,
        a new :class:`Demonstrations` whose demos all share the reference's time grid
        (``times[reference]``, same length and duration), with the same dof_names,
        observed, labels and sources. The caller's data is never modified.
    """
    if method not in _METHODS:
        raise ValueError(f"align: unknown method {method!r}; use 'smooth' or 'dtw'")
    allowed, fit = _METHODS[method]
    unknown = sorted(set(kw) - allowed)
    if unknown:
        raise TypeError(f"align: unexpected keyword(s) {unknown} for method={method!r}; "
                        f"allowed: {sorted(allowed)}")
    trajs, ref, names = prepare_trajectories(trajectories, reference)
    warps = fit(trajs, ref, names, **kw)
    aligned = [warp_trajectory(y, w) for y, w in zip(trajs, warps)]
    if isinstance(trajectories, Demonstrations):
        t_ref = trajectories.times[ref]
        aligned = Demonstrations(
            aligned, [t_ref.clone() for _ in aligned], dof_names=trajectories.dof_names,
            observed=trajectories.observed, labels=trajectories.labels,
            sources=trajectories.sources)
    return aligned, warps
