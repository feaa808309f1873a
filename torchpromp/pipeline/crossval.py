"""Batched fits on subsets of a data set and leave-one-out cross-validation.

* :func:`fit_subsets`: B models fitted on B subsets of one data set in *one* batched EM
  (``mask`` ``(B, M)`` of :func:`torchpromp.core.em.fit_from`); identical, up to rounding,
  to B separate :meth:`InteractionProMP.fit` calls on the subsets (tested to 1e-8);
* :func:`component_labels` (of :mod:`torchpromp.model.partition`): the majority ground-truth
  label of each component;
* :func:`loocv`: leave-one-out CV over the number of components (Fig. 11, 16): joint RMS,
  Cartesian end-effector error (eq. 23, with a robot model) and task recognition.

Recognition accuracy maps every mixture component to the majority ground-truth label of
the training demos it is responsible for (soft responsibilities, eq. 12); a query is
recognized correctly when its most probable component ``C`` (eq. 20) maps to its label, and
the *correct-task probability* is ``sum_k p(k | y*) [label(k) = label]``.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass

import numpy as np
import torch

from torchpromp.core.em import SCREENED_STARTS, fit_from, initialize
from torchpromp.core.em_result import final_log_resp, pooled_result
from torchpromp.core.exceptions import ComponentCollapseError, ConvergenceWarning
from torchpromp.core.phase import duration_log_std
from torchpromp.data.demonstrations import Demonstrations
from torchpromp.data.validation import check_integer
from torchpromp.model.fit_warnings import collect_degenerate
from torchpromp.model.interaction import InteractionProMP
from torchpromp.model.odd_recordings import odd_recordings, warn_left_out
from torchpromp.model.partition import component_labels, record_partition
from torchpromp.pipeline.metrics import cartesian_metrics_sets, mean_std, rms
from torchpromp.pipeline.prediction import observation_indices, per_demo, predict_inferred_each
from torchpromp.pipeline.progress import progress_bar
from torchpromp.pipeline.resources import MAX_BYTES, n_jobs_for, thread_map

__all__ = ["SubsetFits", "component_labels", "fit_subsets", "loocv"]

logger = logging.getLogger(__name__)


@dataclass
class SubsetFits:
    """Output of :func:`fit_subsets`.

    Attributes:
        models: B fitted models (None where the fit failed, see ``errors``).
        log_resp: ``(B, M, K)`` log-responsibilities of all M demos under each fitted model
            (rows of demos outside a subset are meaningful but not used in its fit).
        masks: ``(B, M)`` the subsets.
        errors: B strings, empty where the fit succeeded.
        degenerate: the degenerate-component messages of the fit on all the demos (the
            one that chooses ``"auto"`` regularization or is the warm start), collected
            instead of shown as warnings; None without that fit (numeric regularization,
            cold folds).
        left_out: the demos in other units than the others, left out of every subset as
            ``fit`` leaves them out (:func:`~torchpromp.model.odd_recordings.
            odd_recordings`; ``masks`` is 0 there).
    """

    models: list
    log_resp: torch.Tensor
    masks: torch.Tensor
    errors: list
    degenerate: list | None = None
    left_out: tuple = ()


def _full_data_fit(demos, proto, kw, warm):
    """``(choice, timing, full, degenerate)``: the fit on all the demos where the subsets
    need it (``"auto"`` regularization, chosen once there and preset on ``proto``, or a
    warm start), else Nones."""
    if not (proto.needs_selection() or warm):
        return None, None, None, None
    # "auto" regularization is chosen once, on all the demos, and used by every subset
    # (choosing it inside every fold would multiply the cost by the folds); the same
    # full-data fit is the warm start
    with collect_degenerate() as degenerate, warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        full = InteractionProMP(n_components=proto.n_components, **kw).fit(demos)
    choice = timing = None
    if proto.needs_selection():
        choice, timing = full.selected_values(), full.timing_scales()
        proto.preset_selection(choice, timing)
    return choice, timing, full, degenerate


def fit_subsets(demos: Demonstrations, masks, n_components: int, model_kwargs=None,
                max_bytes: int = MAX_BYTES, warm_start: bool = False) -> SubsetFits:
    """Fit one :class:`InteractionProMP` per subset of ``demos`` in one batched EM.

    Each row ``b`` of ``masks`` selects a training subset (a whole recording in other units
    than the others is left out of every subset, as ``fit`` leaves it out, with a warning;
    ``SubsetFits.left_out``); the result equals, up to
    rounding, ``InteractionProMP(n_components, **model_kwargs).fit(demos[subset_b])``:
    the same per-subset regularizers (``reg_covar``/``obs_noise`` scaled by the subset's
    variances), the same k-means++ seeding (a fresh generator seeded with
    ``random_state`` per subset) and restarts, then all ``B * n_init`` EM problems run
    together in :func:`torchpromp.core.em.fit_from` (chunked to ``max_bytes``).

    With ``warm_start=True`` every subset instead starts from the fit on *all* the demos
    (one fit, ``n_init`` restarts; with ``"auto"`` regularization it is the fit that
    chooses it anyway) and runs EM from there to convergence: a leave-one-out fold differs
    from the full data by one demo, so this takes a few iterations instead of ``n_init``
    k-means++ restarts. The result is a local optimum of the same EM objective, the one in
    the basin of the full-data solution (tested equal to a cold fit on a well-separated
    problem); it is not bit-identical to separate cold fits.

    Args:
        demos: M demonstrations.
        masks: ``(B, M)`` in {0, 1} (bool or float).
        n_components: K.
        model_kwargs: other :class:`InteractionProMP` arguments.
        max_bytes: memory budget of one batched EM call.
        warm_start: start every subset from the full-data fit (see above).

    Returns:
        :class:`SubsetFits`. A chunk whose EM fails (a collapsed component) is refitted
        subset by subset; a subset that still fails gets ``models[b] = None`` and its error.
    """
    kw = dict(model_kwargs or {})
    kw.pop("n_components", None)
    proto = InteractionProMP(n_components=n_components, **kw)
    warm = bool(warm_start) and proto.initial_guess() is None
    choice, timing, full, degenerate = _full_data_fit(demos, proto, kw, warm)
    proto.dof_names, proto.observed = list(demos.dof_names), list(demos.observed)
    shrink = proto.shrinkage_factor()
    masks = torch.as_tensor(np.asarray(masks, dtype=np.float64) if not isinstance(
        masks, torch.Tensor) else masks).to(dtype=proto.dtype, device=proto.device)
    if masks.ndim != 2 or masks.shape[1] != len(demos):
        raise ValueError(f"masks: expected (B, {len(demos)}), got {tuple(masks.shape)}")
    odd = odd_recordings(demos)          # left out of every subset, as fit leaves them out
    if odd:
        masks = masks.clone()
        masks[:, [i for i, _ in odd]] = 0.0
        for _, finding in odd if full is None else ():  # else the full fit has warned
            warn_left_out(finding, "every subset's fit")
    B, M = masks.shape
    K = n_components
    W = proto.project(demos)                                             # (M, d)
    d = W.shape[-1]
    shift = proto.data_shift(demos, W)
    sums = proto.data_sums_per_demo(demos, W, shift)                # (M, 3, 4D + DN)
    fold_sums = torch.einsum("bm,msc->bsc", masks, sums)
    raw_durations = demos.durations
    durations = raw_durations.to(dtype=proto.dtype, device=proto.device)
    regs = [proto.regularizers(fold_sums[b], shift) for b in range(B)]
    reg = torch.stack([r.reg for r in regs])                             # (B, d)
    dur = (masks @ durations) / masks.sum(-1)
    init = proto.initial_guess()
    if warm:
        init = (full.weights_, full.means_, full.covariances_)
    n_init = 1 if init is not None else proto.n_init
    runs = n_init if init is not None else n_init * SCREENED_STARTS   # the screened starts
    per = runs * K * d * d * 8 * 6 + runs * K * M * d * 8 * 4
    chunk = max(1, int(max_bytes // per))
    models, resps, errors = [None] * B, [None] * B, [""] * B

    def run(rows):
        R = len(rows)
        X = W[None].expand(R, M, d)
        # a fresh generator per subset: each starts exactly as a separate fit would
        start = initialize(X, masks[rows], K, reg[rows], [proto.generator() for _ in rows],
                           n_init, init, shrink)
        res = fit_from(start, X, masks[rows], reg[rows], max_iter=proto.max_iter,
                       tol=proto.tol, shrink=shrink, cholesky=False)
        res = pooled_result(res, masks[rows].sum(-1), proto.pooling_strength())
        lr = final_log_resp(res, X, masks[rows])
        for j, b in enumerate(rows):
            mdl = InteractionProMP(n_components=K, **kw).preset_selection(choice, timing)
            mdl.dof_names, mdl.observed = list(demos.dof_names), list(demos.observed)
            mdl.shrinkage_factor()
            train = masks[b].nonzero().flatten().tolist()
            mdl.set_em_result(res, regs[b], dur[b], index=j, warn=False,
                              duration_log_std=duration_log_std(raw_durations[train]))
            record_partition(mdl, demos, lr[j][train].exp(), rows=train)
            models[b], resps[b] = mdl, lr[j]

    n_eff = masks.sum(-1)
    for b in range(B):
        if n_eff[b] < K:
            errors[b] = (f"subset {b} has {int(n_eff[b])} demonstrations, fewer than the "
                         f"{K} mixture components")
    todo = [b for b in range(B) if not errors[b]]
    for s in range(0, len(todo), chunk):
        rows = todo[s:s + chunk]
        try:
            run(rows)
        except (ComponentCollapseError, torch.linalg.LinAlgError, ValueError) as err:
            if len(rows) == 1:
                errors[rows[0]] = str(err)
                continue
            for b in rows:
                try:
                    run([b])
                except (ComponentCollapseError, torch.linalg.LinAlgError, ValueError) as e2:
                    errors[b] = str(e2)
    nan = torch.full((M, K), math.nan, dtype=proto.dtype, device=proto.device)
    log_resp = torch.stack([r if r is not None else nan for r in resps])
    return SubsetFits(models, log_resp, masks, errors,
                      None if degenerate is None else list(degenerate),
                      tuple(i for i, _ in odd))


def _check_loocv_args(demos, n_components_list, mode, samples, fraction, n_obs) -> None:
    """A clear error for :func:`loocv`'s arguments, before any fit."""
    if not isinstance(demos, Demonstrations):
        raise TypeError(f"loocv: demos must be torchpromp.Demonstrations, got "
                        f"{type(demos).__name__}")
    if isinstance(n_components_list, (str, bytes)) or not hasattr(n_components_list,
                                                                   "__iter__"):
        raise TypeError(f"loocv: n_components_list must be a list of K values (e.g. [1, 2, "
                        f"3]), got {n_components_list!r}")
    if len(demos) < 2:
        raise ValueError(f"loocv: leave-one-out needs at least 2 demos, got {len(demos)}")
    if not demos.inferred:
        raise ValueError("loocv: every DoF is observed: set demos.observed to the DoFs given "
                         "at prediction time, so that there is something to predict")
    if mode not in ("map", "mixture"):
        raise ValueError(f"loocv: mode must be 'map' or 'mixture', got {mode!r}")
    if samples is None:
        observation_indices(2, fraction, None, n_obs)    # fraction and n_obs, before fitting


