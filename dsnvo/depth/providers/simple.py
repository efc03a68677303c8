"""Depth providers without a network: none, the dataset's ground truth, a folder of maps,
and the explicit per-frame scale adapter for maps of unknown scale."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError, DepthError
from dsnvo.core.types import DepthMap, Frame

from .base import DepthProvider, check_size, check_depth_units, sanitize_depth


class NoneProvider:
    """No depth prior: the front end initialises seeds with its default range."""

    name = "none"
    metric = False
    has_sigma = False
    notes = ["no depth prior"]

    def predict(self, frame: Frame, camera: PinholeCamera) -> None:
        """No depth: always None (``frame`` and ``camera`` are not used)."""
        return None


class GTProvider:
    """The dataset's ground-truth depth (``frame.depth_gt``)."""

    name = "gt"
    metric = True
    has_sigma = False
    notes = ["ground-truth depth of the dataset"]

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap:
        """Depth of ``frame`` (the dataset's ground truth).

        Parameters
        ----------
        frame : Frame
            The frame; ``frame.depth_gt`` is used.
        camera : PinholeCamera
            Not used.

        Returns
        -------
        DepthMap
            Sanitised copy of ``frame.depth_gt`` (and its sigma, if any).

        Raises
        ------
        DepthError
            When the dataset has no ground-truth depth or its size differs.
        """
        if frame.depth_gt is None:
            raise DepthError(f"depth provider gt: the dataset has no ground-truth depth (frame {frame.index})")
        d = sanitize_depth(frame.depth_gt.depth)
        check_size(d, frame, self.name)
        sig = frame.depth_gt.sigma
        return DepthMap(d, None if sig is None else sanitize_depth(sig))


class LidarProvider:
    """A KITTI raw drive's LiDAR scan of the frame, projected into the camera (``frame.depth_gt`` of
    :class:`~dsnvo.data.kitti_raw.KittiRaw` read with ``lidar=True``): the metric oracle.
    A frame without a scan (partial drives) has no depth (None), as with ``none``.

    The projected scan covers a few per cent of the pixels, in rows some pixels apart, so the
    corners the front end picks rarely fall on one: ``fill`` (pixels, default 7) gives every
    empty pixel the nearest depth (the smallest, i.e. the foreground surface) within a
    ``fill`` x ``fill`` window; ``fill=0`` keeps the scan as it is.
    """

    name = "lidar"
    metric = True
    has_sigma = False

    def __init__(self, fill: int = 7):
        if fill < 0:
            raise ConfigError(f"depth provider lidar: fill must be >= 0 pixels, got {fill}")
        self.fill = int(fill)
        self.notes = ["LiDAR scans projected into the camera (nearest point per pixel"
                      + (f"; empty pixels take the nearest depth within {self.fill} px)" if self.fill else "; sparse)")]

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap | None:
        """The projected scan of ``frame`` (``camera`` is not used); None when the frame has none."""
        if frame.depth_gt is None:
            return None
        d = sanitize_depth(frame.depth_gt.depth)
        check_size(d, frame, self.name)
        if self.fill > 1:
            import cv2

            inv = np.where(d > 0, 1.0 / np.maximum(d, 1e-6), 0.0).astype(np.float32)
            near = cv2.dilate(inv, np.ones((self.fill, self.fill), np.uint8))  # largest 1/z: the nearest surface
            d = np.where(d > 0, d, np.where(near > 0, 1.0 / np.maximum(near, 1e-12), 0.0)).astype(np.float32)
        return DepthMap(d, None)


