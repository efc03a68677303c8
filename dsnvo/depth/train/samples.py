"""Training data of the DSN: samples at the training size, their augmentation and batches.

* :func:`load_samples` - ``(rgb uint8 (H,W,3), depth float32 (H,W) m,
  intrinsics (fx,fy,cx,cy) px)`` at the training size, from synthetic /
  KITTI-odometry sequences (:class:`dsnvo.data.kitti.KittiOdometry`; target
  ``frame.depth_gt`` or SGBM stereo pseudo ground truth) or a KITTI-Depth folder;
* :func:`augment` - online augmentation: horizontal flip (p 0.5), rotation in
  +-1 deg outdoors / +-2.5 deg indoors, brightness [0.75, 1.25], colour
  [0.9, 1.1] and contrast [0.9, 1.1], each with p 0.5 (+ :func:`zoom_crop`);
* :func:`make_batch` - batch tensors (+ sparse input, + GT normals, + the stereo pair of
  ``--photometric``: ``pair``, ``pair_shift``, ``has_pair``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from dsnvo.core.errors import ConfigError, DataError

from .config import TrainOptions


@dataclass
class Sample:
    """One training sample at the training size.

    rgb : (H, W, 3) uint8 image.
    depth : (H, W) float32 target depth, metres, 0 = invalid.
    K : ``(fx, fy, cx, cy)`` intrinsics in px at this size.
    right_view : The right image of a stereo pair (:func:`right_view_sample`; training frames only).
    pair : The other image of the rectified stereo pair at the same size (``--photometric``), or None.
    pair_fb : Focal length (px, this size) x baseline (m): the pair's disparity is ``pair_fb / depth``.
    pair_dir : Unit direction in which a pixel's scene point moves in the pair: ``(-1, 0)`` for a left
        image and its right pair, ``(1, 0)`` for a right view and its left pair (turned by the augmentation).
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: tuple
    right_view: bool = False
    pair: np.ndarray | None = None
    pair_fb: float = 0.0
    pair_dir: tuple = (0.0, 0.0)


def resize_pair(rgb, depth, cam, height, width):
    """Image (area) and depth (nearest) resized to ``width x height``, with the resized intrinsics."""
    import cv2

    rgb_r = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
    depth_r = cv2.resize(depth.astype(np.float32), (width, height), interpolation=cv2.INTER_NEAREST)
    c = cam.resized(width, height)
    return Sample(rgb_r, depth_r, (c.fx, c.fy, c.cx, c.cy))


def parse_seq_spec(spec: str) -> tuple[str, int, int]:
    """``SEQ``, ``SEQ@STEP`` or ``SEQ@STEPxN``: use every STEP-th frame of that sequence (times
    ``--frame-step``), each training sample N times (a sampling weight: an exact but sparse LiDAR
    target has few pixels per frame and is worth more than a dense SGBM one). Returns
    (SEQ, STEP, N)."""
    name, _, tail = spec.partition("@")
    m = re.fullmatch(r"(\d+)(?:x(\d+))?", tail) if tail else None
    if tail and m is None:
        raise ConfigError(f"--seqs entry {spec!r}: expected SEQ, SEQ@STEP or SEQ@STEPxN with integers")
    k, rep = (int(m.group(1)), int(m.group(2) or 1)) if m else (1, 1)
    if k < 1 or rep < 1 or not name:
        raise ConfigError(f"--seqs entry {spec!r}: expected SEQ, SEQ@STEP or SEQ@STEPxN with STEP, N >= 1")
    return name, k, rep


@dataclass
class SampleSet:
    """What :func:`load_samples` returns.

    train, val : lists of :class:`Sample` (training set, validation set).
    source : one line describing the data (dataset, root, sequences, frame counts, target).
    trained_on : ``[{"root", "seq", "frames": [a, b], "target", ...}]`` per sequence (frame indices
        a <= i < b, before striding).
    kept : per stereo sequence: mean fraction of pixels the SGBM filters keep.
    """

    train: list
    val: list
    source: str
    trained_on: list
    kept: dict


