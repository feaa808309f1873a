"""Evaluation: metrics, batched leave-one-out cross-validation and checkpoint reports.

* :func:`rms`, :func:`joint_rms`: root-mean-square errors of predicted trajectories;
* :func:`predict_inferred`: condition a model on the human (observed) DoFs of demos and
  predict their robot (inferred) DoFs at the demos' own phases, many demos per call
  (NaN-padded observations: NaN = missing is exact in :meth:`InteractionProMP.condition`);
* :func:`fit_subsets`: B models fitted on B subsets of one data set in *one* batched EM
  (``mask`` ``(B, M)`` of :func:`torchpromp.mixture.run_em`); identical, up to rounding, to
  B separate :meth:`InteractionProMP.fit` calls on the subsets (tested to 1e-8);
* :func:`loocv`: leave-one-out CV over the number of components (Fig. 11, 16): joint RMS,
  Cartesian end-effector error (eq. 23, with a robot model) and task recognition;
* :func:`evaluate_model`: the report of ``evaluate.py ckpt_path=...`` (``results.json``,
  ``results.md``, figures).

Recognition accuracy maps every mixture component to the majority ground-truth label of
the training demos it is responsible for (soft responsibilities, eq. 12); a query is
recognized correctly when its most probable component ``C`` (eq. 20) maps to its label, and
the *correct-task probability* is ``sum_k p(k | y*) [label(k) = label]``.
"""

from __future__ import annotations

import json
import math
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from torchpromp.data.demonstrations import Demonstrations
from torchpromp.model.interaction import InteractionProMP
from torchpromp.core.em import fit_from, initialize
from torchpromp.core.exceptions import ComponentCollapseError, ConvergenceWarning
from torchpromp.core.mixture import e_step
from torchpromp.model.posterior import select_component

__all__ = [
    "InferredPrediction",
    "SubsetFits",
    "cartesian_metrics",
    "component_labels",
    "evaluate_model",
    "fit_subsets",
    "joint_rms",
    "loocv",
    "num_threads",
    "observation_indices",
    "predict_inferred",
    "rms",
]

#: Memory budget [bytes] of the largest intermediate of one batched call (conditioning, EM).
MAX_BYTES = 256 * 2 ** 20


@contextmanager
def num_threads(n: int | None):
    """Run a block with ``torch.set_num_threads(n)`` (restored after); None: unchanged.

    These evaluations are many small tensor ops; on a small or loaded CPU one thread can be
    several times faster than two.
    """
    old = torch.get_num_threads()
    if n:
        torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(old)


# =========================================================================== metrics
def rms(pred, truth, dim=None) -> torch.Tensor:
    """Root-mean-square error ``sqrt(mean((pred - truth)^2))``.

    Args:
        pred, truth: broadcastable tensors, e.g. ``(..., T, Q)``.
        dim: dims to average over (default: all, a scalar).

    Returns:
        the RMS; NaN entries of either input are ignored.
    """
    pred = torch.as_tensor(pred, dtype=torch.float64)
    truth = torch.as_tensor(truth, dtype=torch.float64)
    sq = (pred - truth).pow(2)
    ok = ~torch.isnan(sq)
    sq = torch.where(ok, sq, torch.zeros((), dtype=sq.dtype))
    if dim is None:
        return (sq.sum() / ok.sum().clamp_min(1)).sqrt()
    return (sq.sum(dim) / ok.sum(dim).clamp_min(1)).sqrt()


def joint_rms(preds, truths) -> torch.Tensor:
    """Per-demo RMS over time and DoFs: lists of ``(T_i, Q)`` -> ``(M,)``."""
    return torch.stack([rms(p, t) for p, t in zip(preds, truths)])


