"""What a run reads from: the sequence (dataset root, frame range), the depth provider, run names."""

from __future__ import annotations

import os
import re
import warnings
from pathlib import Path

from dsnvo.core.errors import ConfigError, DataError

from .config import PipelineOptions


def set_threads(n: int) -> None:
    """Fix the thread count of OpenCV and of the BLAS/OpenMP pools (threadpoolctl) to ``n``."""
    import cv2

    cv2.setNumThreads(int(n))
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(int(n))
    except Exception:  # pragma: no cover - threadpoolctl missing
        pass


def parse_frames(spec: str | None, n: int) -> tuple[int, int]:
    """Frame range of ``--frames``.

    Parameters
    ----------
    spec : str or None
        ``"A:B"`` (either end may be empty); empty or None means the whole sequence.
    n : int
        Number of frames of the sequence.

    Returns
    -------
    tuple of int
        ``(start, stop)`` clipped to ``[0, n]``; :class:`ConfigError` when malformed or empty.
    """
    if not spec:
        return 0, n
    m = re.fullmatch(r"\s*(\d*)\s*:\s*(\d*)\s*", str(spec))
    if not m:
        raise ConfigError(f"--frames must look like A:B (e.g. 0:200), got {spec!r}")
    a = int(m.group(1)) if m.group(1) else 0
    b = int(m.group(2)) if m.group(2) else n
    b = min(b, n)
    if a >= b:
        raise ConfigError(f"--frames {spec}: empty range for a sequence of {n} frames")
    return a, b


def depth_spec(spec: str):
    """The parsed provider spec (:class:`~dsnvo.depth.providers.spec.DepthSpec`); ConfigError when malformed."""
    from dsnvo.depth.providers.spec import DepthSpec

    return DepthSpec.parse(spec)


def provider_kind(spec: str) -> str:
    """The ``KIND`` of a provider spec ``KIND[:ARG][,OPTIONS]`` (``dsn:/x.pt,engine=onnx`` -> ``dsn``);
    the name of a provider registered by an installed package is of kind ``python``."""
    return depth_spec(spec).kind


def provider_label(spec: str) -> str:
    """File-system friendly short name of a provider spec (:attr:`~dsnvo.depth.providers.spec.DepthSpec.label`).

    Examples: ``dsn:/x/m.pt`` -> ``dsn-m``, ``dsn,scale=height`` -> ``dsn-scale_height``.
    """
    return depth_spec(spec).label


def run_name(cfg: PipelineOptions) -> str:
    """Default run directory name: ``<provider label>-<ba|noba>-s<seed>``."""
    return f"{provider_label(cfg.depth.provider)}-{'ba' if cfg.backend.enabled else 'noba'}-s{cfg.run.seed}"


def make_depth_provider(cfg: PipelineOptions, camera):
    """The run's depth provider (``depth.provider``). The map's scale from the camera height is the
    front end's (``frontend.camera_height``, :mod:`dsnvo.frontend.ground_scale`)."""
    from dsnvo.depth.providers import make_provider

    return make_provider(cfg.depth.provider, camera=camera, device=cfg.depth.device, threads=cfg.run.threads)


def validate_provider_spec(spec: str) -> None:
    """:class:`ConfigError` when the kind of provider ``spec`` is unknown or an option is malformed."""
    depth_spec(spec)


def dataset_root(cfg: PipelineOptions, seq: str) -> Path:
    """Dataset root that holds ``seq``.

    A sequence found under ``data.root`` (or ``$DSNVO_DATA``) wins; a synthetic
    preset not found there is generated (and cached) on first use.
    """
    from dsnvo.data import synthetic

    root = cfg.data.root or os.environ.get("DSNVO_DATA", "")
    if seq in synthetic.PRESETS:
        if root and (Path(root) / "sequences" / seq).is_dir():
            # a sequence written under --data (e.g. a longer drive) wins over the cached preset
            warnings.warn(f"sequence {seq}: using {Path(root) / 'sequences' / seq} (found under the data root), not the cached preset")
            return Path(root)
        return Path(synthetic.ensure_preset(seq, cache_dir=cfg.data.cache or None))
    if not root:
        raise DataError(
            f"sequence {seq!r}: no dataset root given; pass --data ROOT (KITTI layout ROOT/sequences/{seq}/image_0) "
            f"or set $DSNVO_DATA, or run a synthetic preset instead (e.g. --seq sim00; presets: {', '.join(synthetic.PRESETS)})"
        )
    seq_dir = Path(root) / "sequences" / seq
    if not seq_dir.is_dir():
        raise DataError(
            f"no sequence at {seq_dir}: download KITTI Odometry (grey images, calibration, poses) into {root} "
            f"as sequences/{seq}/image_0, give a KITTI raw drive (--seq 2011_09_26_drive_0009_sync with ROOT "
            f"holding 2011_09_26/), or run a synthetic preset (--seq sim00; presets: {', '.join(synthetic.PRESETS)})"
        )
    return Path(root)


def raw_drive(root, seq: str) -> Path | None:
    """The KITTI raw drive folder ``seq`` names under ``root`` (else ``$DSNVO_DATA``); None when it is not one."""
    from dsnvo.data.kitti_raw import resolve_raw_drive

    root = root or os.environ.get("DSNVO_DATA", "")
    return resolve_raw_drive(root, seq) if root else None


def run_seq_name(root, seq: str) -> str:
    """The folder name a run of ``seq`` is written under: a raw drive's full name
    (``2011_09_26/0009`` -> ``2011_09_26_drive_0009_sync``) when ``root`` holds it, else ``seq``."""
    drive = raw_drive(root, seq)
    return drive.name if drive is not None else seq


def open_sequence(cfg: PipelineOptions, seq: str):
    """The reader of ``seq``: a KITTI raw drive (:class:`~dsnvo.data.kitti_raw.KittiRaw`) when the data
    root holds one by that name (``2011_09_26_drive_0009_sync`` or ``2011_09_26/0009``), else the
    :class:`~dsnvo.data.kitti.KittiOdometry` sequence (or synthetic preset). Right images are read only
    for stereo depth, the LiDAR only for the ``gt`` / ``lidar`` providers."""
    from dsnvo.data.kitti import KittiOdometry
    from dsnvo.data.kitti_raw import KittiRaw

    # Mono providers never read the right images (faster, and unaffected by a broken right camera).
    spec = depth_spec(cfg.depth.provider)
    stereo = spec.needs_right
    drive = raw_drive(cfg.data.root, seq)  # the synthetic presets' names are not drive names
    if drive is not None:
        return KittiRaw(drive, color=cfg.data.color, stereo=stereo, lidar=spec.needs_lidar)
    if spec.kind == "lidar":
        root = cfg.data.root or os.environ.get("DSNVO_DATA", "") or "the data root"
        raise ConfigError(f"depth provider lidar: {seq} is not a KITTI raw drive under {root} "
                          "(LiDAR scans are read from DATE/DATE_drive_NNNN_sync/velodyne_points)")
    root = dataset_root(cfg, seq)
    return KittiOdometry(root, seq, color=cfg.data.color, stereo=stereo)
