"""The library's own errors and warnings (scikit-learn style), so that users can filter
exactly them (``warnings.simplefilter("ignore", tp.ConvergenceWarning)``)."""


class ComponentCollapseError(RuntimeError):
    """A mixture component lost all its demos or its covariance became singular."""


class ConvergenceWarning(UserWarning):
    """EM stopped at ``max_iter`` before the change of its lower bound fell below ``tol``."""


class DegenerateComponentWarning(UserWarning):
    """A mixture component is responsible for too few demos to estimate its covariance
    (its prediction falls back on the regularizer; use fewer components)."""


class LabelDisagreementWarning(UserWarning):
    """The fitted components split the demos unlike the task labels the demos carry, or
    one component was fitted to demos of several labelled tasks (``fit`` does not use
    labels unless ``fit(demos, labels=True)``)."""


def user_stacklevel() -> int:
    """The ``stacklevel`` for ``warnings.warn`` that points at the first frame outside the
    package (the user's call), however deep inside the package the warning is raised
    (frames of Hydra, OmegaConf and Lightning Fabric count as inside: under ``train.py``
    the warning points at the program).

    Returns:
        the level, counted from the caller of this function (1 = that caller).
    """
    import os
    import sys

    inside = [os.path.dirname(os.path.dirname(os.path.abspath(__file__))) + os.sep]
    for name in _RUNNERS:               # under train.py / evaluate.py: past their machinery
        module = sys.modules.get(name)
        if module is not None and getattr(module, "__file__", None):
            inside.append(os.path.dirname(os.path.abspath(module.__file__)) + os.sep)
    prefixes = tuple(inside)
    frame, level = sys._getframe(1), 1
    while frame is not None and frame.f_code.co_filename.startswith(prefixes):
        frame, level = frame.f_back, level + 1
    return level


#: packages whose frames :func:`user_stacklevel` passes over, as the package's own
_RUNNERS = ("hydra", "omegaconf", "lightning_fabric")
