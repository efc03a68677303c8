"""The :class:`DepthProvider` protocol and what every provider shares.

The protocol, the names of the provider kinds, the checks every map goes
through (:func:`sanitize_depth`, :func:`check_depth_units`, the size check) and
the image helpers of the network providers (RGB / grey conversion, resizing to
the network input and back).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import DepthError
from dsnvo.core.types import DepthMap, Frame


DEFAULT_CHECKPOINT = Path(__file__).resolve().parent.parent / "weights" / "dsn_default.pt"
PROVIDER_NAMES = ("dsn[:CHECKPOINT]", "torchscript:FILE", "onnx:FILE", "python:MODULE:CALLABLE", "monodepth2:DIR",
                  "folder:DIR", "stereo", "gt", "lidar", "none")
#: the ``KIND`` part of ``KIND[:ARG]`` specs
PROVIDER_KINDS = ("dsn", "torchscript", "onnx", "python", "monodepth2", "folder", "stereo", "gt", "lidar", "none")
#: kinds whose depth is a network's estimate (not a metric sensor): the camera-height adapter
#: applies to them, and ``frontend.standby_with_depth = "learned"`` turns the standby maps on for them
NETWORK_KINDS = ("dsn", "torchscript", "onnx", "python", "monodepth2", "folder")
#: kinds whose depth is measured in metres (stereo matching, LiDAR / ground-truth depth): the map
#: takes its scale from them, so the camera-height scale of the map is off for them by default
METRIC_SENSOR_KINDS = ("stereo", "gt", "lidar")


@runtime_checkable
class DepthProvider(Protocol):
    """Per-frame depth source.

    Attributes
    ----------
    name : str
        The provider as on the command line.
    metric : bool
        Output in metres with a known scale.
    has_sigma : bool
        ``DepthMap.sigma`` is filled.
    notes : list of str
        One-line notes on scale / intrinsics treatment, shown in run logs and
        depth-eval output.
    """

    name: str
    metric: bool
    has_sigma: bool
    notes: list[str]

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap | None:
        """Depth of ``frame`` (metres, the frame's resolution), or None for ``none``.

        Parameters
        ----------
        frame : Frame
            The frame (image, optional right image, color and ground truth).
        camera : PinholeCamera
            The frame's camera (focal length and baseline; may be None for
            providers that do not use it).

        Returns
        -------
        DepthMap or None
            (H, W) depth in metres, 0 = invalid, optional sigma.
        """
        ...


# --------------------------------------------------------------------------- checks
def sanitize_depth(depth: np.ndarray) -> np.ndarray:
    """float32 copy with NaN / inf / negative pixels set to 0 (invalid).

    Parameters
    ----------
    depth : array_like
        Depth map, metres.

    Returns
    -------
    ndarray
        float32 copy of ``depth``, invalid pixels 0.
    """
    d = np.array(depth, dtype=np.float32, copy=True)
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return d


def check_depth_units(depth, provider_name: str, row_trend: bool = True) -> None:
    """Raise DepthError when ``depth`` ((H, W) array or DepthMap) does not look like metres.

    * median of valid pixels > 500: probably millimetres (or m*256 PNG units read raw);
    * median < 0.2: probably inverse depth (1/m) or normalised disparity;
    * ``row_trend``: for a forward-looking camera, depth decreases towards the
      bottom rows (the ground comes closer). If the median of the bottom fifth is
      more than twice that of the band at 40-60 % height, the values *grow* with
      the row the way inverse depth / disparity do.

    Parameters
    ----------
    depth : ndarray or DepthMap
        (H, W) depth map to check.
    provider_name : str
        Named in the error message.
    row_trend : bool
        Also run the row-trend test (off for maps that are not from a
        forward-looking camera).

    Raises
    ------
    DepthError
        When one of the tests fails (fewer than 16 valid pixels: no test).
    """
    d = np.asarray(depth.depth if hasattr(depth, "depth") else depth)  # a DepthMap or one that duck-types it
    v = d[np.isfinite(d) & (d > 0)]
    if v.size < 16:
        return
    med = float(np.median(v))
    if med > 500:
        raise DepthError(f"depth provider {provider_name}: median depth {med:.1f} looks like millimetres, not metres")
    if med < 0.2:
        raise DepthError(f"depth provider {provider_name}: median depth {med:.3f} looks like inverse depth, not metres")
    if row_trend and d.ndim == 2 and d.shape[0] >= 10:
        h = d.shape[0]

        def band(a, b):
            x = d[int(a * h) : int(b * h)]
            x = x[np.isfinite(x) & (x > 0)]
            return float(np.median(x)) if x.size >= 8 else float("nan")

        mid, bottom = band(0.4, 0.6), band(0.8, 1.0)
        if np.isfinite(mid) and np.isfinite(bottom) and bottom > 2.0 * mid:
            raise DepthError(
                f"depth provider {provider_name}: values grow towards the bottom rows (median {mid:.2f} at mid height, "
                f"{bottom:.2f} at the bottom), like inverse depth or disparity, not metric depth"
            )


def check_size(depth: np.ndarray, frame: Frame, provider_name: str) -> None:
    """:class:`DepthError` naming the provider when ``depth`` is not the frame's size."""
    if depth.shape != tuple(frame.shape):
        raise DepthError(
            f"depth provider {provider_name}: depth map is {depth.shape[1]}x{depth.shape[0]}, frame {frame.index} is "
            f"{frame.shape[1]}x{frame.shape[0]}"
        )


def frame_rgb(frame: Frame) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a frame: ``frame.color`` or the grey image replicated.

    Parameters
    ----------
    frame : Frame
        The frame.

    Returns
    -------
    ndarray
        (H, W, 3) uint8.
    """
    if frame.color is not None:
        return np.asarray(frame.color)
    g = np.asarray(frame.image)
    return np.repeat(g[..., None], 3, axis=2)


def network_rgb(frame: Frame, grey: bool) -> np.ndarray:
    """(H, W, 3) uint8 input of a network: :func:`frame_rgb`, or for a network trained on grey
    images (``grey``) the grey image (of the colour frame when there is one) in all three channels."""
    if not grey:
        return frame_rgb(frame)
    g = grey_image(frame.color) if frame.color is not None else np.asarray(frame.image)
    return np.repeat(g[..., None], 3, axis=2)


def set_threads(threads):
    """``torch.set_num_threads(threads)`` when ``threads`` is given."""
    if threads:
        import torch

        torch.set_num_threads(int(threads))


def grey_image(img: np.ndarray) -> np.ndarray:
    """(H, W) uint8 grey image of an RGB or grey image of any dtype (clipped to 0-255)."""
    img = np.asarray(img)
    if img.ndim == 3:
        import cv2

        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    return img



def round32(x: int) -> int:
    """``x`` rounded down to a multiple of 32, at least 32 (network input sizes)."""
    return max(32, int(x) // 32 * 32)


def to_tensor(rgb: np.ndarray, size_hw):
    """(1, 3, h, w) float tensor in [0, 1] of an (H, W, 3) uint8 image resized to ``size_hw`` (INTER_AREA)."""
    import cv2
    import torch

    h, w = size_hw
    if rgb.shape[:2] != (h, w):
        rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
    return torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float() / 255.0


def resize_depth(d: np.ndarray, width: int, height: int) -> np.ndarray:
    """Depth map resized to ``width`` x ``height`` (bilinear; unchanged when it already fits)."""
    import cv2

    if d.shape == (height, width):
        return d
    return cv2.resize(d, (width, height), interpolation=cv2.INTER_LINEAR)
