"""Prediction quality: does conditioning help, and is the predicted uncertainty calibrated?

For every test demo the model is conditioned on the demo's observed (human) DoFs at its
first ``observed_fraction`` of samples, at the demo's own phases, and predicts the inferred
(robot) DoFs at all of the demo's phases. Three predictors are compared on the same demo:

* *conditioned*: the posterior mean of the recognized component C (eq. 19-20);
* *prior*: the prior mean of that same component C (what conditioning adds is the difference);
* *nearest neighbour*: :class:`torchpromp.baselines.NearestNeighbor`, the training demo whose
  observed part is closest to the observations, replayed (the paper's database lookup).

RMS is taken over all time steps and inferred DoFs of a demo and averaged over demos.
Coverage of the central band at level ``a`` is the fraction of (time step, inferred DoF)
entries of the truth inside ``mean +- z_a * std`` with ``z_a = Phi^-1((1 + a) / 2)``,
pooled over the test demos. When :meth:`Posterior.trajectory` accepts ``predictive=True``
(a distribution that includes the observation noise), that one is used for the coverage
(``"predictive"`` in the result's ``uncertainty``), otherwise the distribution of the
trajectory mean (``"latent"``).

* :func:`evaluate_quality` -- fit on ``train``, evaluate on ``test``;
* :func:`fitted_quality` -- the same measures for a model already fitted (a checkpoint);
* :func:`loo_quality` -- leave-one-out over one data set (M fits);
* :func:`combine_quality` -- pool the per-demo results of several evaluations (e.g. the
  LASA shapes) into one set of aggregates.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Iterable, Mapping, Sequence

import numpy as np
import torch

from torchpromp.baselines.nearest_neighbor import NearestNeighbor
from torchpromp.data.demonstrations import Demonstrations
from torchpromp.data.validation import check_number, labels_by_name
from torchpromp.pipeline.metrics import rms
from torchpromp.pipeline.quality_checks import check_same_dofs, check_scoring, check_sets

__all__ = ["combine_quality", "evaluate_quality", "fitted_quality", "loo_quality",
           "z_values"]

#: keys of the per-demo arrays (length n_test) of a result
_PER_DEMO = ("rms_conditioned_per_demo", "rms_prior_per_demo", "rms_nn_per_demo",
             "inside_per_demo", "entries_per_demo", "correct_per_demo", "component_per_demo",
             "n_components_per_demo", "phase_bins_per_demo")

#: the phase bins of ``coverage_by_phase`` / ``width_by_phase``: fifths of the movement
PHASE_BINS = 5

#: samples per train demo used to map components to labels (recognition accuracy)
LABEL_SAMPLES = 25


def z_values(levels: Sequence[float]) -> torch.Tensor:
    """``(L,)`` half-widths, in standard deviations, of the central normal bands at ``levels``.

    Args:
        levels: a non-empty sequence of ``L`` levels in (0, 1), e.g. ``(0.5, 0.9, 0.95)``.
    """
    if isinstance(levels, (str, bytes)) or not isinstance(levels, Iterable):
        raise TypeError(f"levels must be a sequence of levels in (0, 1), e.g. (0.5, 0.9), "
                        f"got {levels!r}")
    levels = list(levels)
    if not levels:
        raise ValueError("levels is empty: give at least one level in (0, 1), e.g. (0.9,)")
    for a in levels:
        check_number("levels", a, 0.0, 1.0, lower_open=True, upper_open=True)
    lv = torch.as_tensor([float(a) for a in levels], dtype=torch.float64)
    if not ((lv > 0) & (lv < 1)).all():
        raise ValueError(f"levels must be in (0, 1), got {list(levels)}")
    return torch.distributions.Normal(0.0, 1.0).icdf((1.0 + lv) / 2.0).to(torch.float64)


def _supports_predictive(post) -> bool:
    try:
        return "predictive" in inspect.signature(post.trajectory).parameters
    except (TypeError, ValueError):
        return False


def _thin(T: int, n: int | None) -> torch.Tensor:
    """At most ``n`` evenly spaced sample indices of ``0 .. T-1`` (first and last kept)."""
    if n is None or T <= n:
        return torch.arange(T)
    return torch.linspace(0, T - 1, int(n), dtype=torch.float64).round().long()


def _component_labels(model, train: Demonstrations,
                      label_samples: int | None = LABEL_SAMPLES) -> torch.Tensor | None:
    """``(K,)`` the majority train label of the demos each component is most responsible for.

    Recognition (``model.recognize``) on each train demo's whole observed trajectory, thinned
    to ``label_samples`` evenly spaced samples over the whole demo (None: every sample;
    conditioning costs grow with the number of observation rows); a component responsible
    for no train demo gets the label with the largest summed probability ``p(k | y)`` (so
    every component maps to some label).
    """
    if train.labels is None:
        return None
    probs = []
    for z, y in zip(train.phases(), train.trajectories):
        idx = _thin(y.shape[0], label_samples)
        probs.append(model.recognize(z[idx], y[idx][:, train.observed]).reshape(-1))
    probs = torch.stack(probs)                                                   # (M, K)
    labels = train.labels
    n_lab = int(labels.max()) + 1
    onehot = torch.nn.functional.one_hot(labels, n_lab).to(probs.dtype)          # (M, L)
    hard = torch.nn.functional.one_hot(probs.argmax(-1), probs.shape[-1]).to(probs.dtype)
    counts = hard.T @ onehot                                                     # (K, L)
    soft = probs.T @ onehot                                                      # (K, L)
    # majority of hard counts; ties and empty components broken by the soft sums
    score = counts * (soft.sum() + 1.0) + soft
    return score.argmax(-1)


def _make_model(model_factory: Callable, train: Demonstrations):
    """``model_factory(train)`` when the factory has a required positional parameter, else
    ``model_factory()`` (so ``functools.partial(tp.InteractionProMP, n_components=2)``,
    whose parameters all have defaults, is called without one).

    A factory that takes the training demos can choose settings from them alone (e.g. the
    number of components by :func:`torchpromp.select_n_components`), so that in
    :func:`loo_quality` the choice never sees the left-out demo.
    """
    if not isinstance(model_factory, type) and hasattr(model_factory, "fit") and \
            hasattr(model_factory, "condition"):
        raise TypeError(
            f"model_factory must be a callable that returns an unfitted model, got the "
            f"model {type(model_factory).__name__} itself; pass e.g. "
            f"functools.partial(tp.InteractionProMP, n_components=2)")
    if not callable(model_factory):
        raise TypeError(f"model_factory must be a callable that returns an unfitted model, "
                        f"got {model_factory!r}")
    try:
        params = inspect.signature(model_factory).parameters.values()
    except (TypeError, ValueError):                    # builtins without a signature
        model = model_factory()
    else:
        takes = any(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
                    and p.default is p.empty for p in params)
        model = model_factory(train) if takes else model_factory()
    if not all(hasattr(model, a) for a in ("fit", "condition", "trajectory")):
        raise TypeError(f"model_factory returned {type(model).__name__}, not a model with "
                        f"fit, condition and trajectory (e.g. tp.InteractionProMP)")
    return model


def _evaluate(train, test, model_factory, observed_fraction, levels,
              label_samples=LABEL_SAMPLES, fit_params=None) -> dict:
    """Fit once, and the raw per-demo numbers of the test demos (before aggregation)."""
    check_sets(train, test, observed_fraction, label_samples)
    if fit_params is not None and not isinstance(fit_params, Mapping):
        raise TypeError(f"fit_params must be a dict of keyword arguments of fit, e.g. "
                        f"{{'labels': True}}, got {type(fit_params).__name__}")
    if isinstance(levels, Iterable) and not isinstance(levels, (str, bytes)):
        levels = list(levels)                 # (a generator is read once)
    zs = z_values(levels)
    model = _make_model(model_factory, train)
    model.fit(train, **dict(fit_params or {}))
    return _score(model, train, test, observed_fraction, levels, zs, label_samples)


def _score(model, train, test, observed_fraction, levels, zs, label_samples) -> dict:
    """The raw per-demo numbers of a fitted model on ``test`` (``train``: the demos it was
    fitted on, for the nearest neighbour and the component labels; None: neither)."""
    nn = NearestNeighbor().fit(train) if train is not None else None
    comp_label = (_component_labels(model, train, label_samples)
                  if train is not None and test.labels is not None else None)
    obs, inf = list(test.observed), list(model.inferred)
    named = labels_by_name(train, test)        # by name: the two sets' indices may differ
    rows = {k: [] for k in _PER_DEMO}
    uncertainty = None
    lv = [float(a) for a in levels]
    z95 = zs[lv.index(0.95)] if 0.95 in lv else zs[-1]      # the band of coverage_by_phase
    for i, (z, y) in enumerate(zip(test.phases(), test.trajectories)):
        T = y.shape[0]
        n = max(1, round(float(observed_fraction) * T))
        post = model.condition(z[:n], y[:n, obs])
        predictive = _supports_predictive(post)
        uncertainty = "predictive" if predictive else "latent"
        dist = (post.trajectory(z, dofs=inf, predictive=True) if predictive
                else post.trajectory(z, dofs=inf))
        truth = y[:, inf]                                                    # (T, Q)
        mean, std = dist.mean, dist.std
        C = int(post.component)
        prior_mean = model.trajectory(z, dofs=inf).mean[C]                   # (T, Q)
        rows["rms_conditioned_per_demo"].append(float(rms(mean, truth)))
        rows["rms_prior_per_demo"].append(float(rms(prior_mean, truth)))
        rows["rms_nn_per_demo"].append(
            float(rms(nn.predict(z[:n], y[:n, obs], z), truth)) if nn is not None else math.nan)
        err = (truth - mean).abs()[None]                                     # (1, T, Q)
        inside = (err <= zs[:, None, None] * std[None]).flatten(1).sum(-1)   # (L,)
        rows["inside_per_demo"].append(inside.tolist())
        rows["entries_per_demo"].append(int(truth.numel()))
        rows["phase_bins_per_demo"].append(_phase_bins(z, err[0], std, z95))
        rows["component_per_demo"].append(C)
        rows["n_components_per_demo"].append(int(model.n_components))
        if comp_label is not None and test.labels is not None:
            a, b = int(comp_label[C]), int(test.labels[i])
            same = a >= 0 and train.label_names[a] == test.label_names[b] if named else a == b
            rows["correct_per_demo"].append(float(same))
        else:
            rows["correct_per_demo"].append(float("nan"))
    rows["levels"] = [float(a) for a in levels]
    rows["uncertainty"] = uncertainty
    rows["n_train"] = len(train) if train is not None else 0
    rows["n_test"] = len(test)
    rows["n_fits"] = 1
    return rows


def _phase_bins(z, err, std, zmax) -> list:
    """Per fifth of the phase: ``[entries, inside the band of z std, sum std^2, sum err^2]``."""
    b = (z * PHASE_BINS).long().clamp(0, PHASE_BINS - 1)[:, None].expand_as(err).reshape(-1)
    cols = torch.stack([torch.ones_like(err), (err <= zmax * std).to(err.dtype), std.pow(2),
                        err.pow(2)], -1).reshape(-1, 4)
    return torch.zeros(PHASE_BINS, 4, dtype=err.dtype, device=err.device).index_add_(
        0, b, cols).cpu().tolist()


def fitted_quality(model, test: Demonstrations, train: Demonstrations | None = None,
                   observed_fraction: float = 0.5,
                   levels: Sequence[float] = (0.5, 0.9, 0.95),
                   label_samples: int | None = LABEL_SAMPLES) -> dict:
    """The measures of :func:`evaluate_quality` for a model that is already fitted (e.g. a
    loaded checkpoint): conditioned vs. prior vs. nearest-neighbour RMS and band coverage.

    Args:
        model: a fitted :class:`~torchpromp.InteractionProMP`.
        test: the demos to predict (the model's DoFs and observed DoFs), trajectories
            ``(T_i, D)``.
        train: the demos the model was fitted on: the nearest neighbour's database and
            the map from components to labels. None: ``rms_nn`` and ``ratio_nn`` are NaN
            and there is no ``recognition_accuracy``. Scoring the training demos
            themselves with ``train`` given makes the nearest neighbour exact (each demo
            finds itself).
        observed_fraction: each test demo is observed on its first
            ``max(1, round(observed_fraction * T_i))`` samples.
        levels: ``(L,)`` central band levels for the coverage.
        label_samples: as in :func:`evaluate_quality`.

    Returns:
        the keys of :func:`evaluate_quality`.
    """
    if not isinstance(test, Demonstrations) or not (train is None or
                                                    isinstance(train, Demonstrations)):
        raise TypeError("fitted_quality: test (and train, when given) must be "
                        "torchpromp.Demonstrations")
    if not callable(getattr(model, "check_fitted", None)):
        raise TypeError(f"fitted_quality: model must be a fitted torchpromp.InteractionProMP, "
                        f"got {type(model).__name__}")
    model.check_fitted()
    for name, demos in (("test", test), ("train", train)):
        if demos is not None:
            check_same_dofs("fitted_quality: the demos must have the model's DoFs",
                             f"the {name} demos", demos, "the model", model)
    check_scoring(test, observed_fraction, label_samples)
    if isinstance(levels, Iterable) and not isinstance(levels, (str, bytes)):
        levels = list(levels)
    zs = z_values(levels)
    return _aggregate(_score(model, train, test, observed_fraction, levels, zs,
                             label_samples))


def _aggregate(rows: dict) -> dict:
    """Per-demo numpy arrays and the aggregates of :func:`evaluate_quality`."""
    out = {k: np.asarray(rows[k], dtype=np.float64) for k in _PER_DEMO}
    for k in ("component_per_demo", "n_components_per_demo"):
        out[k] = out[k].astype(np.int64)
    levels = list(rows["levels"])
    inside = out["inside_per_demo"].reshape(-1, len(levels))
    out["inside_per_demo"] = inside
    bins = out["phase_bins_per_demo"].reshape(-1, PHASE_BINS, 4).sum(0)
    out["coverage_by_phase"] = bins[:, 1] / np.maximum(bins[:, 0], 1)
    out["width_by_phase"] = np.sqrt(bins[:, 2] / np.maximum(bins[:, 3], 1e-300))
    total = out["entries_per_demo"].sum()
    out["coverage_per_demo"] = inside / out["entries_per_demo"][:, None]
    rc = float(out["rms_conditioned_per_demo"].mean())
    rp = float(out["rms_prior_per_demo"].mean())
    rn = float(out["rms_nn_per_demo"].mean())
    out.update(
        rms_conditioned=rc, rms_prior=rp, rms_nn=rn,
        ratio_prior=rc / rp if rp > 0 else math.inf,
        ratio_nn=rc / rn if rn > 0 else (math.nan if math.isnan(rn) else math.inf),
        coverage={a: float(inside[:, j].sum() / total) for j, a in enumerate(levels)},
        levels=levels, uncertainty=rows["uncertainty"], n_train=rows["n_train"],
        n_test=int(inside.shape[0]), n_fits=rows["n_fits"])
    correct = out["correct_per_demo"]
    if correct.size and not np.isnan(correct).any():
        out["recognition_accuracy"] = float(correct.mean())
        per_demo = out["phase_bins_per_demo"].reshape(-1, PHASE_BINS, 4)
        for key, sel in (("recognized", correct == 1), ("misrecognized", correct == 0)):
            b = per_demo[sel].sum(0) if sel.any() else np.zeros((PHASE_BINS, 4))
            with np.errstate(invalid="ignore", divide="ignore"):
                out[f"coverage_by_phase_{key}"] = np.where(b[:, 0] > 0, b[:, 1] / b[:, 0],
                                                           np.nan)
    return out


def evaluate_quality(train: Demonstrations, test: Demonstrations,
                     model_factory: Callable[..., object], observed_fraction: float = 0.5,
                     levels: Sequence[float] = (0.5, 0.9, 0.95),
                     label_samples: int | None = LABEL_SAMPLES,
                     fit_params: Mapping | None = None) -> dict:
    """Fit ``model_factory()`` (or ``model_factory(train)``) on ``train`` and measure its
    predictions on ``test``.

    Args:
        train, test: :class:`Demonstrations` with the same DoFs and observed DoFs.
        model_factory: ``() -> InteractionProMP``, an unfitted model; or
            ``(train) -> InteractionProMP``, given the training demos, to choose settings
            from them (the factory must not see ``test``).
        observed_fraction: each test demo is observed on its first
            ``max(1, round(observed_fraction * T_i))`` samples.
        levels: central band levels for the coverage.
        label_samples: evenly spaced samples of each train demo's observed trajectory used
            to map components to labels (recognition accuracy); None: all samples.
        fit_params: keyword arguments of the model's ``fit``, e.g. ``{"labels": True}``
            (start EM from the training demos' task labels); default None: ``fit(train)``.

    Returns:
        dict with per-demo arrays ``rms_conditioned_per_demo``, ``rms_prior_per_demo``,
        ``rms_nn_per_demo``, ``coverage_per_demo`` ``(n_test, L)``, ``component_per_demo``,
        ``n_components_per_demo`` (the K of the model that predicted each demo; plus the
        raw ``inside_per_demo``/``entries_per_demo`` counts and ``correct_per_demo``), and
        the aggregates ``rms_conditioned``, ``rms_prior``, ``rms_nn`` (means over the test
        demos), ``ratio_prior``, ``ratio_nn`` (ratios of those means), ``coverage``
        ``{level: fraction}`` pooled over all (demo, time step, DoF) entries,
        ``coverage_by_phase`` ``(5,)`` the coverage of the 95 % band (of the widest level
        when 0.95 is not among ``levels``) per fifth of the movement and ``width_by_phase`` ``(5,)`` the band's RMS std over the RMS error
        there (1: calibrated; time-local calibration), ``uncertainty`` (``"predictive"`` or ``"latent"``),
        ``n_train``, ``n_test``, ``n_fits`` and, when both sets have labels,
        ``recognition_accuracy`` and ``coverage_by_phase_recognized`` /
        ``coverage_by_phase_misrecognized`` ``(5,)``, the same coverage over the demos
        whose task was recognized / not (NaN where there are none): a band that is
        calibrated along the movement for the recognized demos and short late in it for
        the others says the miss is recognition's, not the band's profile.
    """
    return _aggregate(_evaluate(train, test, model_factory, observed_fraction, levels,
                                label_samples, fit_params))


def combine_quality(results: Sequence[dict]) -> dict:
    """Pool several results (of :func:`evaluate_quality` / :func:`loo_quality`) into one.

    RMS aggregates become means over all pooled demos; coverage is pooled over all
    entries; ``n_train`` is the mean training-set size, ``n_fits`` the total.
    """
    if isinstance(results, dict):
        raise TypeError("combine_quality: results must be a list of results, got one result "
                        "(a dict); wrap it: combine_quality([result])")
    results = list(results)
    if not results:
        raise ValueError("combine_quality: no results")
    for i, r in enumerate(results):
        if not isinstance(r, dict):
            raise TypeError(f"combine_quality: results[{i}] is a {type(r).__name__}, not the "
                            f"dict of evaluate_quality / loo_quality")
        missing = [k for k in (*_PER_DEMO, "levels", "uncertainty", "n_fits", "n_train")
                   if k not in r]
        if missing:
            raise ValueError(f"combine_quality: results[{i}] lacks {missing}: not a result of "
                             f"evaluate_quality / loo_quality")
    levels = results[0]["levels"]
    if any(list(r["levels"]) != list(levels) for r in results):
        raise ValueError("combine_quality: results with different levels")
    rows = {k: [] for k in _PER_DEMO}
    for r in results:
        for k in _PER_DEMO:
            rows[k].extend(np.asarray(r[k]).tolist())
    kinds = {r["uncertainty"] for r in results}
    rows.update(levels=levels, uncertainty=kinds.pop() if len(kinds) == 1 else "mixed",
                n_fits=int(sum(r["n_fits"] for r in results)))
    n_tr = [r["n_train"] for r in results]
    rows["n_train"] = n_tr[0] if len(set(n_tr)) == 1 else float(np.mean(n_tr))
    return _aggregate(rows)


def loo_quality(demos: Demonstrations, model_factory: Callable[..., object],
                observed_fraction: float = 0.5,
                levels: Sequence[float] = (0.5, 0.9, 0.95),
                label_samples: int | None = LABEL_SAMPLES,
                fit_params: Mapping | None = None) -> dict:
    """Leave-one-out: M fits on M-1 demos, each evaluated on the demo left out.

    Args:
        demos: M >= 2 :class:`Demonstrations` (trajectories ``(T_i, D)``).
        model_factory: ``() -> InteractionProMP``; or ``(train) -> InteractionProMP``,
            which gets each fold's M-1 training demos, so that a choice made there (e.g.
            of the number of components by :func:`torchpromp.select_n_components`) is
            nested inside the leave-one-out and never sees the left-out demo.
        observed_fraction: as in :func:`evaluate_quality`.
        levels: ``(L,)`` central band levels for the coverage.
        label_samples: as in :func:`evaluate_quality`.
        fit_params: as in :func:`evaluate_quality` (per-demo values such as a list of
            labels would not match a fold's M-1 demos; ``{"labels": True}`` does).

    Returns:
        the keys of :func:`evaluate_quality`; per-demo arrays (length M) are in the order
        of ``demos``, ``n_train`` is M-1, ``n_test`` M, ``n_fits`` M.
    """
    if not isinstance(demos, Demonstrations):
        raise TypeError(f"loo_quality: demos must be torchpromp.Demonstrations, got "
                        f"{type(demos).__name__}")
    M = len(demos)
    if M < 2:
        raise ValueError(f"loo_quality needs at least 2 demos, got {M}")
    folds = []
    for i in range(M):
        train = demos[[j for j in range(M) if j != i]]
        folds.append(_aggregate(_evaluate(train, demos[[i]], model_factory,
                                          observed_fraction, levels, label_samples,
                                          fit_params)))
    return combine_quality(folds)
