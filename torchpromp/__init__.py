"""torchpromp: mixtures of Interaction Probabilistic Movement Primitives in PyTorch.

Implements Maeda et al., "Probabilistic movement primitives for coordination of multiple
human-robot collaborative tasks", Autonomous Robots 41 (2017).

Layers (dependencies point one way): :mod:`torchpromp.core` (the math) <-
:mod:`torchpromp.data` <- :mod:`torchpromp.model` <- (:mod:`torchpromp.robotics`,
:mod:`torchpromp.alignment`, :mod:`torchpromp.baselines`, :mod:`torchpromp.sim`) <-
:mod:`torchpromp.extensions` <- :mod:`torchpromp.pipeline`: a module imports only from its own
layer or those to its left (within the middle group, :mod:`torchpromp.sim` uses
:mod:`torchpromp.robotics`; :mod:`torchpromp.progress` is a helper of alignment and
pipeline). Optional parts import their heavy dependencies lazily.
"""

from importlib import import_module

from .core.basis import RBFBasis
from .core.exceptions import (
    ComponentCollapseError,
    ConvergenceWarning,
    DegenerateComponentWarning,
    LabelDisagreementWarning,
)
from .core.linalg import NotPositiveDefiniteError
from .data.demonstrations import Demonstrations
from .model.interaction import InteractionProMP
from .model.online import OnlineConditioner
from .model.online_phase import PhaseEstimatingOnlineConditioner
from .model.phase_estimation import PhaseEstimate, condition_with_phase, estimate_phase
from .model.posterior import Posterior, TrajectoryDistribution
from .model.serialization import ModelFileError

__version__ = "0.1.0"

# subpackages, and the module names of the flat layout before 0.2 (kept as aliases)
_LAZY_MODULES = {
    "core": ".core", "model": ".model", "data": ".data", "robotics": ".robotics",
    "alignment": ".alignment", "baselines": ".baselines", "sim": ".sim",
    "pipeline": ".pipeline",
    "kinematics": ".robotics.kinematics", "io": ".data.formats",
    "training": ".pipeline.training", "evaluation": ".pipeline.evaluation",
    "experiments": ".pipeline.experiments.runner",
}


def align(trajectories, reference=0, method="smooth", **kwargs):
    """Time-align demos to a reference (Appendix, eq. 25-27); see
    :func:`torchpromp.alignment.align` for details.

    Args:
        trajectories: M arrays/tensors ``(T_i, D)`` (ragged) or a :class:`Demonstrations`.
        reference: index of the reference demo, a scalar int (default 0).
        method: ``"smooth"`` (default, the paper's smooth warps) or ``"dtw"``.
        **kwargs: the keywords of the method (:func:`torchpromp.alignment.smooth_warps` or
            :func:`torchpromp.alignment.dtw_warps`, e.g. ``progress=False``).

    Returns:
        ``(aligned, warps)``: the demos interpolated at their warps, each ``(T_ref, D)``
        (a :class:`Demonstrations` for a :class:`Demonstrations` input), and M float64
        warps ``(T_ref,)`` (fractional sample indices into each demo).
    """
    from .alignment import align as align_

    return align_(trajectories, reference=reference, method=method, **kwargs)


def select_n_components(demos, candidates=None, method="loocv", **kwargs):
    """Choose the number of mixture components by LOOCV prediction error or BIC; see
    :func:`torchpromp.pipeline.model_selection.select_n_components` for details.

    Args:
        demos: M :class:`Demonstrations` with their ``observed`` DoFs set.
        candidates: the K values to try (ints >= 1); default 1 .. 8, at most half the
            demos of a fit.
        method: ``"loocv"`` (default: the left-out demos' prediction error) or ``"bic"``.
        **kwargs: ``model_kwargs``, ``fraction``, ``tolerance``, ``n_obs``, ``progress``,
            ``n_jobs`` of :func:`torchpromp.pipeline.model_selection.select_n_components`.

    Returns:
        :class:`~torchpromp.pipeline.model_selection.ComponentSelection`
        (``.n_components``, the curve, ``.table()``).
    """
    from .pipeline.model_selection import select_n_components as select

    return select(demos, candidates, method, **kwargs)


def __getattr__(name):
    if name in _LAZY_MODULES:
        return import_module(_LAZY_MODULES[name], __name__)
    raise AttributeError(f"module 'torchpromp' has no attribute {name!r}")


__all__ = [
    "ComponentCollapseError",
    "ConvergenceWarning",
    "DegenerateComponentWarning",
    "Demonstrations",
    "InteractionProMP",
    "LabelDisagreementWarning",
    "ModelFileError",
    "NotPositiveDefiniteError",
    "OnlineConditioner",
    "PhaseEstimate",
    "PhaseEstimatingOnlineConditioner",
    "Posterior",
    "RBFBasis",
    "TrajectoryDistribution",
    "__version__",
    "align",
    "condition_with_phase",
    "estimate_phase",
    "select_n_components",
]
