"""torchpromp: mixtures of Interaction Probabilistic Movement Primitives in PyTorch.

Implements Maeda et al., "Probabilistic movement primitives for coordination of multiple
human-robot collaborative tasks", Autonomous Robots 41 (2017). Optional parts
(``torchpromp.kinematics``, ``torchpromp.sim``, training and evaluation) import their heavy
dependencies lazily.
"""

from importlib import import_module

from .basis import RBFBasis
from .demos import Demonstrations
from .interaction import InteractionProMP
from .linalg import NotPositiveDefiniteError
from .mixture import ComponentCollapseError
from .online import OnlineConditioner
from .posterior import Posterior, TrajectoryDistribution

__version__ = "0.1.0"

_LAZY_MODULES = ("kinematics", "sim", "baselines", "alignment", "io", "training", "evaluation")


def align(trajectories, reference=0, method="smooth", **kwargs):
    """Time-align demos to a reference (Appendix); see :func:`torchpromp.alignment.align`."""
    from .alignment import align as _align

    return _align(trajectories, reference=reference, method=method, **kwargs)


def __getattr__(name):
    if name in _LAZY_MODULES:
        return import_module(f".{name}", __name__)
    raise AttributeError(f"module 'torchpromp' has no attribute {name!r}")


__all__ = [
    "ComponentCollapseError",
    "Demonstrations",
    "InteractionProMP",
    "NotPositiveDefiniteError",
    "OnlineConditioner",
    "Posterior",
    "RBFBasis",
    "TrajectoryDistribution",
    "__version__",
    "align",
]