def cartesian_metrics(robot, preds, truths) -> dict:
    """End-effector errors of predicted joint trajectories (eq. 23) via forward kinematics.

    Args:
        robot: a :class:`torchpromp.kinematics.Robot` (``(..., n) -> (..., 3)``).
        preds, truths: lists of M joint trajectories ``(T_i, n)`` [rad].

    Returns:
        dict of ``(M,)`` tensors [m]: ``mean`` (eq. 23 averaged over time), ``rms``
        (``sqrt(mean_t e_t^2)``), ``final`` (at the last sample).
    """
    lens = [p.shape[0] for p in preds]
    q = torch.cat([torch.cat(preds), torch.cat(truths)]).to(robot.dtype)
    x = robot(q)
    n = sum(lens)
    e = torch.linalg.vector_norm(x[:n] - x[n:], dim=-1).split(lens)
    return {"mean": torch.stack([v.mean() for v in e]),
            "rms": torch.stack([v.pow(2).mean().sqrt() for v in e]),
            "final": torch.stack([v[-1] for v in e])}


# =========================================================================== prediction
@dataclass
class InferredPrediction:
    """Output of :func:`predict_inferred` (for B demos; no leading B for a single demo).

    Attributes:
        mean: list of B ``(T_i, Q)`` predicted inferred-DoF trajectories (a tensor for one demo).
        probs: ``(B, K)`` ``p(k | y*)``.
        component: ``(B,)`` most probable component C.
        dofs: the Q predicted DoF indices.
    """

    mean: list
    probs: torch.Tensor
    component: torch.Tensor
    dofs: list


def observation_indices(n_samples: int, fraction: float = 1.0, samples=None,
                        n_obs: int | None = None) -> torch.Tensor:
    """Sample indices a demo is conditioned on.

    Args:
        n_samples: T, the demo's length.
        fraction: observe the first ``max(1, round(fraction * T))`` samples.
        samples: instead, ``"last"`` (the final sample only) or explicit indices.
        n_obs: thin to at most ``n_obs`` evenly spaced samples (first and last kept).

    Returns:
        ``(n,)`` long indices, increasing.
    """
    if isinstance(samples, str):
        if samples != "last":
            raise ValueError(f"samples must be 'last', indices or None, got {samples!r}")
        idx = torch.tensor([n_samples - 1])
    elif samples is not None:
        idx = torch.as_tensor(samples, dtype=torch.long).reshape(-1)
    else:
        if not 0 < float(fraction) <= 1:
            raise ValueError(f"fraction must be in (0, 1], got {fraction}")
        idx = torch.arange(max(1, round(float(fraction) * n_samples)))
    if n_obs is not None and idx.numel() > int(n_obs):
        pick = torch.linspace(0, idx.numel() - 1, int(n_obs), dtype=torch.float64).round().long()
        idx = idx[pick]
    return idx


def _as_list(x, n):
    if x is None or isinstance(x, str):
        return [x] * n
    x = list(x)
    if len(x) != n:
        raise ValueError(f"expected {n} per-demo entries, got {len(x)}")
    return x


