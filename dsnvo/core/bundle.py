"""Plain-array bundle-adjustment problem handed from the front end to the back end.

The front end fills a :class:`BAProblem`; the back end returns a
:class:`BAResult`. Neither side imports the other: these dataclasses are the
whole contract. Indices are positions in the arrays, not external ids.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .camera import PinholeCamera


def _arr(x, dtype, shape_tail=()):
    a = np.asarray(x, dtype=dtype)
    if a.size == 0:
        a = a.reshape((0,) + tuple(shape_tail))
    return a


@dataclass
class BAProblem:
    """Keyframes, points, observations and optional depth priors.

    Attributes (K keyframes, P points, M observations, Q depth priors)
    ----------
    camera : level-0 intrinsics of every keyframe.
    kf_ids : (K,) int64, caller's keyframe ids (returned unchanged).
    kf_poses : (K, 4, 4) float64 ``T_w_c``.
    kf_fixed : (K,) bool, keyframe held fixed (gauge; outside the window).
    point_ids : (P,) int64, caller's point ids.
    points : (P, 3) float64 world coordinates, metres.
    point_fixed : (P,) bool, point held fixed.
    obs_kf : (M,) int64 index into the keyframe arrays.
    obs_point : (M,) int64 index into the point arrays.
    obs_uv : (M, 2) float64 measured pixel at level 0.
    obs_level : (M,) int64 pyramid level the measurement was made at; the
        pixel noise is ``sigma_px * 2**level``.
    prior_point, prior_kf : (Q,) int64 point / keyframe index of each depth prior.
    prior_depth : (Q,) float64 predicted z-depth of the point in that keyframe, metres.
    prior_sigma : (Q,) float64 one-sigma of that depth, metres.
    """

    camera: PinholeCamera
    kf_ids: np.ndarray
    kf_poses: np.ndarray
    kf_fixed: np.ndarray
    point_ids: np.ndarray
    points: np.ndarray
    point_fixed: np.ndarray
    obs_kf: np.ndarray
    obs_point: np.ndarray
    obs_uv: np.ndarray
    obs_level: np.ndarray = field(default=None)  # type: ignore[assignment]
    prior_point: np.ndarray = field(default=None)  # type: ignore[assignment]
    prior_kf: np.ndarray = field(default=None)  # type: ignore[assignment]
    prior_depth: np.ndarray = field(default=None)  # type: ignore[assignment]
    prior_sigma: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self):
        self.kf_ids = _arr(self.kf_ids, np.int64)
        self.kf_poses = _arr(self.kf_poses, np.float64, (4, 4))
        self.kf_fixed = _arr(self.kf_fixed, bool)
        self.point_ids = _arr(self.point_ids, np.int64)
        self.points = _arr(self.points, np.float64, (3,))
        self.point_fixed = _arr(self.point_fixed, bool)
        self.obs_kf = _arr(self.obs_kf, np.int64)
        self.obs_point = _arr(self.obs_point, np.int64)
        self.obs_uv = _arr(self.obs_uv, np.float64, (2,))
        m = len(self.obs_kf)
        self.obs_level = np.zeros(m, np.int64) if self.obs_level is None else _arr(self.obs_level, np.int64)
        for name in ("prior_point", "prior_kf"):
            v = getattr(self, name)
            setattr(self, name, np.zeros(0, np.int64) if v is None else _arr(v, np.int64))
        for name in ("prior_depth", "prior_sigma"):
            v = getattr(self, name)
            setattr(self, name, np.zeros(0, np.float64) if v is None else _arr(v, np.float64))

    @property
    def num_keyframes(self) -> int:
        """Number of keyframes ``K`` (length of ``kf_ids``)."""
        return len(self.kf_ids)

    @property
    def num_points(self) -> int:
        """Number of points ``P`` (length of ``point_ids``)."""
        return len(self.point_ids)

    @property
    def num_observations(self) -> int:
        """Number of observations ``M`` (length of ``obs_kf``)."""
        return len(self.obs_kf)


@dataclass
class BAResult:
    """Refined state and diagnostics.

    kf_poses : (K, 4, 4) refined ``T_w_c`` (fixed keyframes unchanged).
    points : (P, 3) refined world points.
    obs_inlier : (M,) bool, False for observations rejected as outliers.
    point_valid : (P,) bool, False for points dropped (too few inlier observations).
    initial_error, final_error : RMS reprojection error in pixels over inlier
        observations before / after optimisation.
    iterations : optimiser iterations; time_s : wall time of the optimisation.
    """

    kf_poses: np.ndarray
    points: np.ndarray
    obs_inlier: np.ndarray
    point_valid: np.ndarray
    initial_error: float
    final_error: float
    iterations: int = 0
    time_s: float = 0.0
