"""Sparse model-based image alignment (Forster et al., ICRA 2014, sec. IV-A, eqs. 4-7).

Finds ``T_cur_ref`` minimising the photometric error of small patches around
reference features of known depth,

    sum_i sum_{o in patch} rho( I_cur(pi(T_cur_ref p_i) + o) - (g I_ref(u_i + o) + b) ),

by inverse-compositional Gauss-Newton (the Jacobian is evaluated once at the
reference, eq. 7), coarse to fine over pyramid levels. The affine brightness
parameters (gain ``g``, bias ``b``) are estimated jointly, so an exposure
change between the frames does not bias the motion. Update rule:
``T_cur_ref <- T_cur_ref * exp(-delta_xi)``, ``g += delta_g``, ``b += delta_b``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError

from .kernels.align import align_level
from .kernels.image import sample_bilinear
from .pyramid import to_level

@dataclass
class AlignOptions:
    """Pyramid and sparse image alignment (Forster et al. 2014, sec. IV-A).

    n_pyr_levels : pyramid levels (level 0 = full image), each a 2x2 box
        half-sampling of the previous one.
    align_max_level, align_min_level : coarsest / finest level of sparse
        image alignment (coarse to fine, both inclusive).
    align_patch_size : side of the square patch (px at the level) whose
        photometric error sparse alignment minimises (SVO: 4).
    align_max_iter : Gauss-Newton iterations per level.
    align_eps : stop a level when the update norm (xi, 6-vector) is below this.
    align_max_points : at most this many reference features are used (evenly
        subsampled), bounding the cost per frame.
    align_affine_brightness : estimate gain and bias (I_cur = g I_ref + b) so
        exposure changes do not break tracking.
    """

    n_pyr_levels: int = 5
    align_max_level: int = 4
    align_min_level: int = 2
    align_patch_size: int = 4
    align_max_iter: int = 30
    align_eps: float = 1e-6
    align_max_points: int = 300
    align_affine_brightness: bool = True

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise :class:`~dsnvo.core.errors.ConfigError` on an inconsistent value."""
        if self.n_pyr_levels < 1:
            raise ConfigError("frontend.n_pyr_levels must be >= 1")
        if not (0 <= self.align_min_level <= self.align_max_level < self.n_pyr_levels):
            raise ConfigError(
                "frontend: need 0 <= align_min_level <= align_max_level < n_pyr_levels, got "
                f"{self.align_min_level}, {self.align_max_level}, {self.n_pyr_levels}"
            )
        if self.align_patch_size < 2 or self.align_patch_size % 2:
            raise ConfigError("frontend.align_patch_size must be even and >= 2")
        if self.align_max_iter < 1:
            raise ConfigError("frontend.align_max_iter must be >= 1")


@dataclass
class AlignResult:
    """Outcome of :func:`sparse_align`.

    T_cur_ref : (4, 4) pose of the reference frame in the current camera frame.
    gain, bias : affine brightness ``I_cur = gain * I_ref + bias`` (1 and 0 when not estimated).
    n_used : reference features used at the finest level.
    chi2 : mean weighted squared residual (grey levels^2) at the finest level.
    iterations : Gauss-Newton iterations over all levels.
    """

    T_cur_ref: np.ndarray
    gain: float
    bias: float
    n_used: int
    chi2: float
    iterations: int


def robust_weights(r: np.ndarray, kernel: str, scale: float) -> np.ndarray:
    """IRLS weights of residuals ``r`` for a Tukey (c = 4.685) or Huber (k = 1.345) kernel at ``scale``."""
    x = np.abs(r) / max(scale, 1e-9)
    if kernel == "tukey":
        c = 4.685
        w = (1.0 - (x / c) ** 2) ** 2
        w[x > c] = 0.0
        return w
    k = 1.345
    return np.where(x <= k, 1.0, k / np.maximum(x, 1e-12))


def mad_scale(r: np.ndarray, floor: float) -> float:
    """Robust standard deviation 1.4826 * median(|r|), at least ``floor``."""
    if len(r) == 0:
        return floor
    return max(1.4826 * float(np.median(np.abs(r))), floor)


