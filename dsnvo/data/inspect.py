"""``dsnvo data check ROOT``: what dsnvo will read under a dataset root, before a run.

One row per sequence found: the layout (KITTI Odometry ``sequences/NN``, a KITTI raw drive
``DATE/DATE_drive_NNNN_sync`` under ROOT or ROOT as the date folder), its frames, the cameras
on disk, the ground truth (Odometry poses, or GPS/IMU packets) and the LiDAR scans or depth
maps; each sequence is opened with the reader ``dsnvo run`` uses, so a broken calibration or
an unreadable image shows here as that reader's one-line error, and what a partial drive lacks
as its notes.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from dsnvo.core.errors import DsnvoError

__all__ = ["scan_root", "format_scan"]


def _count(d: Path, pattern: str) -> int:
    return sum(1 for _ in d.glob(pattern)) if d.is_dir() else 0


def _opened(row: dict, reader) -> dict:
    """``row`` with the frame count of the sequence ``reader()`` opens and its warnings as notes, or
    the reader's one-line error."""
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            ds = reader()
        row["frames"] = ds.num_frames
        row["notes"] = [str(w.message) for w in caught]
    except DsnvoError as exc:
        row["frames"] = 0
        row["error"] = str(exc)
    return row


def _odometry_rows(root: Path) -> list[dict]:
    from dsnvo.data.kitti import KittiOdometry

    rows = []
    seqs = root / "sequences"
    for sd in sorted(p for p in seqs.iterdir() if p.is_dir()) if seqs.is_dir() else []:
        cams = [c for c in ("image_0", "image_1", "image_2", "image_3") if _count(sd / c, "*.png")]
        poses = root / "poses" / f"{sd.name}.txt"
        row = {"layout": "kitti-odometry", "seq": sd.name, "path": str(sd), "cameras": cams,
               "gt": f"poses ({sum(1 for _ in open(poses))} lines)" if poses.is_file() else "-",
               "depth": f"depth_0 ({_count(sd / 'depth_0', '*.png')})" if (sd / "depth_0").is_dir() else "-"}
        rows.append(_opened(row, lambda: KittiOdometry(root, sd.name)))
    return rows


def _raw_rows(root: Path) -> list[dict]:
    from dsnvo.data.kitti_raw import KittiRaw, is_raw_drive

    drives = [d for base in (root, *[p for p in sorted(root.iterdir()) if p.is_dir()]) for d in sorted(base.iterdir())
              if is_raw_drive(d)] if root.is_dir() else []
    rows = []
    for d in drives:
        cams = [c for c in ("image_00", "image_01", "image_02", "image_03") if _count(d / c / "data", "*.png")]
        n_oxts, n_velo = _count(d / "oxts" / "data", "*.txt"), _count(d / "velodyne_points" / "data", "*.bin")
        row = {"layout": "kitti-raw", "seq": d.name, "path": str(d), "cameras": cams,
               "gt": f"GPS/IMU ({n_oxts} packets)" if n_oxts else "-", "depth": f"LiDAR ({n_velo} scans)" if n_velo else "-"}
        rows.append(_opened(row, lambda: KittiRaw(d)))
    return rows


def scan_root(root) -> list[dict]:
    """Every sequence dsnvo can read under ``root`` (module docstring): dicts with ``layout``,
    ``seq``, ``path``, ``frames``, ``cameras``, ``gt``, ``depth`` and ``notes`` or ``error``."""
    root = Path(root)
    return _odometry_rows(root) + _raw_rows(root)


def format_scan(root, rows: list[dict]) -> str:
    """The table ``dsnvo data check`` prints, with the notes and errors under it."""
    if not rows:
        return (f"{root}: no KITTI Odometry sequence (sequences/NN/image_0) and no KITTI raw drive "
                "(DATE/DATE_drive_NNNN_sync/image_0N) found")
    head = f"{'layout':<15} {'sequence':<28} {'frames':>6}  {'cameras':<36} {'ground truth':<24} depth"
    out = [f"{root}:", head]
    for r in rows:
        out.append(f"{r['layout']:<15} {r['seq']:<28} {r['frames']:>6}  {','.join(r['cameras']) or '-':<36} "
                   f"{r['gt']:<24} {r['depth']}")
    for r in rows:
        if "error" in r:
            out.append(f"error: {r['seq']}: {r['error']}")
        for n in r.get("notes", []):
            out.append(f"note: {r['seq']}: {n}")
    return "\n".join(out)