def load_samples(cfg: TrainOptions) -> SampleSet:
    """Samples at ``cfg.height x cfg.width``: training set, validation set and provenance.

    Real sequences (stereo targets) lose their last ``val_frac`` of frames to the
    validation set; synthetic sequences with ground truth are all training data.
    """
    from ..providers import StereoProvider, frame_rgb

    if cfg.dataset == "kitti-depth":
        from dsnvo.data.kitti_depth import KittiDepthSamples

        ds = KittiDepthSamples(cfg.data)
        out = [resize_pair(rgb, d.depth, cam, cfg.height, cfg.width) for _, rgb, d, cam in ds]
        return SampleSet(out, [], f"kitti-depth {cfg.data} ({len(out)} frames)",
                         [{"root": str(Path(cfg.data).resolve()), "seq": "kitti-depth", "frames": [0, len(out)], "target": "lidar"}], {})
    if cfg.dataset not in ("synthetic", "kitti-odometry", "kitti-raw"):
        raise ConfigError(f"unknown dataset {cfg.dataset!r}")
    if not cfg.seqs:
        raise ConfigError("--seqs is required for synthetic / kitti-odometry / kitti-raw training")

    stereo = StereoProvider(max_depth=cfg.max_depth) if cfg.target in ("stereo", "auto") else None
    train_s: list[Sample] = []
    val_s: list[Sample] = []
    kinds: set[str] = set()
    trained_on, kept = [], {}
    for spec in cfg.seqs:
        seq, stride, repeat = parse_seq_spec(spec)
        ds = _open_training_sequence(cfg, seq)
        raw = type(ds).__name__ == "KittiRaw"
        gt_kind = "LiDAR depth" if raw else "ground-truth depth"
        cam = ds.camera
        n_total = len(ds)
        step = stride * max(1, cfg.frame_step)
        cut_stereo = n_total - int(round(cfg.val_frac * n_total))  # first validation frame of a stereo-target sequence
        items, kinds_seq, fracs = [], set(), []
        for k, fr in enumerate(ds.iter_frames()):
            if cfg.max_frames is not None and sum(not smp.right_view for _, smp in items) >= cfg.max_frames:
                break
            if k % step or not hasattr(fr, "image"):
                continue  # skipped by stride, or a DroppedFrame
            if cfg.target == "auto" and fr.depth_gt is not None:
                target, kind = fr.depth_gt.depth, gt_kind
            elif stereo is not None and fr.right is not None:
                target, kind = stereo.predict(fr, cam).depth, "SGBM stereo depth"
                fracs.append(stereo.last_kept)
            elif fr.depth_gt is not None and cfg.target != "stereo":
                target, kind = fr.depth_gt.depth, gt_kind
            elif raw and cfg.target in ("lidar", "gt"):
                continue  # a raw drive's frame without a LiDAR scan: no target (partial drives)
            else:
                raise DataError(f"{cfg.data}: sequence {seq} frame {fr.index} has no "
                                f"{'right image for a stereo target' if stereo is not None else 'ground-truth depth (use --target stereo)'}")
            kinds_seq.add(kind)
            smp = resize_pair(frame_rgb(fr), target, cam, cfg.height, cfg.width)
            rv = None
            if cfg.right_images and kind == "SGBM stereo depth" and fr.right is not None and fr.index < cut_stereo:
                rv = right_view_sample(fr, cam, stereo, cfg)
                fracs.append(stereo.last_kept)
            if cfg.photometric > 0 and fr.right is not None and cam.baseline > 0 and fr.index < cut_stereo:
                # each view is the other's pair, at the training size already (grey frames: the same resize)
                right = rv.rgb if rv is not None else _resize_image(_grey_rgb(fr.right), cfg)
                if rv is not None:
                    rv = with_pair(rv, smp.rgb, cam.baseline, (1.0, 0.0))
                smp = with_pair(smp, right, cam.baseline, (-1.0, 0.0))
            items.append((fr.index, smp))
            if rv is not None:
                items.append((fr.index, rv))
        kinds |= kinds_seq
        if not items:
            continue
        # real targets (stereo, LiDAR) hold out the last val_frac; synthetic ground truth is all training
        cut = cut_stereo if kinds_seq & {"SGBM stereo depth", "LiDAR depth"} else n_total
        tr = [smp for i, smp in items if i < cut for _ in range(repeat)]
        val_s += [smp for i, smp in items if i >= cut]
        train_s += tr
        last = max(i for i, _ in items if i < cut) + 1 if tr else 0
        trained_on.append({"root": str(Path(cfg.data).resolve()), "seq": ds.seq, "seq_dir": str(ds.seq_dir.resolve()),
                           "frames": [0, last], "stride": step, **({"repeat": repeat} if repeat > 1 else {}),
                           "target": " + ".join(sorted(kinds_seq)),
                           "views": "left + right" if any(smp.right_view for smp in tr) else "left"})
        if fracs:
            kept[seq] = float(np.mean(fracs))
    if not train_s:
        raise DataError(f"{cfg.data}: no frames in sequences {','.join(cfg.seqs)}")
    tgt = " + ".join(sorted(kinds))
    src = f"{cfg.dataset} {cfg.data} seqs {','.join(cfg.seqs)} ({len(train_s)} training + {len(val_s)} validation frames, target {tgt})"
    return SampleSet(train_s, val_s, src, trained_on, kept)