def loocv(demos: Demonstrations, n_components_list, model_kwargs=None, fraction: float = 1.0,
          robot=None, n_obs: int | None = None, samples=None, mode: str = "map",
          return_predictions: bool = False, max_bytes: int = MAX_BYTES,
          progress: bool = True, warm_start: bool = False, n_jobs: int | None = None):
    """Leave-one-out cross-validation over the number of mixture components (Fig. 11, 16).

    For each K, the M folds (train on M - 1 demos, test on the left-out one) are fitted as
    one batched EM (:func:`fit_subsets` with the ``(M, M)`` mask ``1 - I``); each fold's
    model predicts its left-out demo's inferred DoFs from the observed ones, all folds'
    priors stacked in batched calls (:func:`~torchpromp.pipeline.prediction.
    predict_inferred_each`, equal to one :func:`predict_inferred` per fold, with
    ``fraction``, ``n_obs``, ``samples``, ``mode``); the Cartesian metrics of all K are
    one forward-kinematics call.

    Args:
        demos: M demonstrations (``labels`` enable the recognition metrics).
        n_components_list: the K values.
        model_kwargs: other :class:`InteractionProMP` arguments.
        fraction: observed fraction of the left-out demo's samples.
        robot: optional :class:`~torchpromp.robotics.Robot` whose joints are the inferred
            DoFs: adds the Cartesian end-effector metrics (eq. 23).
        n_obs: condition on at most ``n_obs`` evenly spaced samples.
        samples: ``"last"`` or M index arrays (see
            :func:`~torchpromp.pipeline.prediction.observation_indices`).
        mode: ``"map"`` (component C, eq. 20) or ``"mixture"``.
        return_predictions: also return the predicted trajectories.
        max_bytes: memory budget of one batched call.
        progress: show a progress bar over the ``len(n_components_list) x M`` folds
            (see :mod:`torchpromp.pipeline.progress`).
        warm_start: start every fold's EM from the full-data fit (:func:`fit_subsets`):
            an order of magnitude faster, statistically equivalent, not bit-identical to
            separate cold fits (the default).
        n_jobs: the K values run in this many threads (None: 1; -1: one per CPU) at one
            intra-op thread (:func:`~torchpromp.pipeline.resources.thread_map`): the
            results equal a serial run at one intra-op thread bit for bit (tested);
            E2's LOOCV on the bundled toolbox ran 1.5-1.9x faster with 2 jobs on 2 cores.

    Returns:
        JSON-serializable dict; lists aligned with ``n_components``:
        ``rms``/``rms_std`` (mean/std over folds of the per-fold joint RMS, units of the
        inferred DoFs, rad), ``rms_per_fold`` (lists); with ``robot``:
        ``cartesian_error``/``_std`` (time-averaged eq. 23 [m]), ``cartesian_rms``/``_std``,
        ``final_cartesian_error``/``_std``; with labels: ``recognition_accuracy`` and
        ``correct_prob`` (mean p of the correct task); ``n_failed`` folds per K;
        ``n_failed`` counts the fold of a recording in other units (left out of every
        fold's training and not predicted, its metrics NaN);
        ``degenerate``: per K, the :class:`~torchpromp.DegenerateComponentWarning`
        messages of its fit on all the demos (logged at INFO, not shown as warnings: a
        candidate K the caller may not choose), or None where no such fit ran (numeric
        regularization without ``warm_start``).
        With ``return_predictions``: ``(dict, {K: M predicted (T_i, Q) trajectories})``
        (None for a failed fold).
    """
    _check_loocv_args(demos, n_components_list, mode, samples, fraction, n_obs)
    M = len(demos)
    masks = 1.0 - torch.eye(M, dtype=torch.float64)
    ks = [check_integer("n_components", k, 1) for k in n_components_list]
    # the folds condition at known phases: no timing temperature to choose (unless given)
    model_kwargs = {"timing_temperature": 1.0, **(model_kwargs or {})}
    out: dict = {"n_components": ks, "n_folds": M, "fraction": fraction, "n_obs": n_obs,
                 "mode": mode}
    keys = ["rms"] + (["cartesian_error", "cartesian_rms", "final_cartesian_error"]
                      if robot is not None else [])
    if demos.labels is not None:
        keys += ["recognition_accuracy", "correct_prob"]
    for k in keys:
        out[k], out[k + "_std"], out[k + "_per_fold"] = [], [], []
    out["n_failed"] = []
    out["degenerate"] = []
    truths = [y[:, demos.inferred] for y in demos.trajectories]
    smp = None if samples is None else per_demo(samples, M)
    bar = progress_bar(len(ks) * M, "LOOCV", enabled=progress, unit="fold")

    def one_k(K):
        """The M folds of one K: (per-fold metrics, failed folds, M predictions)."""
        per = {k: torch.full((M,), math.nan, dtype=torch.float64) for k in keys}
        try:
            fits = fit_subsets(demos, masks, K, model_kwargs, max_bytes, warm_start)
        except (ComponentCollapseError, torch.linalg.LinAlgError) as err:  # the choice's fit
            logger.warning("LOOCV K=%d: every fold failed (%s)", K, err)
            bar.update(M)
            return per, M, [None] * M, None
        for msg in fits.degenerate or []:
            logger.info("LOOCV K=%d: %s", K, msg)
        for b in fits.left_out:              # a recording in other units is not predicted
            fits.models[b] = None
            fits.errors[b] = f"{demos.describe(b)} is in other units: left out"
        ok = [b for b in range(M) if fits.models[b] is not None]
        preds = {}
        if ok:
            # every fold's model predicts its left-out demo, all folds in batched calls
            p = predict_inferred_each([fits.models[b] for b in ok], demos[ok], fraction,
                                      samples=None if samples is None else [smp[b] for b in ok],
                                      n_obs=n_obs, mode=mode, max_bytes=max_bytes)
            for j, b in enumerate(ok):
                preds[b] = (p.mean[j], p.probs[j])
                per["rms"][b] = float(rms(p.mean[j], truths[b]))
        bar.set_postfix_str(f"K={K}")
        bar.update(M)
        if len(ok) < M:
            logger.warning("LOOCV K=%d: %d of %d folds failed (%s)", K, M - len(ok), M,
                           next(e for e in fits.errors if e))
        if demos.labels is not None and ok:
            lab_map = component_labels(fits.log_resp, fits.masks, demos.labels).cpu()
            for b in ok:
                lm, pr = lab_map[b], preds[b][1].cpu()
                true = int(demos.labels[b])
                per["recognition_accuracy"][b] = float(lm[int(pr.argmax())] == true)
                per["correct_prob"][b] = float(pr[lm == true].sum())
        logger.debug("LOOCV K=%d: joint RMS %.4g", K, float(mean_std(per["rms"])[0]))
        return (per, M - len(ok), [preds[b][0] if b in preds else None for b in range(M)],
                fits.degenerate)

    jobs = n_jobs_for(n_jobs, len(ks))
    # with several jobs the largest K (the longest task) first
    order = sorted(range(len(ks)), key=lambda i: -ks[i]) if jobs > 1 else range(len(ks))
    done = dict(zip(order, thread_map(lambda i: one_k(ks[i]), order, jobs)))
    pers = [done[i][0] for i in range(len(ks))]
    out["n_failed"] = [done[i][1] for i in range(len(ks))]
    out["degenerate"] = [done[i][3] for i in range(len(ks))]
    pred_lists = [done[i][2] for i in range(len(ks))]
    bar.close()
    if robot is not None:
        # the forward kinematics of all K's predictions and of the truths in one call
        for per, cm in zip(pers, cartesian_metrics_sets(robot, pred_lists, truths)):
            for name, key in (("mean", "cartesian_error"), ("rms", "cartesian_rms"),
                              ("final", "final_cartesian_error")):
                per[key] = cm[name].cpu().double()     # NaN where the fold failed
    for per in pers:
        for k in keys:
            m, s = mean_std(per[k])
            out[k].append(m)
            out[k + "_std"].append(s)
            out[k + "_per_fold"].append(per[k].tolist())
    return (out, dict(zip(ks, pred_lists))) if return_predictions else out
