"""``dsnvo depth-eval``: depth metrics of a provider against ground-truth depth.

Datasets:

* ``kitti-depth``: a KITTI-Depth style folder (``rgb/``, ``depth/`` uint16 m*256,
  ``test_annotations.json``), e.g. a folder of KITTI Depth annotated frames - real
  annotated LiDAR depth; the camera is the annotation's intrinsics.
* ``kitti-odometry`` / ``synthetic``: a KITTI Odometry root and ``--seq``; the
  reference (``reference="auto"``) is ``frame.depth_gt`` when the dataset has it
  (synthetic), otherwise the ``stereo`` provider's SGBM depth when the sequence
  has right images, otherwise depth triangulated at tracked corners from the
  ground-truth poses (:mod:`dsnvo.depth.eval.pose_depth`; monocular clips such as
  KITTI 07); ``reference="stereo"`` / ``"poses"`` pick one. The output says which.

Metrics (:mod:`dsnvo.depth.eval.metrics`) are averaged over frames, with the Garg
crop (or Eigen crop indoors, or none) and a 0-``cap`` m range.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dsnvo.core.errors import ConfigError, EvalError
from dsnvo.core.types import Frame

from .metrics import METRIC_NAMES, aggregate, compute_metrics, eval_mask, pool_range_bins, range_bins


def evaluate_provider(provider, items, *, cap: float = 80.0, crop: str = "garg", max_frames: int | None = None,
                      frames: tuple[int, int] | None = None, bins: bool = False, corners: bool = False) -> dict:
    """Mean metrics over ``items`` = iterable of ``(frame, camera, gt (H, W) m)``.

    ``frames = (a, b)`` keeps frame indices ``a <= index < b``; ``max_frames`` caps the count.
    ``bins``: also ``m["bins"]``, error and signed bias per range bin
    (:func:`dsnvo.depth.eval.metrics.range_bins`); ``corners``: also ``m["corner_bins"]``,
    the same restricted to the pixels the front end would track (its corner
    detector on the frame, :func:`corner_mask`).

    Always: ``m["per_frame"]`` (index, pixels, AbsRel and median pred/true of each
    frame) and ``m["frame_ratio"]``, the 10th / 50th / 90th percentile of that
    median over the frames with at least ``FRAME_MIN_PIXELS`` pixels: how much the
    provider's scale changes from scene to scene, which a VO that takes its scale
    from the depth turns into scale drift.
    """
    per, per_bins, per_corner, per_frame = [], [], [], []
    for frame, cam, gt in items:
        if frames is not None and not (frames[0] <= frame.index < frames[1]):
            continue
        if max_frames is not None and len(per) >= max_frames:
            break
        dm = provider.predict(frame, cam)
        if dm is None:
            raise EvalError(f"depth provider {provider.name} gives no depth to evaluate")
        per.append(compute_metrics(dm.depth, gt, cap, crop))
        per_frame.append({"index": int(frame.index), "n": per[-1]["n"], "abs_rel": per[-1]["abs_rel"],
                          "ratio": median_ratio(dm.depth, gt, cap, crop)})
        if bins:
            per_bins.append(range_bins(dm.depth, gt, cap, crop))
        if corners:
            per_corner.append(range_bins(dm.depth, gt, cap, crop, mask=corner_mask(frame.image, gt)))
    if not per:
        raise EvalError("no frames to evaluate")
    out = aggregate(per)
    out["per_frame"] = per_frame
    r = [f["ratio"] for f in per_frame if f["n"] >= FRAME_MIN_PIXELS]
    out["frame_ratio"] = ({"frames": len(r), **dict(zip(("p10", "median", "p90"), map(float, np.percentile(r, [10, 50, 90]))))}
                          if r else {"frames": 0})
    if bins:
        out["bins"] = pool_range_bins(per_bins)
    if corners:
        out["corner_bins"] = pool_range_bins(per_corner)
    return out


#: pixels a frame needs for its median pred/true to count in ``frame_ratio``
FRAME_MIN_PIXELS = 20


def median_ratio(pred, gt, cap: float = 80.0, crop: str = "garg") -> float:
    """Median predicted / true depth over the evaluated pixels of one frame (nan if none)."""
    pred = np.asarray(pred, np.float64)
    m = eval_mask(np.asarray(gt, np.float64), cap, crop) & np.isfinite(pred) & (pred > 0)
    return float(np.median(pred[m] / np.asarray(gt, np.float64)[m])) if m.any() else float("nan")


def corner_mask(image, gt, radius: int = 2):
    """Pixels near the corners the front end detects on ``image`` (its default
    detector and grid), where ``gt`` is valid: the depths the VO's seeds start from.
    LiDAR is sparse, so a corner takes the ground truth within ``radius`` px."""
    import cv2

    from dsnvo.frontend.features import detect_corners
    from dsnvo.frontend.options import FrontendOptions

    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    uv, _ = detect_corners(img, FrontendOptions())
    m = np.zeros(np.asarray(gt).shape, np.uint8)
    for u, v in np.rint(uv).astype(int):
        if 0 <= v < m.shape[0] and 0 <= u < m.shape[1]:
            m[v, u] = 1
    if radius > 0:
        m = cv2.dilate(m, np.ones((2 * radius + 1, 2 * radius + 1), np.uint8))
    return m.astype(bool)


def kitti_depth_items(root):
    """``(frame, camera, gt depth (H, W) m)`` of every sample of a KITTI-Depth style folder."""
    import cv2

    from dsnvo.data.kitti_depth import KittiDepthSamples

    ds = KittiDepthSamples(root)
    for i, (name, rgb, depth, cam) in enumerate(ds):
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        yield Frame(i, 0.0, grey, None, rgb, depth), cam, depth.depth


def _open_reader(root, seq, dataset: str):
    """The reader of ``seq`` under ``root``: a :class:`~dsnvo.data.kitti.KittiOdometry` sequence
    (also the synthetic layout), or for ``kitti-raw`` a :class:`~dsnvo.data.kitti_raw.KittiRaw`
    drive with its LiDAR projected as ``depth_gt``."""
    if dataset == "kitti-raw":
        from dsnvo.data.kitti_raw import KittiRaw, resolve_raw_drive

        drive = resolve_raw_drive(root, seq)
        if drive is None:
            raise ConfigError(f"--data {root}: no KITTI raw drive {seq!r} there (expected DATE/DATE_drive_NNNN_sync)")
        return KittiRaw(drive, lidar=True)
    from dsnvo.data.kitti import KittiOdometry

    return KittiOdometry(root, seq)


def _odometry_items(ds, reference, frames: tuple[int, int | None] | None = None):
    """``(frame, camera, reference depth)`` of the frames ``a <= index < b`` of ``frames``
    (all by default) of the sequence read by ``ds``; ``reference`` None = ``depth_gt``."""
    cam = ds.camera
    a, b = frames or (0, None)
    for fr in ds.iter_frames(a, b):
        if not hasattr(fr, "image"):
            continue  # DroppedFrame
        if reference is None:
            gt = fr.depth_gt.depth
        else:
            gt = reference.predict(fr, cam).depth
        yield fr, cam, gt


def _odometry_has_gt(root, seq, dataset: str = "kitti-odometry") -> tuple[bool, object]:
    """(whether the first readable frame has ``depth_gt``, the sequence's reader)."""
    ds = _open_reader(root, seq, dataset)
    for fr in ds.iter_frames():
        if hasattr(fr, "image"):
            return fr.depth_gt is not None, ds
    raise EvalError(f"{root}: sequence {seq} has no readable frame")


#: ``depth_eval(reference=...)`` choices
REFERENCES = ("auto", "stereo", "poses")


def _odometry_reference(ds, reference: str, has_gt: bool):
    """(provider or None for ``depth_gt``, what to call it) for ``reference`` (module docstring)
    on the sequence read by ``ds`` (a :class:`~dsnvo.data.kitti.KittiOdometry`)."""
    from .pose_depth import PoseDepthReference
    from ..providers import StereoProvider

    if reference not in REFERENCES:
        raise ConfigError(f"--reference must be one of {', '.join(REFERENCES)}, got {reference!r}")
    if reference == "auto":
        reference = "gt" if has_gt else "stereo" if ds.has_right else "poses"
    if reference == "gt":
        if getattr(ds, "lidar", False):
            return None, f"LiDAR scans of the raw drive ({ds.velo_dir}) projected into the camera, sparse"
        return None, "dataset ground-truth depth (depth_gt)"
    if reference == "stereo":
        if not ds.has_right:
            raise EvalError(f"{ds.seq_dir}: no right images for a stereo reference")
        return StereoProvider(), "SGBM stereo depth (stereo provider) as pseudo ground truth"
    src = f"{ds.root / 'poses' / (ds.seq + '.txt')}"
    return (PoseDepthReference(ds, source=src),
            f"depth triangulated at tracked corners from the ground-truth poses ({src}), sparse")


def format_metrics(m: dict) -> str:
    """Metric names over their values, one column each."""
    names = [k for k in METRIC_NAMES if k in m] + (["coverage"] if "coverage" in m else [])
    head = " ".join(f"{k:>9}" for k in names)
    vals = " ".join(f"{m[k]:9.4f}" for k in names)
    return head + "\n" + vals


def format_bins(bins: list[dict], what: str) -> str:
    """One line per range bin: pixels, median pred/true, AbsRel, delta1."""
    rows = [f"per range ({what}):    range       n  pred/true  abs_rel      d1"]
    for b in bins:
        rng = f"{b['lo']:.0f}-{b['hi']:.0f}m"
        rows.append(f"{'':22}{rng:>7} {b['n']:>7d} {b['ratio']:>10.3f} {b['abs_rel']:>8.3f} {b['d1']:>7.3f}")
    return "\n".join(rows)


def format_frame_ratio(fr: dict) -> str:
    """The line on the scale's change from frame to frame (:func:`evaluate_provider`'s ``frame_ratio``)."""
    if not fr.get("frames"):
        return f"per frame: no frame with >= {FRAME_MIN_PIXELS} pixels"
    return (f"per frame (median pred/true of each of {fr['frames']} frames with >= {FRAME_MIN_PIXELS} pixels): "
            f"p10 {fr['p10']:.3f}, median {fr['median']:.3f}, p90 {fr['p90']:.3f}")


def seen_note(provider, root, seq: str, frames: tuple[int, int] | None = None, seq_dir=None) -> str | None:
    """A one-line warning when ``provider`` is a network trained on frames of ``seq``
    under ``root`` (or of the folder ``seq_dir``; checkpoint ``meta["trained_on"]``), else None."""
    from ..providers import trained_overlap

    return trained_overlap(provider, root, seq, frames, seq_dir=seq_dir)


def depth_eval(data: str, *, dataset: str = "kitti-depth", depth: str = "dsn", seq: str | None = None,
               cap: float = 80.0, crop: str = "garg", max_frames: int | None = None, frames: str | None = None,
               threads: int | None = None, reference: str = "auto") -> "DepthEvalReport":
    """Depth metrics of a provider against ground-truth depth (``dsnvo depth-eval``).

    Parameters
    ----------
    data : str
        KITTI-Depth style folder, a KITTI Odometry / synthetic root, or a KITTI raw root (date folders).
    dataset : str
        ``kitti-depth``, ``kitti-odometry``, ``kitti-raw`` (the drive's LiDAR is the reference) or ``synthetic``.
    depth : str
        Provider spec (``dsn[:CKPT]``, ``stereo``, ``folder:DIR``, ...).
    seq : str, optional
        Sequence (required for kitti-odometry / kitti-raw / synthetic; a raw drive as
        ``2011_09_26_drive_0009_sync`` or ``2011_09_26/0009``).
    cap : float
        Largest depth evaluated (m).
    crop : str
        ``garg``, ``eigen`` or ``none``.
    max_frames : int, optional
        At most this many frames.
    frames : str, optional
        Frame index range ``A:B`` (B exclusive).
    threads : int, optional
        Torch CPU threads.
    reference : str
        ``auto``, ``stereo`` or ``poses``: the reference depth of kitti-odometry /
        synthetic sequences (module docstring).

    Returns
    -------
    DepthEvalReport
        Metrics (with ``bins`` and ``corner_bins``) and where they come from.
    """
    from ..providers import make_provider

    if dataset == "kitti-depth":
        if reference != "auto":
            raise ConfigError(f"--reference {reference}: a kitti-depth folder has its own LiDAR reference")
        if not Path(data).is_dir():
            raise ConfigError(f"--data {data}: no such directory")
        first = next(iter(kitti_depth_items(data)))
        provider = make_provider(depth, camera=first[1], threads=threads)
        items = kitti_depth_items(data)
        gt_source = "KITTI Depth annotated LiDAR depth"
    else:
        if not seq:
            raise ConfigError(f"--seq is required for --dataset {dataset}")
        has_gt, ds = _odometry_has_gt(data, seq, dataset)
        provider = make_provider(depth, camera=ds.camera, threads=threads)
    rng = None
    if frames:
        try:
            a, b = frames.split(":")
            rng = (int(a or 0), int(b) if b else 10**9)
        except ValueError:
            raise ConfigError(f"--frames must look like A:B, got {frames!r}") from None
    if dataset != "kitti-depth":
        ref, gt_source = _odometry_reference(ds, reference, has_gt)
        items = _odometry_items(ds, ref, rng)  # the reference only for the frames evaluated
    m = evaluate_provider(provider, items, cap=cap, crop=crop, max_frames=max_frames, frames=rng, bins=True, corners=True)
    seen = seen_note(provider, data, seq if dataset != "kitti-depth" else "kitti-depth", rng,
                     seq_dir=ds.seq_dir if dataset == "kitti-raw" else None)
    return DepthEvalReport(provider=provider.name, provider_notes=list(provider.notes), seen=seen, dataset=dataset,
                           data=str(data), seq=seq, reference=gt_source, crop=crop, cap=cap, metrics=m,
                           frames=frames if rng else None)


@dataclass
class DepthEvalReport:
    """Result of :func:`depth_eval`.

    Parameters
    ----------
    provider : str
        Provider name.
    provider_notes : list of str
        What the provider says about itself (checkpoint, scaling).
    seen : str or None
        Warning when the network was trained on the evaluated frames.
    dataset, data, seq : str
        What was evaluated.
    reference : str
        Where the ground truth came from.
    crop : str
        Evaluation crop.
    cap : float
        Largest depth evaluated (m).
    metrics : dict
        Mean metrics over frames, with ``bins`` and ``corner_bins`` per range bin.
    frames : str or None
        Frame index range given.
    """

    provider: str
    provider_notes: list
    seen: str | None
    dataset: str
    data: str
    seq: str | None
    reference: str
    crop: str
    cap: float
    metrics: dict
    frames: str | None = None

    def to_json(self) -> dict:
        """What ``--json`` writes."""
        return {"provider": self.provider, "notes": self.provider_notes + ([self.seen] if self.seen else []),
                "dataset": self.dataset, "data": self.data, "seq": self.seq, "reference": self.reference,
                "crop": self.crop, "cap": self.cap, "metrics": self.metrics}

    def format(self) -> str:
        """The text ``dsnvo depth-eval`` prints."""
        m = self.metrics
        lines = [
            f"depth-eval: provider {self.provider} on {self.dataset} {self.data}" + (f" seq {self.seq}" if self.seq else ""),
            f"reference: {self.reference}; crop {self.crop}; cap 0-{self.cap:g} m; {m['frames']} frames"
            + (f" (indices {self.frames})" if self.frames else "") + f", {m['n']} pixels",
            f"provider: {'; '.join(self.provider_notes)}",
            format_metrics(m),
            format_bins(m["bins"], "all pixels"),
            format_bins(m["corner_bins"], "front-end corners"),
            format_frame_ratio(m["frame_ratio"]),
        ] + ([f"note: {self.seen}"] if self.seen else [])
        return "\n".join(lines)