def _open_training_sequence(cfg: TrainOptions, seq: str):
    """The reader of a training sequence: a KITTI raw drive (``2011_09_26_drive_0009_sync`` or
    ``2011_09_26/0009``, under the root or its date folder, with its LiDAR as ``depth_gt`` unless
    the target is stereo), else a KITTI Odometry / synthetic sequence. A raw drive can sit beside
    ``sequences/`` in a mixed training root, whatever ``--dataset`` says."""
    from dsnvo.data.kitti import KittiOdometry
    from dsnvo.data.kitti_raw import KittiRaw, resolve_raw_drive

    drive = resolve_raw_drive(cfg.data, seq)
    if drive is not None:
        return KittiRaw(drive, lidar=cfg.target != "stereo", stereo=None)
    if cfg.dataset == "kitti-raw":
        raise DataError(f"{cfg.data}: no KITTI raw drive {seq!r} (expected DATE/DATE_drive_NNNN_sync)")
    return KittiOdometry(cfg.data, seq)


def _grey_rgb(img: np.ndarray) -> np.ndarray:
    """A grey image as 3 equal channels (colour images unchanged)."""
    img = np.ascontiguousarray(img)
    return np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img


def _resize_image(rgb: np.ndarray, cfg: TrainOptions) -> np.ndarray:
    """An image at the training size (INTER_AREA, as :func:`resize_pair`)."""
    import cv2

    return cv2.resize(rgb, (cfg.width, cfg.height), interpolation=cv2.INTER_AREA)


def with_pair(smp: Sample, pair: np.ndarray, baseline: float, direction: tuple) -> Sample:
    """``smp`` with ``pair`` (the other view, (H, W, 3) at the sample's size) as its stereo pair
    (``--photometric``): ``pair_fb`` from the sample's focal length and ``baseline`` (m)."""
    if pair.shape != smp.rgb.shape:
        raise ValueError(f"stereo pair of shape {pair.shape} for a sample of shape {smp.rgb.shape}")
    return replace(smp, pair=pair, pair_fb=float(smp.K[0] * baseline), pair_dir=tuple(direction))


def right_view_sample(fr, cam, stereo, cfg: TrainOptions) -> Sample:
    """The right image of ``fr`` as a training sample, with its SGBM depth.

    Mirroring both images and swapping them turns the right view into the left
    view of a rectified pair with the same baseline, so the same
    :class:`StereoProvider` (left-right check included) gives the right image's
    depth; both are mirrored back. The rectified right camera has the left one's
    intrinsics (KITTI's P1 differs from P0 only in its translation).
    """
    from dsnvo.core.types import Frame

    right, left = np.ascontiguousarray(fr.right[:, ::-1]), np.ascontiguousarray(fr.image[:, ::-1])
    depth = stereo.predict(Frame(fr.index, fr.timestamp, right, right=left), cam).depth[:, ::-1]
    smp = resize_pair(_grey_rgb(fr.right), np.ascontiguousarray(depth), cam, cfg.height, cfg.width)
    return Sample(smp.rgb, smp.depth, smp.K, right_view=True)