class FolderProvider:
    """Precomputed depth maps ``DIR/NNNNNN.npy`` (float metres) or ``DIR/NNNNNN.png`` (uint16, m*256).

    ``NNNNNN`` is the zero-padded frame index; ``.npy`` is preferred when both
    exist. This is how Monodepth2 or any other network's outputs come in: save
    metric depth per frame (or set ``ref=`` for maps of unknown scale).

    Parameters
    ----------
    directory : str or Path
        The folder of maps.
    metric : bool
        The maps are in metres (checked by :func:`check_depth_units`); False for
        maps of unknown scale, to be wrapped in a :class:`ScaleAdapter`.
    """

    has_sigma = False

    def __init__(self, directory, metric: bool = True):
        self.dir = Path(directory)
        if not self.dir.is_dir():
            raise DepthError(f"depth provider folder: {self.dir}: no such directory")
        self.name = f"folder:{self.dir}"
        self.metric = metric
        self.notes = [f"precomputed depth maps from {self.dir} (.npy metres or 16-bit PNG m*256)"]

    def path_for(self, index: int) -> Path | None:
        """``DIR/NNNNNN.npy`` or else ``DIR/NNNNNN.png`` of frame ``index``; None when neither exists."""
        for ext in (".npy", ".png"):
            p = self.dir / f"{index:06d}{ext}"
            if p.is_file():
                return p
        return None

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap:
        """Depth of ``frame`` (the map stored for ``frame.index``).

        Parameters
        ----------
        frame : Frame
            The frame; only its index and size are used.
        camera : PinholeCamera
            Not used.

        Returns
        -------
        DepthMap
            The stored map, metres (PNG: uint16 / 256), invalid pixels 0.

        Raises
        ------
        DepthError
            When the file is missing, unreadable, not 2-D, of the wrong size, or
            (``metric``) not in metres.
        """
        p = self.path_for(frame.index)
        if p is None:
            raise DepthError(f"depth provider folder: {self.dir / f'{frame.index:06d}.npy'} (or .png) not found")
        try:
            if p.suffix == ".npy":
                d = np.load(p, allow_pickle=False)
            else:
                import cv2

                raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
                if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
                    raise ValueError("expected a single-channel 16-bit PNG")
                d = raw.astype(np.float32) / 256.0
        except Exception as exc:
            raise DepthError(f"depth provider folder: {p}: unreadable depth map ({exc})") from None
        d = np.squeeze(np.asarray(d))
        if d.ndim != 2:
            raise DepthError(f"depth provider folder: {p}: expected a 2-D depth map, got shape {d.shape}")
        d = sanitize_depth(d)
        check_size(d, frame, self.name)
        if self.metric:
            check_depth_units(d, self.name)
        return DepthMap(d)


class ScaleAdapter:
    """Explicit per-frame scale for a provider of unknown scale.

    ``s = median(ref / pred)`` over pixels valid in both maps (the reference must
    be metric, e.g. ``stereo`` or ``gt``); the output is ``s * pred``. The last
    scale is in ``.last_scale``; ``notes`` states the adaptation.

    Parameters
    ----------
    inner : DepthProvider
        The provider of unknown scale.
    reference : DepthProvider
        A metric provider (``stereo``, ``gt``).
    min_pixels : int
        Fewest pixels valid in both maps to fit the scale on.
    """

    has_sigma = False
    metric = True

    def __init__(self, inner: DepthProvider, reference: DepthProvider, min_pixels: int = 100):
        if not reference.metric:
            raise ConfigError(f"scale reference {reference.name} is not metric")
        self.inner, self.reference, self.min_pixels = inner, reference, int(min_pixels)
        self.name = f"{inner.name}+scale({reference.name})"
        self.notes = list(inner.notes) + [f"scale unknown -> explicit per-frame median ratio against {reference.name}"]
        self.last_scale: float | None = None

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap:
        """Depth of ``frame`` (``inner``'s map times this frame's median ratio to ``reference``).

        Parameters
        ----------
        frame : Frame
            The frame.
        camera : PinholeCamera
            Passed to both providers.

        Returns
        -------
        DepthMap
            ``s * inner`` depth, metres (no sigma).

        Raises
        ------
        DepthError
            When fewer than ``min_pixels`` pixels are valid in both maps.
        """
        d = self.inner.predict(frame, camera)
        r = self.reference.predict(frame, camera)
        ok = d.valid() & r.valid()
        if ok.sum() < self.min_pixels:
            raise DepthError(f"depth provider {self.name}: only {int(ok.sum())} pixels to fit the scale on frame {frame.index}")
        s = float(np.median(r.depth[ok] / d.depth[ok]))
        self.last_scale = s
        return DepthMap(d.depth * s)
