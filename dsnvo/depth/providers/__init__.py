"""Depth providers: one interface, many sources of per-frame depth.

``make_provider(spec)`` parses the ``--depth`` option:

=====================================================  ===========================================
``dsn[:CHECKPOINT][,engine=E]``                         the DSN (default: the shipped checkpoint
                                                        ``dsnvo/depth/weights/dsn_default.pt``);
                                                        E = auto|torch|channels_last|bf16|onnx|
                                                        onnx-int8|openvino|openvino-bf16|
                                                        openvino-int8 (``dsnvo.depth.net.engine``;
                                                        auto: ONNX Runtime)
``        [,calib=DIR]``                                images calibrating openvino-int8 (default:
                                                        a synthetic drive)
``        [,zoom=Z[+Z2...]]``                           also on centre crops zoomed by Z, Z2, ...
                                                        (one inference each; :class:`DSNProvider`)
``        [,adapt=1][,adapt_steps=N][,adapt_every=K]``  adapted online to the drive (torch;
``        [,adapt_lr=X][,adapt_sources=S]``             :mod:`dsnvo.depth.providers.adapt`)
``        [,adapt_level=0|1][,adapt_sparse=W]``
``torchscript:FILE[,output=depth|inverse|disparity]``   any network exported to TorchScript
``        [,scale=S][,size=HxW][,input=rgb|grey]``
``        [,ref=stereo|gt]``
``onnx:FILE[,input=rgb|grey][,size=WxH]``               any network exported to ONNX (ONNX Runtime;
``        [,output=depth|inverse|disparity]``           the model's metadata apply unless an
``        [,scale=S][,ref=stereo|gt]``                  option overrides them; :mod:`.onnx`)
``python:MODULE:CALLABLE[,KEY=VALUE...]``              a user's provider class or depth function
                                                        (a module or a ``.py`` file; :mod:`.plugin`);
                                                        also any name an installed package registers
                                                        in the ``dsnvo.depth_providers`` entry points
``monodepth2:DIR[,scale=S|stereo][,min=M][,max=M]``     a Monodepth2 encoder.pth + depth.pth folder
``        [,ref=stereo|gt]``                            (ResNet-18; :mod:`dsnvo.depth.providers.monodepth2`)
``folder:DIR[,ref=stereo|gt]``                          precomputed maps ``DIR/NNNNNN.npy`` (metres,
                                                        float) or ``DIR/NNNNNN.png`` (uint16, m*256)
``stereo[,corners=0|1][,scale=S][,lr=0|1]``             stereo matched at the front end's corners
``        [,sigma_rel=R]``                              (``corners=1``, default; dense SGBM on
                                                        demand; its sigma adds a relative depth
                                                        error R, default 0.02) or OpenCV
                                                        StereoSGBM everywhere (``corners=0``;
                                                        S < 1: on images
                                                        downscaled by S; lr: left-right check)
``gt``                                                  the dataset's ground-truth depth
``lidar[,fill=K]``                                      a KITTI raw drive's LiDAR scans projected into
                                                        the camera, empty pixels filled from the
                                                        nearest point within K px (default 7; 0:
                                                        sparse); a frame without a scan: no depth
``none``                                                no depth prior (returns ``None``)
=====================================================  ===========================================

Every provider returns a :class:`~dsnvo.core.types.DepthMap` in metres at the
frame's resolution. NaN, inf and negative pixels are set to 0 (invalid), never an
error. A map of the wrong size, or one whose values look like millimetres or
inverse depth (:func:`check_depth_units`), raises :class:`DepthError` naming the
provider.

Scale: a provider is ``metric`` when its output is in metres by construction
(``dsn``, ``stereo``, ``gt``, ``lidar``, ``torchscript`` / ``onnx`` with ``output=depth`` or an
explicit ``scale``). Inverse depth or disparity with no ``scale`` and no camera baseline
has an unknown scale: with ``ref=stereo|gt`` it is wrapped in an explicit
:class:`ScaleAdapter` (per-frame median ratio against the metric reference);
without a reference it is reported ``metric=False`` and its ``notes`` say the
scale is unknown. The chosen treatment is always written to ``.notes``.

Modules: :mod:`.base` (the :class:`DepthProvider` protocol, the checks and image
helpers every provider shares), :mod:`.simple` (``none``, ``gt``, ``lidar``, ``folder`` and
:class:`ScaleAdapter`), :mod:`.stereo` (``stereo``: dense SGBM), :mod:`.corner_stereo`
(``stereo``: matched at the asked-for pixels), :mod:`.network` (``dsn``,
``torchscript``), :mod:`.onnx` (``onnx``), :mod:`.plugin` (``python``, entry points), :mod:`.factory` (:func:`make_provider`,
:func:`split_depth_specs`), :mod:`.provenance` (:func:`trained_overlap`).
"""

from __future__ import annotations

from .base import (
    DEFAULT_CHECKPOINT,
    METRIC_SENSOR_KINDS,
    NETWORK_KINDS,
    PROVIDER_KINDS,
    PROVIDER_NAMES,
    DepthProvider,
    to_tensor,
    check_depth_units,
    frame_rgb,
    sanitize_depth,
)
from .factory import make_provider, split_depth_specs
from .network import DSNProvider, TorchScriptProvider
from .provenance import trained_overlap
from .simple import FolderProvider, GTProvider, LidarProvider, NoneProvider, ScaleAdapter
from .stereo import StereoProvider

__all__ = [
    "DEFAULT_CHECKPOINT",
    "METRIC_SENSOR_KINDS",
    "NETWORK_KINDS",
    "PROVIDER_KINDS",
    "PROVIDER_NAMES",
    "DepthProvider",
    "DSNProvider",
    "FolderProvider",
    "GTProvider",
    "LidarProvider",
    "NoneProvider",
    "ScaleAdapter",
    "StereoProvider",
    "TorchScriptProvider",
    "check_depth_units",
    "frame_rgb",
    "make_provider",
    "sanitize_depth",
    "split_depth_specs",
    "trained_overlap",
    "to_tensor",
]