def zoom_crop(rgb: np.ndarray, depth: np.ndarray, K, z: float, rng: np.random.Generator):
    """Scale augmentation consistent with a fixed-focal network.

    The image is enlarged by ``z`` and cropped back to its size: it looks like the
    scene through a ``z`` times longer lens. A network that infers depth from
    apparent size for one focal length must then answer ``depth / z`` (an object
    of size S at depth Z spans ``z f S / Z = f S / (Z / z)`` pixels), which is
    also what the provider's ``f_in / f_train`` correction assumes. The crop keeps
    the horizon row (``cy``) within +-2 % of the height, so the ground plane
    still meets the image where a level camera sees it.
    """
    import cv2

    h, w = depth.shape
    fx, fy, cx, cy = K
    W, H = int(round(w * z)), int(round(h * z))
    big = cv2.resize(rgb, (W, H), interpolation=cv2.INTER_LINEAR)
    dbig = cv2.resize(depth, (W, H), interpolation=cv2.INTER_NEAREST)
    x0 = int(rng.integers(0, W - w + 1))
    y_c = int(round(cy * z - cy))  # keeps the principal point's row
    y0 = int(np.clip(y_c + rng.integers(-int(0.02 * h), int(0.02 * h) + 1), 0, H - h))
    rgb = big[y0 : y0 + h, x0 : x0 + w]
    depth = dbig[y0 : y0 + h, x0 : x0 + w] / z
    return rgb, depth, (fx * z, fy * z, cx * z - x0, cy * z - y0)