def predict_inferred(model: InteractionProMP, demos, fraction: float = 1.0,
                     observed_phases=None, samples=None, n_obs: int | None = None,
                     mode: str = "map", noise=None, squeeze: bool = True,
                     max_bytes: int = MAX_BYTES) -> InferredPrediction:
    """Predict the inferred (robot) DoFs of demos from their observed (human) DoFs.

    Each demo is conditioned on its observed DoFs at the chosen samples (default: its
    first ``fraction`` of samples) and the robot DoFs are predicted at *its own phases*.
    Demos are batched into few :meth:`~InteractionProMP.condition` calls: observations are
    NaN-padded to a common length (NaN = missing, exact), chunked to ``max_bytes``.

    Args:
        model: fitted :class:`InteractionProMP`.
        demos: :class:`Demonstrations` (B demos) or one demo given as
            ``Demonstrations`` of length 1 -- the output then has no batch dim.
        fraction: observed fraction of each demo's samples (see :func:`observation_indices`).
        observed_phases: optional B arrays ``(T_i,)``: the phase *attributed* to each sample
            of the observations (default the demo's own phases), e.g. a wrong time
            alignment (Sect. 5.1); values outside [0, 1] are clipped.
        samples: ``"last"`` or B index arrays (see :func:`observation_indices`).
        n_obs: condition on at most ``n_obs`` evenly spaced samples per demo.
        mode: ``"map"`` (component C, the paper) or ``"mixture"`` (mean of the mixture).
        noise: observation noise as in :meth:`InteractionProMP.condition`.
        squeeze: for a single demo, return ``mean`` ``(T, Q)``, ``probs`` ``(K,)``.

    Returns:
        :class:`InferredPrediction`: ``mean`` B ``(T_i, Q)``, ``probs`` ``(B, K)``,
        ``component`` ``(B,)``.
    """
    if mode not in ("map", "mixture"):
        raise ValueError(f"mode must be 'map' or 'mixture', got {mode!r}")
    if not isinstance(demos, Demonstrations):
        raise TypeError("predict_inferred: demos must be Demonstrations (use demos[i] for one)")
    model._check_fitted()
    dt, dev = model.dtype, model.device
    B = len(demos)
    obs = list(model.observed)
    out = model.inferred or list(range(model.n_dofs))
    D, N, K = model.n_dofs, model.n_basis, model.n_components
    phases = demos.phases()
    att = _as_list(observed_phases, B)
    smp = _as_list(samples, B)
    zs, vs = [], []
    for i in range(B):
        y, z = demos.trajectories[i], phases[i]
        idx = observation_indices(y.shape[0], fraction, smp[i], n_obs)
        za = z if att[i] is None else torch.as_tensor(att[i], dtype=torch.float64).reshape(-1)
        zs.append(za[idx].clamp(0.0, 1.0))
        vs.append(y[idx][:, obs])
    # one query's largest intermediate: H Sigma H^T via a gather, (K, m, m, N), plus (K, m, N, d)
    means, probs = [], []
    order = sorted(range(B), key=lambda i: zs[i].numel())
    start = 0
    while start < B:
        stop = start + 1
        while stop < B:
            m = zs[order[stop]].numel() * len(obs)     # the largest of the chunk (sorted)
            if (stop - start + 1) * K * m * (m * N + D * N) * 8 > max_bytes:
                break
            stop += 1
        chunk = order[start:stop]
        n_max = max(zs[i].numel() for i in chunk)
        Z = torch.zeros(len(chunk), n_max, dtype=dt)
        V = torch.full((len(chunk), n_max, len(obs)), math.nan, dtype=dt)
        for j, i in enumerate(chunk):
            n = zs[i].numel()
            Z[j, :n] = zs[i]
            V[j, :n] = vs[i]
        post = model.condition(Z.to(dev), V.to(dev), dofs=obs, noise=noise)
        if mode == "map":
            w = select_component(post.component, post.means)
        else:
            w = (post.probs[..., None] * post.means).sum(-2)
        means.append(w.reshape(len(chunk), D, N)[:, out])
        probs.append(post.probs)
        start = stop
    Wq = torch.cat(means)
    P = torch.cat(probs)
    inv = torch.empty(B, dtype=torch.long)
    inv[torch.as_tensor(order)] = torch.arange(B)
    Wq, P = Wq[inv.to(Wq.device)], P[inv.to(P.device)]
    preds = [torch.einsum("tn,qn->tq", model.basis(phases[i]), Wq[i]).cpu() for i in range(B)]
    comp = P.argmax(-1)
    if B == 1 and squeeze:
        return InferredPrediction(preds[0], P[0], comp[0], out)
    return InferredPrediction(preds, P, comp, out)


# =========================================================================== batched fits
@dataclass
class SubsetFits:
    """Output of :func:`fit_subsets`.

    Attributes:
        models: B fitted models (None where the fit failed, see ``errors``).
        log_resp: ``(B, M, K)`` log-responsibilities of all M demos under each fitted model
            (rows of demos outside a subset are meaningful but not used in its fit).
        masks: ``(B, M)`` the subsets.
        errors: B strings, empty where the fit succeeded.
    """

    models: list
    log_resp: torch.Tensor
    masks: torch.Tensor
    errors: list


def _per_demo_sums(proto: InteractionProMP, demos: Demonstrations, W: torch.Tensor, shift):
    """Moment sums ``(M, 3, 3*D)`` of each demo about a common ``shift`` (sums over a
    subset = the subset's sums)."""
    return torch.stack([proto.data_sums(demos[i], W[i:i + 1], shift) for i in range(len(demos))])


