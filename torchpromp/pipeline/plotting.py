"""Figures in the style of the paper: mean +- 2 std patches per DoF (Fig. 7, 10) and error
bars over cross-validation folds (Fig. 11, 13c, 16, 17b). matplotlib is imported lazily
with the non-interactive Agg backend.
"""

from __future__ import annotations

import numbers
from pathlib import Path

import torch

from torchpromp.data.atomic import atomic_write
from torchpromp.data.validation import check_integer


def pyplot():
    """matplotlib.pyplot with the non-interactive Agg backend (imported on first use).

    Returns:
        the ``matplotlib.pyplot`` module.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _check_points(n_points) -> int:
    """``n_points`` as an int >= 2 (a curve needs two phases)."""
    return check_integer("n_points", n_points, 2)


def _grid(n: int, plt, size=2.6):
    cols = min(n, 4)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(size * cols, size * 0.8 * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.axis("off")
    return fig, list(axes.flat[:n])


def plot_prior(model, components=None, dofs=None, demos=None, n_points: int = 100):
    """Prior trajectory distribution of components (mean +- 2 std per DoF, Fig. 10).

    Args:
        model: fitted InteractionProMP.
        components: component indices to draw (default all K).
        dofs: DoFs to draw, indices or names (default all D).
        demos: optional Demonstrations drawn in grey (trajectories ``(T_i, D)``).
        n_points: number of phases in [0, 1] drawn.

    Returns:
        a matplotlib Figure, one panel per DoF.
    """
    n_points = _check_points(n_points)
    z = torch.linspace(0, 1, n_points, dtype=model.dtype)
    dist = model.trajectory(z, dofs)
    comps = range(model.n_components) if components is None else list(components)
    for k in comps:
        if isinstance(k, bool) or not isinstance(k, numbers.Integral) or \
                not 0 <= int(k) < model.n_components:
            raise ValueError(f"components: {k!r} is not a component index of a model with "
                             f"{model.n_components} component(s) (0 .. "
                             f"{model.n_components - 1})")
    if demos is not None:
        missing = [n for n in dist.dof_names if n not in demos.dof_names]
        if missing:
            raise ValueError(f"demos: DoFs {missing} of the model are not DoFs of the demos "
                             f"{list(demos.dof_names)}")
    plt = pyplot()
    fig, axes = _grid(len(dist.dof_names), plt)
    zc = z.cpu().numpy()
    for q, (ax, name) in enumerate(zip(axes, dist.dof_names)):
        if demos is not None:
            j = demos.dof_names.index(name)
            for y, ph in zip(demos.trajectories, demos.phases()):
                ax.plot(ph.numpy(), y[:, j].numpy(), color="0.75", lw=0.6)
        for k in comps:
            m = dist.mean[k, :, q].detach().cpu().numpy()
            s = dist.std[k, :, q].detach().cpu().numpy()
            line, = ax.plot(zc, m, lw=1.5, label=f"component {k}")
            ax.fill_between(zc, m - 2 * s, m + 2 * s, color=line.get_color(), alpha=0.25)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("phase z", fontsize=8)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def _truth_columns(model, truth, names: list):
    """``truth`` as ``(phase (T,), values (T, Q))`` of the drawn DoFs ``names``: values of
    all D DoFs are read by name; another width than Q or D is a ``ValueError``."""
    if not isinstance(truth, (tuple, list)) or len(truth) != 2:
        raise ValueError("truth: give (phase (T,), values (T, Q)) of the drawn DoFs, or "
                         "(phase, values (T, D)) of all the model's DoFs")
    z, y = torch.as_tensor(truth[0]), torch.as_tensor(truth[1])
    if y.ndim == 1:
        y = y[:, None]
    if z.ndim != 1 or y.shape[0] != z.shape[0]:
        raise ValueError(f"truth: {tuple(z.shape)} phases for values of shape "
                         f"{tuple(y.shape)}: give one phase per row")
    width = y.shape[-1]
    if width == len(names):
        return z, y
    if width == model.n_dofs:
        return z, y[:, [model.dof_names.index(n) for n in names]]
    raise ValueError(f"truth: values with {width} columns; give the {len(names)} drawn DoFs "
                     f"{names} or all {model.n_dofs} DoFs of the model")


def plot_posterior(model, post, dofs=None, truth=None, observed=None, n_points: int = 100,
                   query: int | None = None):
    """Prior of the recognized component and the posterior (mean +- 2 std, Fig. 7), titled
    with the component and, when the fit knew the demos' tasks, its task and ``p(k | y*)``.

    Args:
        model: the fitted InteractionProMP ``post`` was conditioned on.
        post: a Posterior of one query (or pass ``query`` to pick one of a batch).
        dofs: DoFs to draw, indices or names (default all D).
        truth: optional ``(phase (T,), values (T, Q))`` ground truth of the drawn DoFs, or
            ``(phase (T,), values (T, D))`` of all the model's DoFs (read by name).
        observed: optional ``(phase (n,), values (n, Q'), dof_names)`` observations to mark;
            ``(phase, values)`` alone means the values of the model's observed DoFs.
        n_points: number of phases in [0, 1] drawn.
        query: index of the query of a batched ``post``.

    Returns:
        a matplotlib Figure, one panel per DoF.
    """
    n_points = _check_points(n_points)
    if observed is not None:
        if not isinstance(observed, (tuple, list)) or len(observed) not in (2, 3):
            raise ValueError("observed: give (phase (n,), values (n, P)[, dof_names])")
        if len(observed) == 2:
            observed = (*observed, [model.dof_names[d] for d in model.observed])
        observed = (torch.as_tensor(observed[0]), torch.as_tensor(observed[1]), observed[2])
    z = torch.linspace(0, 1, n_points, dtype=model.dtype)
    dist = post.trajectory(z, dofs)
    if truth is not None:
        truth = _truth_columns(model, truth, dist.dof_names)
    prior = model.trajectory(z, dofs)
    mean, std = dist.mean, dist.std
    comp = post.component
    n_queries = int(comp.shape[0]) if comp.ndim else None
    if query is None and n_queries is not None:
        raise ValueError(f"post holds {n_queries} queries: pass query= (0 .. "
                         f"{n_queries - 1}) to draw one")
    if query is not None:
        if n_queries is None:
            raise ValueError("query: post holds a single query; leave query=None")
        if isinstance(query, bool) or not isinstance(query, numbers.Integral) or \
                not -n_queries <= int(query) < n_queries:
            raise ValueError(f"query: {query!r} is not an index of the {n_queries} queries "
                             f"of post")
        mean, std, comp = mean[query], std[query], comp[query]
    plt = pyplot()
    k = int(comp)
    fig, axes = _grid(len(dist.dof_names), plt)
    zc = z.cpu().numpy()
    for q, (ax, name) in enumerate(zip(axes, dist.dof_names)):
        pm, ps = prior.mean[k, :, q].cpu().numpy(), prior.std[k, :, q].cpu().numpy()
        ax.fill_between(zc, pm - 2 * ps, pm + 2 * ps, color="0.6", alpha=0.3, label="prior")
        m, s = mean[:, q].detach().cpu().numpy(), std[:, q].detach().cpu().numpy()
        ax.plot(zc, m, color="C3", lw=1.5, label="posterior")
        ax.fill_between(zc, m - 2 * s, m + 2 * s, color="C3", alpha=0.25)
        if truth is not None:
            ax.plot(truth[0].numpy(), truth[1][:, q].numpy(), "k--", lw=1, label="truth")
        if observed is not None and name in observed[2]:
            j = list(observed[2]).index(name)
            ax.plot(observed[0].numpy(), observed[1][:, j].numpy(), "k.", ms=4, label="observed")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("phase z", fontsize=8)
    axes[0].legend(fontsize=7)
    names = getattr(model, "component_labels_", None)            # the task, when known
    probs = post.probs if query is None else post.probs[query]
    task = (f" ({names[k]}, p = {float(probs[k]):.2f})"
            if names is not None and names[k] is not None else "")
    fig.suptitle(f"recognized component {k}{task}", fontsize=9)
    fig.tight_layout()
    return fig


def plot_error_bars(x, mean, std, labels=None, xlabel="", ylabel="", title="", paper=None):
    """Bars of ``mean +- std`` over folds (Fig. 11, 13c, 16, 17b).

    Args:
        x: the X values (tick labels), length P.
        mean: P values, or one list of P values per series.
        std: the same shape as ``mean``.
        labels: optional series names.
        xlabel: X axis label.
        ylabel: Y axis label.
        title: the title.
        paper: optional P reference values drawn as black markers.

    Returns:
        a matplotlib Figure.
    """
    import numpy as np

    series_m = [list(mean)] if np.ndim(mean) == 1 else [list(m) for m in mean]
    series_s = [list(std)] if np.ndim(std) == 1 else [list(s) for s in std]
    for name, series in (("mean", series_m), ("std", series_s)):
        for m in series:
            if len(m) != len(x):
                raise ValueError(f"plot_error_bars: {name} has {len(m)} values for the "
                                 f"{len(x)} x values")
    if len(series_s) != len(series_m):
        raise ValueError(f"plot_error_bars: {len(series_s)} std series for {len(series_m)} "
                         f"mean series")
    plt = pyplot()
    labels = labels or [None] * len(series_m)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    w = 0.8 / len(series_m)
    xs = np.arange(len(x))
    for i, (m, s, lab) in enumerate(zip(series_m, series_s, labels)):
        ax.bar(xs + (i - (len(series_m) - 1) / 2) * w, m, w, yerr=s, capsize=3, label=lab)
    if paper is not None:
        ax.plot(xs, paper, "k*", ms=8, label="paper")
    ax.set_xticks(xs, [str(v) for v in x])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    if any(lab for lab in labels) or paper is not None:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def save_figure(fig, path) -> Path:
    """Save atomically (parent directories created) and close the figure; the format is
    the file's suffix when matplotlib writes it (``.png``, ``.svg``, ``.pdf``, ...), else PNG.

    Args:
        fig: a matplotlib Figure.
        path: the file.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    plt = pyplot()
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()               # the temporary name ends in .tmp
    if fmt not in fig.canvas.get_supported_filetypes():
        fmt = "png"
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format=fmt))
    finally:
        plt.close(fig)
    return path