def augment(s: Sample, rng: np.random.Generator, indoor: bool = False, zoom: float = 1.0,
            brightness: float = 1.25, gamma: float = 1.0) -> Sample:
    """Online augmentation of the paper (flip, rotation, brightness, colour, contrast),
    plus the focal-consistent zoom of :func:`zoom_crop` when ``zoom > 1`` (p 0.5).

    ``brightness``: the gain is drawn from U(2 - b, b) (the paper's 0.75-1.25 by default) or,
    for ``b > 1.25``, log-uniform in [1 / b, b]; ``gamma > 1``: a gamma curve ``I^g`` with
    ``log g`` uniform in +-log(gamma) (p 0.5), after the other photometric changes. The
    network's depth depends on the image's exposure otherwise (shipped checkpoint on the
    KITTI LiDAR frames: median pred/true at 0-20 m 0.89, 0.94 at gamma 0.7, 0.79 at 1.4).

    A stereo pair (``s.pair``) goes through the same zoom, flip, rotation and
    photometric changes as the image (stacked as extra channels); the flip mirrors
    ``pair_dir`` and the rotation turns it. The zoom leaves ``pair_fb`` as it is:
    the disparity grows by ``z`` and the target depth shrinks by ``z``."""
    import cv2

    rgb = s.rgb.astype(np.float32) / 255.0
    if s.pair is not None:
        rgb = np.concatenate([rgb, s.pair.astype(np.float32) / 255.0], axis=2)
    pdir = np.asarray(s.pair_dir, np.float64)
    depth = s.depth
    fx, fy, cx, cy = s.K
    h, w = depth.shape
    if zoom > 1.0 and rng.random() < 0.5:
        rgb, depth, (fx, fy, cx, cy) = zoom_crop(rgb, depth, s.K, float(rng.uniform(1.0, zoom)), rng)
    if rng.random() < 0.5:
        rgb = rgb[:, ::-1]
        depth = depth[:, ::-1]
        cx = w - 1 - cx
        pdir = pdir * (-1.0, 1.0)
    lim = 2.5 if indoor else 1.0
    angle = rng.uniform(-lim, lim)
    M = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), angle, 1.0)
    pdir = M[:, :2] @ pdir  # warpAffine maps source to destination by M: displacements turn by its linear part
    rgb = cv2.warpAffine(np.ascontiguousarray(rgb), M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    depth = cv2.warpAffine(np.ascontiguousarray(depth), M, (w, h), flags=cv2.INTER_NEAREST, borderValue=0)
    if rng.random() < 0.5:
        rgb = rgb * (rng.uniform(2.0 - brightness, brightness) if brightness <= 1.25
                     else float(np.exp(rng.uniform(-np.log(brightness), np.log(brightness)))))
    if rng.random() < 0.5:
        c = rng.uniform(0.9, 1.1, size=3)
        rgb = rgb * (np.tile(c, rgb.shape[2] // 3))[None, None, :]
    if rng.random() < 0.5:
        mean = rgb[..., :3].mean()
        rgb = (rgb - mean) * rng.uniform(0.9, 1.1) + mean
    rgb = np.clip(rgb, 0.0, 1.0).astype(np.float32)
    if gamma > 1.0 and rng.random() < 0.5:
        rgb = (rgb ** np.float32(np.exp(rng.uniform(-np.log(gamma), np.log(gamma))))).astype(np.float32)
    pair = rgb[..., 3:] if s.pair is not None else None
    return Sample(rgb[..., :3], depth.astype(np.float32), (fx, fy, cx, cy), s.right_view, pair, s.pair_fb,
                  tuple(float(x) for x in pdir))


def _as_float(img: np.ndarray) -> np.ndarray:
    """An image as float32 in [0, 1] (uint8 / 255; float32 as it is)."""
    return img if img.dtype == np.float32 else img.astype(np.float32) / 255.0


def make_batch(samples: list[Sample], cfg: TrainOptions, rng: np.random.Generator, train: bool = True) -> dict:
    """Tensors: image (B,3,H,W) [0,1], depth (B,1,H,W) m, mask, K (B,4), sparse, normals."""
    from ..net.normals import normals_from_depth
    from .sparse import sample_sparse

    items = [augment(s, rng, cfg.indoor, cfg.zoom, cfg.aug_brightness, cfg.aug_gamma) if train else s for s in samples]
    img = np.stack([_as_float(it.rgb) for it in items])
    dep = np.stack([it.depth for it in items])[:, None]
    batch = {
        "image": torch.from_numpy(np.ascontiguousarray(img)).permute(0, 3, 1, 2).contiguous(),
        "depth": torch.from_numpy(np.ascontiguousarray(dep)),
        "K": torch.tensor([it.K for it in items], dtype=torch.float32),
    }
    batch["mask"] = (batch["depth"] > 1e-3) & (batch["depth"] < cfg.max_depth)
    if any(it.pair is not None for it in items):
        zero = np.zeros_like(img[0])
        pairs = np.stack([(_as_float(it.pair) if it.pair is not None else zero) for it in items])
        batch["pair"] = torch.from_numpy(np.ascontiguousarray(pairs)).permute(0, 3, 1, 2).contiguous()
        batch["pair_shift"] = torch.tensor([[d * it.pair_fb for d in it.pair_dir] for it in items], dtype=torch.float32)
        batch["has_pair"] = torch.tensor([it.pair is not None for it in items])
    if cfg.sparse_input:
        sp = np.stack([sample_sparse(np.where(it.depth < cfg.max_depth, it.depth, 0), cfg.sparse_input, rng) for it in items])
        batch["sparse"] = torch.from_numpy(sp[:, None])
    if cfg.normals:
        ns = np.stack([normals_from_depth(it.depth, *it.K) for it in items])  # (B,H,W,3)
        nt = torch.from_numpy(np.nan_to_num(ns)).permute(0, 3, 1, 2).contiguous()
        batch["normals"] = nt
        batch["normals_mask"] = torch.from_numpy(np.all(np.isfinite(ns), -1))[:, None] & batch["mask"]
    return batch
