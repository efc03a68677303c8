"""dsnvo.backend: keyframe bundle adjustment on GTSAM (the only package that imports gtsam).

Public API::

    from dsnvo.backend import BAOptions, optimize, full_ba, window_problem
    result = optimize(problem, BAOptions())      # dsnvo.core.bundle.BAProblem -> BAResult
    win = window_problem(whole_map, n_window=10) # local window + older observers as fixed keyframes
    poses, points, obs_inlier, point_valid = win.scatter(whole_map, optimize(win.problem))
    final = full_ba(whole_map)                   # --final-ba: only the oldest keyframe fixed
"""

from .ba import BAOptions, full_ba, optimize, reprojection_errors, validate_problem
from .window import Window, window_problem

__all__ = ["BAOptions", "optimize", "full_ba", "reprojection_errors", "validate_problem", "Window", "window_problem"]
