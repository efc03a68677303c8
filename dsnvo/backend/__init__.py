"""dsnvo.backend: keyframe bundle adjustment on GTSAM (the only package that imports gtsam).

Public API::

    from dsnvo.backend import BAOptions, optimize, full_ba
    result = optimize(problem, BAOptions())   # dsnvo.core.bundle.BAProblem -> BAResult
"""

from .ba import BAOptions, full_ba, optimize, reprojection_errors, validate_problem

__all__ = ["BAOptions", "optimize", "full_ba", "reprojection_errors", "validate_problem"]
