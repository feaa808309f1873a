"""The library's own errors and warnings (scikit-learn style), so that users can filter
exactly them (``warnings.simplefilter("ignore", tp.ConvergenceWarning)``)."""


class ComponentCollapseError(RuntimeError):
    """A mixture component lost all its demos or its covariance became singular."""


class ConvergenceWarning(UserWarning):
    """EM stopped at ``max_iter`` before the change of its lower bound fell below ``tol``."""


class DegenerateComponentWarning(UserWarning):
    """A mixture component is responsible for too few demos to estimate its covariance
    (its prediction falls back on the regularizer; use fewer components)."""
