"""The library's own errors and warnings (scikit-learn style), so that users can filter
exactly them (``warnings.simplefilter("ignore", tp.ConvergenceWarning)``)."""


class ComponentCollapseError(RuntimeError):
    """A mixture component lost all its demos or its covariance became singular."""


class ConvergenceWarning(UserWarning):
    """EM stopped at ``max_iter`` before the change of its lower bound fell below ``tol``."""


class DegenerateComponentWarning(UserWarning):
    """A mixture component is responsible for too few demos to estimate its covariance
    (its prediction falls back on the regularizer; use fewer components)."""


def user_stacklevel() -> int:
    """The ``stacklevel`` for ``warnings.warn`` that points at the first frame outside the
    package (the user's call), however deep inside the package the warning is raised.

    Returns:
        the level, counted from the caller of this function (1 = that caller).
    """
    import os
    import sys

    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__))) + os.sep
    frame, level = sys._getframe(1), 1
    while frame is not None and frame.f_code.co_filename.startswith(package):
        frame, level = frame.f_back, level + 1
    return level
