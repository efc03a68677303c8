"""Metric depth from the stereo pair: OpenCV StereoSGBM with confidence filters."""

from __future__ import annotations

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError, DepthError
from dsnvo.core.types import DepthMap, Frame

from .base import grey_image


def stereo_pair(frame: Frame, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """The frame's grey left and right images; :class:`DepthError` without a baseline, without a
    right image or when the two differ in size."""
    if camera is None or not camera.baseline > 0:
        raise DepthError("depth provider stereo: the camera has no stereo baseline (monocular sequence?)")
    if frame.right is None:
        raise DepthError(f"depth provider stereo: frame {frame.index} has no right image")
    left, right = grey_image(frame.image), grey_image(frame.right)
    if left.shape != right.shape:
        raise DepthError(
            f"depth provider stereo: left image {left.shape[1]}x{left.shape[0]} and right image "
            f"{right.shape[1]}x{right.shape[0]} differ in size (frame {frame.index})"
        )
    return left, right


class StereoProvider:
    """Semi-global block matching (Hirschmueller 2008, OpenCV StereoSGBM) on the right image.

    ``depth = fx * baseline / disparity`` (metres). Only confident pixels are kept
    (the others are 0 = invalid), so the map can serve as pseudo ground truth:

    * SGBM's own uniqueness test (``uniqueness`` %) and speckle filter;
    * a left-right consistency check (``lr_check``): the disparity of the right
      image (SGBM on the mirrored pair) must agree within ``max_lr_diff`` px;
    * a texture test: the mean absolute horizontal gradient over the block must
      be at least ``min_texture`` grey levels (flat road / sky are ambiguous);
    * a range cut: disparity >= ``min_disparity_px`` (depth <= fx b / that);
      ``max_depth`` (metres) tightens it further when given.

    ``sigma = depth^2 / (fx b) * sigma_disp``: first-order propagation of a
    ``sigma_disp`` px disparity error, so far points weigh less. SGBM's
    disparity is sub-pixel (1/16 px, parabolic fit of the matching cost).
    ``last_kept`` is the fraction of pixels kept on the last frame.

    Parameters
    ----------
    num_disparities : int
        SGBM search range, pixels (a multiple of 16; scaled with ``downscale``).
    block_size : int
        SGBM block size, pixels (odd).
    sigma_disp : float
        Disparity noise, pixels, for ``sigma``.
    min_disparity_px : float
        Smallest disparity kept, pixels.
    lr_check : bool
        Run the left-right consistency check.
    max_lr_diff : float
        Largest left-right disagreement kept, pixels.
    min_texture : float
        Smallest mean absolute horizontal gradient over the block, grey levels.
    uniqueness : int
        SGBM ``uniquenessRatio``, percent.
    max_depth : float, optional
        Largest depth kept, metres.
    downscale : float
        Run SGBM on images resized by this factor (0.1-1; ``stereo,scale=S``).
    """

    name = "stereo"
    metric = True
    has_sigma = True

    def __init__(self, num_disparities: int = 128, block_size: int = 5, sigma_disp: float = 0.5, min_disparity_px: float = 3.0,
                 lr_check: bool = True, max_lr_diff: float = 1.0, min_texture: float = 2.0, uniqueness: int = 10,
                 max_depth: float | None = None, downscale: float = 1.0):
        import cv2

        # downscale < 1 (``stereo,scale=0.5``): SGBM on images resized by this factor with
        # num_disparities scaled alike; the disparity is resized back and divided by the factor
        # (benchmarks/stereo_speed.py)
        self.downscale = float(downscale)
        if not 0.1 <= self.downscale <= 1.0:
            raise ConfigError(f"stereo scale must be in [0.1, 1], got {downscale}")
        if self.downscale < 1.0:
            num_disparities = max(16, int(round(num_disparities * self.downscale / 16)) * 16)
        self.num_disparities = int(num_disparities)
        self.block_size = int(block_size)
        self.sigma_disp = float(sigma_disp)
        self.min_disparity_px = float(min_disparity_px)
        self.lr_check = bool(lr_check)
        self.max_lr_diff = float(max_lr_diff)
        self.min_texture = float(min_texture)
        self.max_depth = max_depth
        self.last_kept: float | None = None
        cn = 1
        self._sgbm = cv2.StereoSGBM_create(
            minDisparity=0,
            numDisparities=self.num_disparities,
            blockSize=block_size,
            P1=8 * cn * block_size**2,
            P2=32 * cn * block_size**2,
            disp12MaxDiff=1,
            uniquenessRatio=int(uniqueness),
            speckleWindowSize=100,
            speckleRange=2,
            mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
        )
        checks = ["left-right check" if self.lr_check else "no left-right check", f"texture >= {self.min_texture:g}",
                  f"disparity >= {self.min_disparity_px:g} px"] + ([f"depth <= {max_depth:g} m"] if max_depth else [])
        self.notes = [f"OpenCV StereoSGBM ({self.num_disparities} disparities, block {block_size}; {', '.join(checks)}), "
                      "depth = fx*b/disparity"]
        if self.downscale < 1.0:
            self.notes[0] += f", at {self.downscale:g}x resolution, disparity resized back"

    def disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """(H, W) float32 disparity in pixels (<= 0 where unmatched)."""
        if self.downscale < 1.0:
            return self._disparity_downscaled(left, right)
        return self._sgbm.compute(np.ascontiguousarray(left), np.ascontiguousarray(right)).astype(np.float32) / 16.0

    def _disparity_downscaled(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        import cv2

        h, w = left.shape[:2]
        sw, sh = max(16, int(round(w * self.downscale))), max(16, int(round(h * self.downscale)))
        small = [cv2.resize(np.ascontiguousarray(im), (sw, sh), interpolation=cv2.INTER_AREA) for im in (left, right)]
        d = self._sgbm.compute(small[0], small[1]).astype(np.float32) / 16.0
        up = cv2.resize(d, (w, h), interpolation=cv2.INTER_LINEAR) * (w / sw)
        # no value interpolated with an unmatched neighbour: the nearest low-res pixel must be matched too
        ok = cv2.resize((d > 0).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
        up[~ok] = 0.0
        return up

    def confident_disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """Disparity with every filter of the class docstring applied (0 = rejected)."""
        import cv2

        disp = self.disparity(left, right)
        ok = disp >= self.min_disparity_px
        if self.lr_check:
            disp_r = self.disparity(left=right[:, ::-1], right=left[:, ::-1])[:, ::-1]
            h, w = disp.shape
            cols = np.arange(w, dtype=np.float32)[None, :] - disp
            xr = np.clip(np.rint(cols), 0, w - 1).astype(np.int64)
            rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
            dr = disp_r[rows, xr]
            # the mirrored pass cannot match the right image's last num_disparities
            # columns (no search range there): those pixels are left unchecked
            checkable = xr < w - self.num_disparities / self.downscale
            ok &= (cols >= 0) & (~checkable | (np.abs(disp - dr) <= self.max_lr_diff))
        if self.min_texture > 0:
            gx = np.abs(cv2.Sobel(left, cv2.CV_32F, 1, 0, ksize=3)) / 4.0
            ok &= cv2.blur(gx, (self.block_size, self.block_size)) >= self.min_texture
        return np.where(ok, disp, 0.0).astype(np.float32)

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap:
        """Depth of ``frame`` (confident pixels only, 0 elsewhere).

        Parameters
        ----------
        frame : Frame
            The frame; needs ``frame.right``.
        camera : PinholeCamera
            Needs ``fx`` and a positive ``baseline`` (m).

        Returns
        -------
        DepthMap
            Depth ``fx b / disparity`` (metres) and sigma (metres).

        Raises
        ------
        DepthError
            Without a baseline or a right image, or when the two images differ
            in size.
        """
        left, right = stereo_pair(frame, camera)
        disp = self.confident_disparity(left, right)
        fb = camera.fx * camera.baseline
        ok = disp > 0
        if self.max_depth:
            ok &= disp >= fb / float(self.max_depth)
        depth = np.zeros_like(disp)
        depth[ok] = fb / disp[ok]
        sigma = np.zeros_like(disp)
        sigma[ok] = depth[ok] ** 2 / fb * self.sigma_disp
        self.last_kept = float(ok.mean())
        return DepthMap(depth, sigma)