def fit_subsets(demos: Demonstrations, masks, n_components: int, model_kwargs=None,
                max_bytes: int = MAX_BYTES) -> SubsetFits:
    """Fit one :class:`InteractionProMP` per subset of ``demos`` in one batched EM.

    Each row ``b`` of ``masks`` selects a training subset; the result equals, up to
    rounding, ``InteractionProMP(n_components, **model_kwargs).fit(demos[subset_b])``:
    the same per-subset regularizers (``reg_covar``/``obs_noise`` scaled by the subset's
    variances), the same k-means++ seeding (a fresh generator seeded with
    ``random_state`` per subset) and restarts, then all ``B * n_init`` EM problems run
    together in :func:`~torchpromp.mixture.run_em` (chunked to ``max_bytes``).

    Args:
        demos: M demonstrations.
        masks: ``(B, M)`` in {0, 1} (bool or float).
        n_components: K.
        model_kwargs: other :class:`InteractionProMP` arguments.

    Returns:
        :class:`SubsetFits`. A chunk whose EM fails (a collapsed component) is refitted
        subset by subset; a subset that still fails gets ``models[b] = None`` and its error.
    """
    kw = dict(model_kwargs or {})
    kw.pop("n_components", None)
    proto = InteractionProMP(n_components=n_components, **kw)
    proto.dof_names, proto.observed = list(demos.dof_names), list(demos.observed)
    masks = torch.as_tensor(np.asarray(masks, dtype=np.float64) if not isinstance(
        masks, torch.Tensor) else masks).to(dtype=proto.dtype, device=proto.device)
    if masks.ndim != 2 or masks.shape[1] != len(demos):
        raise ValueError(f"masks: expected (B, {len(demos)}), got {tuple(masks.shape)}")
    B, M = masks.shape
    K = n_components
    W = proto.project(demos)                                             # (M, d)
    d = W.shape[-1]
    shift = proto.data_shift(demos, W)
    sums = _per_demo_sums(proto, demos, W, shift)                        # (M, 3, 3D)
    fold_sums = torch.einsum("bm,msc->bsc", masks, sums)
    durations = demos.durations.to(dtype=proto.dtype, device=proto.device)
    regs = [proto.regularizers(fold_sums[b], shift) for b in range(B)]
    reg = torch.stack([r.reg for r in regs])                             # (B, d)
    dur = (masks @ durations) / masks.sum(-1)
    init = proto.initial_guess()
    n_init = 1 if init is not None else proto.n_init
    per = n_init * K * d * d * 8 * 6 + n_init * K * M * d * 8 * 4
    chunk = max(1, int(max_bytes // per))
    models, resps, errors = [None] * B, [None] * B, [""] * B

    def run(rows):
        R = len(rows)
        X = W[None].expand(R, M, d)
        # a fresh generator per subset: each starts exactly as a separate fit would
        start = initialize(X, masks[rows], K, reg[rows], [proto.generator() for _ in rows],
                           n_init, init)
        res = fit_from(start, X, masks[rows], reg[rows], max_iter=proto.max_iter,
                       tol=proto.tol)
        _, lr = e_step(W[None].expand(R, M, d), res.weights, res.means, res.chol, masks[rows])
        for j, b in enumerate(rows):
            mdl = InteractionProMP(n_components=K, **kw)
            mdl.dof_names, mdl.observed = list(demos.dof_names), list(demos.observed)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                mdl.set_em_result(res, regs[b], dur[b], index=j)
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
    return SubsetFits(models, log_resp, masks, errors)


def component_labels(log_resp: torch.Tensor, masks: torch.Tensor, labels) -> torch.Tensor:
    """Majority ground-truth label of each component's training demos (soft counts).

    Args:
        log_resp: ``(B, M, K)``; masks ``(B, M)``; labels ``(M,)`` ints.

    Returns:
        ``(B, K)`` long: label of each component of each fitted model.
    """
    lab = torch.as_tensor(labels).long().to(log_resp.device)
    onehot = torch.nn.functional.one_hot(lab, int(lab.max()) + 1).to(log_resp.dtype)
    r = torch.nan_to_num(log_resp.exp()) * masks[..., None].to(log_resp.dtype)
    return torch.einsum("bmk,ml->bkl", r, onehot).argmax(-1)


# =========================================================================== LOOCV
def _stats(x) -> tuple[float, float]:
    x = torch.as_tensor(x, dtype=torch.float64)
    x = x[~torch.isnan(x)]
    if x.numel() == 0:
        return math.nan, math.nan
    return float(x.mean()), float(x.std(unbiased=False))


def loocv(demos: Demonstrations, n_components_list, model_kwargs=None, fraction: float = 1.0,
          robot=None, n_obs: int | None = None, samples=None, mode: str = "map",
          return_predictions: bool = False, max_bytes: int = MAX_BYTES):
    """Leave-one-out cross-validation over the number of mixture components (Fig. 11, 16).

    For each K, the M folds (train on M - 1 demos, test on the left-out one) are fitted as
    one batched EM (:func:`fit_subsets` with the ``(M, M)`` mask ``1 - I``); each fold's
    model predicts its left-out demo's inferred DoFs from the observed ones
    (:func:`predict_inferred` with ``fraction``, ``n_obs``, ``samples``, ``mode``).

    Args:
        demos: M demonstrations (``labels`` enable the recognition metrics).
        n_components_list: the K values.
        model_kwargs: other :class:`InteractionProMP` arguments.
        robot: optional :class:`~torchpromp.kinematics.Robot` whose joints are the inferred
            DoFs: adds the Cartesian end-effector metrics (eq. 23).

    Returns:
        JSON-serializable dict; lists aligned with ``n_components``:
        ``rms``/``rms_std`` (mean/std over folds of the per-fold joint RMS, units of the
        inferred DoFs, rad), ``rms_per_fold`` (lists); with ``robot``:
        ``cartesian_error``/``_std`` (time-averaged eq. 23 [m]), ``cartesian_rms``/``_std``,
        ``final_cartesian_error``/``_std``; with labels: ``recognition_accuracy`` and
        ``correct_prob`` (mean p of the correct task); ``n_failed`` folds per K.
        With ``return_predictions``: ``(dict, {K: M predicted (T_i, Q) trajectories})``
        (None for a failed fold).
    """
    M = len(demos)
    masks = 1.0 - torch.eye(M, dtype=torch.float64)
    ks = [int(k) for k in n_components_list]
    out: dict = {"n_components": ks, "n_folds": M, "fraction": fraction, "n_obs": n_obs,
                 "mode": mode}
    keys = ["rms"] + (["cartesian_error", "cartesian_rms", "final_cartesian_error"]
                      if robot is not None else [])
    if demos.labels is not None:
        keys += ["recognition_accuracy", "correct_prob"]
    for k in keys:
        out[k], out[k + "_std"], out[k + "_per_fold"] = [], [], []
    out["n_failed"] = []
    truths = [y[:, demos.inferred] for y in demos.trajectories]
    all_preds = {}
    for K in ks:
        fits = fit_subsets(demos, masks, K, model_kwargs, max_bytes)
        per = {k: torch.full((M,), math.nan, dtype=torch.float64) for k in keys}
        ok = [b for b in range(M) if fits.models[b] is not None]
        preds = {}
        for b in ok:
            p = predict_inferred(fits.models[b], demos[b], fraction,
                                 samples=None if samples is None else _as_list(samples, M)[b:b + 1],
                                 n_obs=n_obs, mode=mode, max_bytes=max_bytes)
            preds[b] = p
            per["rms"][b] = float(rms(p.mean, truths[b]))
        if robot is not None and ok:
            cm = cartesian_metrics(robot, [preds[b].mean for b in ok], [truths[b] for b in ok])
            for name, key in (("mean", "cartesian_error"), ("rms", "cartesian_rms"),
                              ("final", "final_cartesian_error")):
                per[key][ok] = cm[name].cpu().double()
        if demos.labels is not None and ok:
            lab_map = component_labels(fits.log_resp, fits.masks, demos.labels).cpu()
            for b in ok:
                lm, pr = lab_map[b], preds[b].probs.cpu()
                true = int(demos.labels[b])
                per["recognition_accuracy"][b] = float(lm[int(pr.argmax())] == true)
                per["correct_prob"][b] = float(pr[lm == true].sum())
        for k in keys:
            m, s = _stats(per[k])
            out[k].append(m)
            out[k + "_std"].append(s)
            out[k + "_per_fold"].append(per[k].tolist())
        out["n_failed"].append(M - len(ok))
        if return_predictions:
            all_preds[K] = [preds[b].mean if b in preds else None for b in range(M)]
    return (out, all_preds) if return_predictions else out


# =========================================================================== checkpoint report
def _auto_robot(model, robot):
    if robot is None or robot is False:
        return None
    if robot != "auto":
        if isinstance(robot, str):
            from torchpromp.robotics.kinematics import load_robot

            return load_robot(robot)
        return robot
    names = [model.dof_names[d] for d in model.inferred]
    if len(names) != 7 or not all(n.startswith("robot_q") for n in names):
        return None
    try:
        from torchpromp.robotics.kinematics import load_robot

        return load_robot("kuka_lwr4")
    except ImportError:
        return None


def _md_table(rows, header) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _fmt(x) -> str:
    if isinstance(x, float):
        return "nan" if math.isnan(x) else f"{x:.4g}"
    return str(x)


def evaluate_model(model: InteractionProMP, demos: Demonstrations,
                   evaluations=("reconstruction", "recognition", "figures"), out_dir=".",
                   fractions=(1.0, 0.4), robot="auto", n_obs: int | None = None,
                   threads: int | None = None) -> dict:
    """Evaluate a fitted model on demos; writes ``results.json``, ``results.md`` and PNGs.

    Args:
        model: fitted :class:`InteractionProMP` (e.g. ``InteractionProMP.load(ckpt_path)``).
        demos: evaluation demos (with the model's DoFs).
        evaluations: any of ``"reconstruction"`` (joint RMS of the inferred DoFs predicted
            from the first ``fraction`` of the observed DoFs, and the Cartesian error of
            eq. 23 with a robot), ``"recognition"`` (needs ``demos.labels``: accuracy and
            correct-task probability, components mapped to labels by the majority label of
            the responsibilities of ``demos`` under the model), ``"figures"``
            (``prior_component{k}.png`` per component, ``posterior_example.png``).
        out_dir: output folder (created).
        fractions: observed fractions of each demo.
        robot: ``"auto"`` (the KUKA LWR 4+ when the inferred DoFs are ``robot_q1..7``), a
            robot name / :class:`~torchpromp.kinematics.Robot`, or None.
        n_obs: condition on at most ``n_obs`` evenly spaced samples per demo (default all;
            the cost of conditioning grows with the square of the observed entries).
        threads: ``torch.set_num_threads`` for the evaluation (restored after); None leaves
            it (see :func:`num_threads`).

    Returns:
        dict (also in ``results.json``): ``{"reconstruction": {fraction: {...}},
        "recognition": {fraction: {...}}, "figures": [paths], "n_demos", "n_components"}``
        plus the headline scalars of the first fraction: ``rms`` (joint RMS),
        ``cartesian_error_m`` (with a robot), ``recognition_accuracy`` (with labels).
    """
    with num_threads(threads):
        return _evaluate_model(model, demos, evaluations, out_dir, fractions, robot, n_obs)


def _evaluate_model(model, demos, evaluations, out_dir, fractions, robot, n_obs) -> dict:
    from torchpromp.pipeline.plotting import plot_posterior, plot_prior, save_figure

    unknown = set(evaluations) - {"reconstruction", "recognition", "figures"}
    if unknown:
        raise ValueError(f"unknown evaluations {sorted(unknown)}; choose from "
                         "reconstruction, recognition, figures")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rob = _auto_robot(model, robot) if "reconstruction" in evaluations else None
    res: dict = {"n_demos": len(demos), "n_components": model.n_components,
                 "fractions": [float(f) for f in fractions]}
    preds = {}
    if "reconstruction" in evaluations or "recognition" in evaluations:
        for f in fractions:
            preds[float(f)] = predict_inferred(model, demos, f, n_obs=n_obs, squeeze=False)
    truths = [y[:, model.inferred] for y in demos.trajectories]
    if "reconstruction" in evaluations:
        rec = {}
        for f, p in preds.items():
            r = joint_rms(p.mean, truths)
            entry = {"joint_rms": float(r.mean()), "joint_rms_std": float(r.std(unbiased=False))}
            if rob is not None:
                cm = cartesian_metrics(rob, p.mean, truths)
                for k, v in cm.items():
                    entry[f"cartesian_{k}_m"] = float(v.mean())
                    entry[f"cartesian_{k}_m_std"] = float(v.std(unbiased=False))
            rec[str(f)] = entry
        res["reconstruction"] = rec
        first = rec[str(float(fractions[0]))]
        res["rms"] = first["joint_rms"]
        if "cartesian_mean_m" in first:
            res["cartesian_error_m"] = first["cartesian_mean_m"]
    if "recognition" in evaluations:
        if demos.labels is None:
            res["recognition"] = None
        else:
            W = model.project(demos)
            from torchpromp.core.linalg import cholesky

            chol = cholesky(model.covariances_, what="component covariance")
            ones = torch.ones(1, len(demos), dtype=W.dtype, device=W.device)
            _, lr = e_step(W[None], model.weights_[None], model.means_[None], chol[None], ones)
            lab_map = component_labels(lr, ones, demos.labels)[0].cpu()
            labels = demos.labels
            rec = {"component_labels": lab_map.tolist()}
            for f, p in preds.items():
                pr = p.probs.cpu()
                acc = (lab_map[pr.argmax(-1)] == labels).double().mean()
                corr = torch.stack([pr[i, lab_map == labels[i]].sum() for i in range(len(demos))])
                rec[str(f)] = {"accuracy": float(acc), "correct_prob": float(corr.mean())}
            res["recognition"] = rec
            res["recognition_accuracy"] = rec[str(float(fractions[0]))]["accuracy"]
    if "figures" in evaluations:
        figs = []
        for k in range(model.n_components):
            figs.append(str(save_figure(plot_prior(model, components=[k], demos=demos),
                                        out_dir / f"prior_component{k}.png")))
        f = min(fractions) if len(fractions) else 1.0
        y, z = demos.trajectories[0], demos.phases()[0]
        idx = observation_indices(y.shape[0], f, None, n_obs)
        obs = y[idx][:, model.observed]
        post = model.condition(z[idx], obs)
        names = list(model.dof_names)
        fig = plot_posterior(model, post, truth=(z, y), observed=(
            z[idx], obs, [names[d] for d in model.observed]))
        figs.append(str(save_figure(fig, out_dir / "posterior_example.png")))
        res["figures"] = figs
    (out_dir / "results.json").write_text(json.dumps(res, indent=2))
    (out_dir / "results.md").write_text(_results_markdown(res))
    return res


def _results_markdown(res: dict) -> str:
    parts = [f"# Evaluation ({res['n_demos']} demos, {res['n_components']} components)", ""]
    if res.get("reconstruction"):
        rows = [[f, k, _fmt(v)] for f, e in res["reconstruction"].items() for k, v in e.items()]
        parts += ["## Reconstruction of the inferred DoFs", "",
                  _md_table(rows, ["observed fraction", "metric", "value"]), ""]
    if "recognition" in res:
        if res["recognition"] is None:
            parts += ["## Recognition", "", "no labels in the evaluation data", ""]
        else:
            rec = res["recognition"]
            rows = [[f, k, _fmt(v)] for f, e in rec.items() if isinstance(e, dict)
                    for k, v in e.items()]
            parts += ["## Recognition", "",
                      f"component -> label map: {rec['component_labels']}", "",
                      _md_table(rows, ["observed fraction", "metric", "value"]), ""]
    if res.get("figures"):
        parts += ["## Figures", ""] + [f"![{Path(p).stem}]({Path(p).name})"
                                       for p in res["figures"]] + [""]
    return "\n".join(parts)
