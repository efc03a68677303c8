"""Pinhole camera model (numpy only).

Pixel convention: integer pixel ``(u, v)`` is the *centre* of column ``u`` /
row ``v`` (OpenCV/KITTI). Resizing an image by ``(sx, sy)`` therefore maps
``u' = (u + 0.5) * sx - 0.5``, which :meth:`PinholeCamera.resized` applies to
the principal point; a 2x2 box pyramid level is the same geometry, while
``cv2.pyrDown`` levels follow ``u_L = u_0 / 2**L`` (see
:meth:`PinholeCamera.pyramid_level`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics in pixels, image size in pixels, stereo baseline in metres.

    ``baseline`` is the distance from this camera to the right camera of the
    stereo pair (KITTI P1), 0 when the sequence is monocular.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    baseline: float = 0.0

    @classmethod
    def from_kitti(cls, P0: np.ndarray, width: int, height: int, P1: np.ndarray | None = None) -> "PinholeCamera":
        """From KITTI 3x4 projection matrices; baseline ``= -P1[0,3] / P1[0,0]``.

        Any translation in ``P0`` itself (cameras 2/3) is relative to camera 0 and
        is not part of the intrinsics.
        """
        P0 = np.asarray(P0, dtype=float).reshape(3, 4)
        baseline = 0.0
        if P1 is not None:
            P1 = np.asarray(P1, dtype=float).reshape(3, 4)
            baseline = float(-(P1[0, 3] - P0[0, 3]) / P1[0, 0])
        return cls(float(P0[0, 0]), float(P0[1, 1]), float(P0[0, 2]), float(P0[1, 2]), int(width), int(height), baseline)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (px)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)``."""
        return (self.width, self.height)

    def P(self, right: bool = False) -> np.ndarray:
        """KITTI-style 3x4 projection matrix of the left (or right) camera."""
        P = np.zeros((3, 4))
        P[:, :3] = self.K
        if right:
            P[0, 3] = -self.fx * self.baseline
        return P

    # geometry ---------------------------------------------------------------
    def project(self, points_c: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) -> pixels (N, 2). Points need ``z > 0``."""
        p = np.asarray(points_c, dtype=float)
        z = p[..., 2]
        u = self.fx * p[..., 0] / z + self.cx
        v = self.fy * p[..., 1] / z + self.cy
        return np.stack([u, v], axis=-1)

    def bearing(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) -> rays (N, 3) with ``z = 1``."""
        uv = np.asarray(uv, dtype=float)
        x = (uv[..., 0] - self.cx) / self.fx
        y = (uv[..., 1] - self.cy) / self.fy
        return np.stack([x, y, np.ones_like(x)], axis=-1)

    def backproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) and z-depth (N,) in metres -> camera-frame points (N, 3)."""
        return self.bearing(uv) * np.asarray(depth, dtype=float)[..., None]

    def in_image(self, uv: np.ndarray, border: float = 0.0) -> np.ndarray:
        """Boolean mask of pixels at least ``border`` px inside the image."""
        uv = np.asarray(uv, dtype=float)
        return (
            (uv[..., 0] >= border)
            & (uv[..., 1] >= border)
            & (uv[..., 0] <= self.width - 1 - border)
            & (uv[..., 1] <= self.height - 1 - border)
        )

    def pixel_grid(self) -> np.ndarray:
        """(H, W, 2) array of pixel-centre coordinates."""
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        return np.stack([u, v], axis=-1)

    # derived cameras ---------------------------------------------------------
    def _rescaled(self, sx: float, sy: float, width: int, height: int) -> "PinholeCamera":
        """Intrinsics of the image resampled by ``(sx, sy)`` (pixel-centre convention)."""
        return replace(self, fx=self.fx * sx, fy=self.fy * sy, cx=(self.cx + 0.5) * sx - 0.5,
                       cy=(self.cy + 0.5) * sy - 0.5, width=int(width), height=int(height))

    def resized(self, width: int, height: int) -> "PinholeCamera":
        """Camera of the image resized (not cropped) to ``width x height``."""
        return self._rescaled(width / self.width, height / self.height, width, height)

    def scaled(self, factor: float) -> "PinholeCamera":
        """Camera of the image scaled by ``factor`` (size rounded to whole pixels)."""
        return self._rescaled(factor, factor, round(self.width * factor), round(self.height * factor))

    def pyramid_level(self, level: int, method: str = "box") -> "PinholeCamera":
        """Camera of pyramid level ``level`` (image halved ``level`` times).

        ``method="box"`` (default, SVO's ``halfSample``): each output pixel is the
        mean of a 2x2 block, so ``u_L = (u_0 + 0.5) / 2**L - 0.5`` and the size is
        ``floor(w / 2)``. ``method="pyrdown"``: ``cv2.pyrDown`` centres output
        pixel ``i`` on input pixel ``2 i``, so ``u_L = u_0 / 2**L`` and the size
        is ``ceil(w / 2)``.
        """
        if method not in ("box", "pyrdown"):
            raise ValueError(f"pyramid method must be 'box' or 'pyrdown', got {method!r}")
        cam = self
        for _ in range(level):
            if method == "box":
                w, h = cam.width // 2, cam.height // 2
                cx, cy = (cam.cx + 0.5) * 0.5 - 0.5, (cam.cy + 0.5) * 0.5 - 0.5
            else:
                w, h = (cam.width + 1) // 2, (cam.height + 1) // 2
                cx, cy = cam.cx * 0.5, cam.cy * 0.5
            cam = replace(cam, fx=cam.fx * 0.5, fy=cam.fy * 0.5, cx=cx, cy=cy, width=w, height=h)
        return cam

    def cropped(self, x0: int, y0: int, width: int, height: int) -> "PinholeCamera":
        """Camera of the sub-image ``[y0:y0+height, x0:x0+width]``."""
        return replace(self, cx=self.cx - x0, cy=self.cy - y0, width=int(width), height=int(height))
