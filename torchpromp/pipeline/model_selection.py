"""Choosing the number of mixture components K (Sect. 4.3, Fig. 11; Sect. 4.5, Fig. 16).

Two criteria, both computed for every candidate K:

* ``"loocv"`` (default): leave-one-out cross-validation of the *task the library is for* --
  each fold's mixture predicts the left-out demo's inferred DoFs from its observed ones
  (:func:`torchpromp.pipeline.crossval.loocv`); the score is the mean joint RMS over folds
  (units of the inferred DoFs). The rule fixed in advance (E2): the smallest K whose mean
  RMS is within ``tolerance`` (5 %) of the best -- fewer components when more do not
  predict measurably better.
* ``"bic"``: the Bayesian information criterion of the demos' weight vectors under a
  mixture fitted on all demos (:meth:`InteractionProMP.bic`, scikit-learn's formula);
  the smallest BIC wins. Fast (K fits instead of K x M), but it scores the density of the
  weights, not the prediction, and in D*N dimensions with few demos it penalizes full
  covariances so heavily that it tends to choose small K.

:func:`loocv_score` is the LOOCV score of one fitted model's configuration: ``train.py``
records it for its training demos (``loocv_rms``), and the table that ends a
``-m model.n_components=...`` sweep marks the K that the same rule chooses.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import warnings

import numpy as np

from ..core.exceptions import (
    ConvergenceWarning,
    DegenerateComponentWarning,
    LabelDisagreementWarning,
    user_stacklevel,
)
from ..data.demonstrations import Demonstrations
from ..model.fit_warnings import collect_degenerate
from ..model.interaction import InteractionProMP
from ..model.odd_recordings import leave_out_odd
from ..model.params import check_integer
from ..model.regularization_choice import repeated_choice
from .crossval import loocv

__all__ = ["DEFAULT_TOLERANCE", "LOOCV_MAX_DEMOS", "MAX_DEFAULT_CANDIDATE", "ComponentSelection",
           "check_tolerance", "default_candidates", "loocv_score", "select_n_components",
           "smallest_within_tolerance", "training_loocv"]

logger = logging.getLogger(__name__)

#: the LOOCV rule: the smallest K whose score is within 5 % of the best one
DEFAULT_TOLERANCE = 0.05

#: train.py computes :func:`loocv_score` of at most this many training demos by default
#: (its cost grows with their square: 160 demos take 30 s)
LOOCV_MAX_DEMOS = 200


@dataclasses.dataclass
class ComponentSelection:
    """The chosen K and the whole curve.

    Attributes:
        n_components: the chosen K.
        candidates: the K values tried, ``(C,)``.
        scores: ``(C,)`` the criterion per K (LOOCV: mean joint RMS, lower is better; BIC:
            lower is better); NaN where every fit of that K failed.
        scores_std: ``(C,)`` standard deviation over folds (LOOCV) or None (BIC).
        method: ``"loocv"`` or ``"bic"``.
        details: the raw result of :func:`~torchpromp.pipeline.crossval.loocv` (or the
            per-K log-likelihoods for BIC).
    """

    n_components: int
    candidates: list
    scores: list
    scores_std: list | None
    method: str
    details: dict

    def table(self) -> str:
        """A plain-text table of the curve with the chosen K marked, and the number of
        components with too few demos for their covariance per K (``thin``; ``-`` where
        no fit on all the demos ran to count them)."""
        thin = self.details.get("degenerate") or [None for _ in self.candidates]
        rows = [f"{'K':>3}  {self.method:>10}" + ("  std" if self.scores_std else "")
                + "  thin"]
        for i, k in enumerate(self.candidates):
            s = f"{k:>3}  {self.scores[i]:>10.4g}"
            if self.scores_std:
                s += f"  {self.scores_std[i]:.3g}"
            s += f"  {'-' if thin[i] is None else len(thin[i]):>4}"
            rows.append(s + ("  <- chosen" if k == self.n_components else ""))
        return "\n".join(rows)


def check_tolerance(tolerance) -> None:
    """Refuse a tolerance of the selection rule that is not a finite number >= 0.

    Args:
        tolerance: the relative tolerance (e.g. 0.05).

    Raises:
        TypeError: a bool. ValueError: negative, NaN, inf or not a number.
    """
    if isinstance(tolerance, bool):
        raise TypeError(f"tolerance must be a number >= 0 (e.g. 0.05), got {tolerance!r}")
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance)
            and tolerance >= 0):
        raise ValueError(f"tolerance must be a number >= 0, got {tolerance!r}")


def smallest_within_tolerance(candidates, scores, tolerance: float = DEFAULT_TOLERANCE) -> int:
    """The smallest candidate whose score is within ``tolerance`` of the best (lowest).

    Args:
        candidates: ``(C,)`` the K values, increasing.
        scores: ``(C,)`` lower-is-better scores (NaN = failed, never chosen).
        tolerance: relative tolerance (>= 0).

    Returns:
        the chosen K.
    """
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(s) != len(candidates):
        raise ValueError(f"smallest_within_tolerance: {len(s)} scores for {len(candidates)} "
                         f"candidates")
    check_tolerance(tolerance)
    if not np.isfinite(s).any():
        raise ValueError("every candidate failed: no score to choose from")
    best = np.nanmin(s)
    for k, r in zip(candidates, s):
        if np.isfinite(r) and r <= best + tolerance * abs(best):
            return int(k)
    return int(candidates[int(np.nanargmin(s))])  # pragma: no cover - unreachable


#: the largest K the default candidates go up to
MAX_DEFAULT_CANDIDATE = 8


def default_candidates(n_demos: int, method: str = "loocv") -> list:
    """The K tried when none are given: 1 .. ``MAX_DEFAULT_CANDIDATE``, at most half the
    demos each model is fitted on (``n_demos - 1`` for LOOCV), so that a component has two
    demos on average; at least ``[1]``."""
    fitted = n_demos - 1 if method == "loocv" else n_demos
    return list(range(1, max(1, min(MAX_DEFAULT_CANDIDATE, fitted // 2)) + 1))


def select_n_components(demos: Demonstrations, candidates=None, method: str = "loocv",
                        model_kwargs: dict | None = None, fraction: float = 1.0,
                        tolerance: float = DEFAULT_TOLERANCE, n_obs: int | None = None,
                        progress: bool = True, n_jobs: int | None = None) -> ComponentSelection:
    """Choose the number of mixture components K from unlabeled demos.

    Args:
        demos: M demonstrations with their ``observed`` DoFs set.
        candidates: the K values to try (each an int >= 1, at most M - 1 for LOOCV);
            default :func:`default_candidates` (1 .. 8, at most half the demos of a fit).
        method: ``"loocv"`` (predict the inferred DoFs of each left-out demo, smallest K
            within ``tolerance`` of the best mean RMS) or ``"bic"`` (smallest BIC of a fit
            on all demos).
        model_kwargs: other :class:`~torchpromp.InteractionProMP` arguments (``n_basis``,
            ...), the same for every K.
        fraction: LOOCV: observed fraction of the left-out demo's samples.
        tolerance: LOOCV: relative tolerance of the rule.
        n_obs: LOOCV: condition on at most this many evenly spaced samples.
        progress: show progress bars.
        n_jobs: LOOCV: the K values in this many threads (None: 1, -1: every CPU; see
            :func:`~torchpromp.pipeline.crossval.loocv`); the result is the same.

    Returns:
        :class:`ComponentSelection` (``.n_components``, the curve, ``.table()``).
    """
    if method not in ("loocv", "bic"):
        raise ValueError(f"method must be 'loocv' or 'bic', got {method!r}")
    if not isinstance(demos, Demonstrations):
        raise TypeError(f"demos must be Demonstrations, got {type(demos).__name__}")
    # a whole recording in other units is left out of every fit, as InteractionProMP.fit
    # leaves it out (the LOOCV folds are batched EMs over the demos given to them)
    demos, _ = leave_out_odd(demos, None, None, "leave_out")
    defaulted = candidates is None
    if defaulted:
        candidates = default_candidates(len(demos), method)
    if isinstance(candidates, (str, bytes)) or not hasattr(candidates, "__iter__"):
        raise TypeError(f"candidates must be a list of K values (e.g. [1, 2, 3]), got "
                        f"{candidates!r}")
    check_tolerance(tolerance)
    if n_obs is not None:
        check_integer("n_obs", n_obs, 1)
    ks = sorted({check_integer("candidates", k, 1) for k in candidates})
    if not ks:
        raise ValueError("candidates is empty")
    M = len(demos)
    limit = M - 1 if method == "loocv" else M
    if ks[-1] > limit:
        raise ValueError(f"K={ks[-1]} is too large for {M} demos ({method} fits on "
                         f"{limit} demos per model)")
    if not demos.inferred:
        raise ValueError("every DoF is observed: set demos.observed to the DoFs that are "
                         "given at prediction time, so that there is something to infer")
    # the fits only score K: no timing temperature to choose (unless given)
    kw = {"timing_temperature": 1.0, **(model_kwargs or {})}
    if method == "loocv":
        res = loocv(demos, ks, kw, fraction=fraction, n_obs=n_obs, progress=progress,
                    n_jobs=n_jobs)
        scores, std = list(res["rms"]), list(res["rms_std"])
        chosen = smallest_within_tolerance(ks, scores, tolerance)
        sel = ComponentSelection(chosen, ks, scores, std, "loocv", res)
    else:
        scores, lls, degenerate = [], [], []
        for K in ks:
            try:
                with collect_degenerate() as notes:
                    m = InteractionProMP(K, **kw).fit(demos)
            except (ValueError, RuntimeError) as err:     # a collapsed / failed fit
                logger.warning("BIC K=%d: fit failed (%s)", K, err)
                scores.append(math.nan)
                lls.append(math.nan)
                degenerate.append([])
                continue
            for msg in notes:
                logger.info("BIC K=%d: %s", K, msg)
            degenerate.append(notes)
            scores.append(m.bic(demos))
            lls.append(m.score(demos))
        s = np.asarray(scores)
        if not np.isfinite(s).any():
            raise ValueError("every candidate failed: no score to choose from")
        chosen = int(ks[int(np.nanargmin(s))])
        sel = ComponentSelection(chosen, ks, scores, None, "bic",
                                 {"mean_log_likelihood": lls, "degenerate": degenerate})
    # only the chosen K's thin components are the user's concern (the others were
    # candidates, logged above); without a full-data fit of it (numeric regularization),
    # one is run to count them
    c = ks.index(sel.n_components)
    if sel.details["degenerate"][c] is None:
        try:
            with collect_degenerate() as notes, warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                InteractionProMP(sel.n_components, **kw).fit(demos)
            sel.details["degenerate"][c] = notes
        except (ValueError, RuntimeError) as err:          # a collapsed fit: no count
            logger.info("select_n_components: the fit of K=%d on all demos failed (%s)",
                        sel.n_components, err)
    for msg in sel.details["degenerate"][c] or []:
        warnings.warn(f"select_n_components chose K={sel.n_components}: {msg}",
                      DegenerateComponentWarning, stacklevel=user_stacklevel())
    # the candidates' fits compared with the demos' labels: only the chosen K's is said
    for K, notes in zip(ks, sel.details["degenerate"]):
        for msg in getattr(notes, "label_messages", []):
            if K != sel.n_components:
                logger.info("select_n_components, candidate K=%d: %s", K, msg)
            elif K == 1:
                n_labels = len(set(demos.labels.tolist()))
                warnings.warn(f"select_n_components ({method}) chose K=1 for demos of "
                              f"{n_labels} labelled tasks: one Interaction ProMP for all of "
                              "them (no task to recognize). BIC favours small K with few "
                              "demos; method='loocv' scores the predictions instead",
                              LabelDisagreementWarning, stacklevel=user_stacklevel())
            else:
                warnings.warn(f"select_n_components chose K={K}: {msg}",
                              LabelDisagreementWarning, stacklevel=user_stacklevel())
    if defaulted and len(ks) == 1:
        logger.info("select_n_components (%s): with %d demos only K=1 was tried (each fit "
                    "needs two demos per component; candidates=[...] tries others)", method,
                    len(demos))
    logger.log(logging.INFO if len(ks) > 1 else logging.DEBUG,  # one K: nothing chosen
               "select_n_components (%s): K=%d\n%s", method, sel.n_components, sel.table())
    return sel


def loocv_score(model: InteractionProMP, demos: Demonstrations, fraction: float = 1.0,
                progress: bool = True) -> dict:
    """The LOOCV score of :func:`select_n_components` for a fitted model's configuration.

    Each of the M folds refits ``model``'s configuration (:meth:`InteractionProMP.get_params`,
    its K included) on the other M - 1 demos and predicts the left-out demo's inferred DoFs
    from the first ``fraction`` of its observed ones; equal to
    ``select_n_components(demos, [K], model_kwargs=..., fraction=fraction).scores[0]``.

    Args:
        model: an :class:`~torchpromp.InteractionProMP` (only its constructor arguments
            are used).
        demos: the M >= 2 demonstrations to cross-validate on, with inferred DoFs.
        fraction: observed fraction of the left-out demo's samples.
        progress: show the folds' progress bar.

    Returns:
        ``{"rms": mean joint RMS over folds, "rms_std": its standard deviation}`` (units of
        the inferred DoFs). The folds' warnings about these demos (degenerate components,
        recordings in other units, convergence) are not repeated: fitting ``model`` on
        them gave them.

    Raises:
        ValueError: fewer than 2 demos, nothing inferred, or every fold failed.
    """
    kw = model.get_params()
    k = kw.pop("n_components")
    if kw.get("timing_temperature") == "auto":      # scoring K: no temperature to choose
        kw.pop("timing_temperature")
    if len(demos) < 2:
        raise ValueError(f"leave-one-out needs at least 2 demos, got {len(demos)}")
    with warnings.catch_warnings():
        # the fit of ``model`` on these demos has said this already (train.py)
        warnings.simplefilter("ignore", DegenerateComponentWarning)
        warnings.simplefilter("ignore", ConvergenceWarning)
        warnings.filterwarnings("ignore", message=".*in other units", category=UserWarning)
        sel = select_n_components(demos, [k], model_kwargs=kw, fraction=fraction,
                                  progress=progress)
    if not math.isfinite(sel.scores[0]):
        raise ValueError(f"every leave-one-out fit of K={k} failed")
    return {"rms": float(sel.scores[0]), "rms_std": float(sel.scores_std[0])}


def training_loocv(model: InteractionProMP, train: Demonstrations, fraction: float,
                   enabled: bool, max_demos: int, use_labels: bool, progress: bool):
    """``train.py``'s LOOCV score of its training demos (:func:`loocv_score`), or None with
    a log line saying why not.

    Args:
        model: the fitted model (its configuration is refitted in each fold).
        train: the training demos.
        fraction: observed fraction of each left-out demo.
        enabled: the ``loocv`` config key.
        max_demos: ``loocv_max_demos``: above it the score is skipped (its cost grows with
            the square of the demos).
        use_labels: ``use_labels``: the folds' refits would start from k-means, so the
            score would not be this model's; skipped.
        progress: show the folds' progress bar.

    Returns:
        :func:`loocv_score`'s dict, or None.
    """
    if not enabled:
        return None
    if use_labels:
        logger.info("no leave-one-out score: use_labels=true, and its refits would start "
                    "from k-means (the number of components is the number of labels)")
        return None
    if len(train) > max_demos:
        logger.info("no leave-one-out score: %d training demos > loocv_max_demos=%d (its "
                    "cost grows with the square of the demos; raise it to compute it)",
                    len(train), max_demos)
        return None
    try:                                  # the score of tp.select_n_components, this K
        with repeated_choice():           # its full-data fit repeats the logged choice
            return loocv_score(model, train, fraction, progress=progress)
    except ValueError as err:
        logger.warning("no leave-one-out score of the training demos: %s", err)
        return None