def _proj_jacobian(p: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """(N, 2, 6) d pi(exp(xi) p) / d xi at xi = 0, tangent order (rho, phi)."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    zi = 1.0 / z
    zi2 = zi * zi
    J = np.zeros((len(p), 2, 6))
    J[:, 0, 0] = fx * zi
    J[:, 0, 2] = -fx * x * zi2
    J[:, 0, 3] = -fx * x * y * zi2
    J[:, 0, 4] = fx * (1.0 + x * x * zi2)
    J[:, 0, 5] = -fx * y * zi
    J[:, 1, 1] = fy * zi
    J[:, 1, 2] = -fy * y * zi2
    J[:, 1, 3] = -fy * (1.0 + y * y * zi2)
    J[:, 1, 4] = fy * x * y * zi2
    J[:, 1, 5] = fy * x * zi
    return J


def sparse_align(
    ref_pyr: list[np.ndarray],
    cur_pyr: list[np.ndarray],
    camera: PinholeCamera,
    ref_uv: np.ndarray,
    ref_points: np.ndarray,
    T_cur_ref: np.ndarray,
    options: AlignOptions,
) -> AlignResult:
    """Align the current image to the reference features.

    ref_pyr, cur_pyr : pyramids (float32, level 0 first) of the two images.
    ref_uv : (N, 2) level-0 pixels of the reference features.
    ref_points : (N, 3) the features' 3-D points in the reference camera frame (metres or map units).
    T_cur_ref : (4, 4) initial guess (e.g. constant velocity).
    Returns the refined transform and brightness parameters.
    """
    o = options
    T = np.array(T_cur_ref, dtype=float)
    gain, bias = 1.0, 0.0
    if len(ref_uv) > o.align_max_points:
        sel = np.linspace(0, len(ref_uv) - 1, o.align_max_points).round().astype(int)
        ref_uv, ref_points = ref_uv[sel], ref_points[sel]
    ok = ref_points[:, 2] > 1e-6
    ref_uv, ref_points = ref_uv[ok], ref_points[ok]
    P = o.align_patch_size
    offs = np.arange(P) - (P - 1) * 0.5
    ox, oy = np.meshgrid(offs, offs)
    ox, oy = ox.ravel(), oy.ravel()
    npx = len(ox)
    n_used, chi2, total_iter = 0, np.inf, 0
    for level in range(o.align_max_level, o.align_min_level - 1, -1):
        cam = camera.pyramid_level(level)
        img_r, img_c = ref_pyr[level], cur_pyr[level]
        c = to_level(ref_uv, level)
        xs = (c[:, :1] + ox[None]).ravel()
        ys = (c[:, 1:] + oy[None]).ravel()
        R = sample_bilinear(img_r, xs, ys)
        gx = 0.5 * (sample_bilinear(img_r, xs + 1.0, ys) - sample_bilinear(img_r, xs - 1.0, ys))
        gy = 0.5 * (sample_bilinear(img_r, xs, ys + 1.0) - sample_bilinear(img_r, xs, ys - 1.0))
        good = np.isfinite(R) & np.isfinite(gx) & np.isfinite(gy)
        good_pt = good.reshape(-1, npx).all(axis=1)
        if good_pt.sum() < 6:
            continue
        pts = ref_points[good_pt]
        sel = np.repeat(good_pt, npx)
        R, gx, gy = R[sel], gx[sel], gy[sel]
        Jp = _proj_jacobian(pts, cam.fx, cam.fy)  # (n, 2, 6)
        JI = (gx.reshape(-1, npx, 1) * Jp[:, None, 0, :] + gy.reshape(-1, npx, 1) * Jp[:, None, 1, :]).reshape(-1, 6)
        JI = np.ascontiguousarray(JI)
        R = np.ascontiguousarray(R, dtype=np.float64)
        T, gain, bias, n_it, c2, nvis = align_level(
            img_c, pts, T, cam.fx, cam.fy, cam.cx, cam.cy, ox, oy, R, JI, float(gain), float(bias),
            o.align_affine_brightness, o.align_max_iter, o.align_eps)
        total_iter += n_it
        if nvis >= 0:  # a step was evaluated at this level
            chi2, n_used = c2, int(nvis)
    return AlignResult(T, float(gain), float(bias), n_used, float(chi2), total_iter)


__all__ = ["AlignResult", "sparse_align", "robust_weights", "mad_scale"]
