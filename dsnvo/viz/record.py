"""Rerun recording of a run (``dsnvo run --record`` -> ``RUN_DIR/recording.rrd``).

Everything is logged on one sequence timeline, ``frame`` (the frame index).
Entity layout (world = the first camera frame, KITTI camera axes: x right,
y down, z forward)::

    world                         view coordinates RDF (static)
    world/camera                  Transform3D, every frame (sent as columns every ``flush_every`` frames)
    world/camera/image            Pinhole (static) + JPEG image every ``image_every`` frames
    world/camera/image/features   Points2D coloured by status (class ids 0 tracked / 1 lost / 2 new seed), with each image
    world/camera/depth            Pinhole (static) + DepthImage (mm), every ``depth_every`` frames where depth was
                                  computed (a point cloud in the 3-D view, an image in the "depth" tab)
    world/keyframes               LineStrips3D: one frustum (one strip) per keyframe, on keyframes
    world/map                     Points3D: converged map points coloured by depth, every ``map_every`` keyframes + end
    world/trajectory/estimate     LineStrips3D: the estimated path so far (every ``path_every`` frames + end)
    world/trajectory/gt           LineStrips3D: ground truth, raw while running, Sim(3)-aligned onto the estimate at the end
    stats/tracked, stats/status, stats/ms/<stage>, stats/ba_reprojection_px    Scalars (columns, as the pose)

Per-frame cost is kept low by sending the pose and the scalar series as columns
in blocks (``send_columns``) instead of one log call per value; a crashed run
loses at most the last block of those (the file is readable up to its last message).

Feature status comes from the front end's state after ``process`` (no change to
the front end): *tracked* are the features of the frame's pose optimisation
inliers (``vo.last``), *lost* the points tracked on the previous frame that are
not tracked any more (outliers or unmatched), projected with the new pose, and
*new seed* the depth-filter seeds created on this keyframe.

A resumed run (``--resume --record``) records the resumed part only (a new file).

rerun-sdk is an optional extra (``pip install 'dsnvo[viz]'``); without it
``--record`` fails before the run with one line (exit code of ConfigError).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dsnvo.core.errors import ConfigError
from dsnvo.core.types import TrackStatus

RRD_NAME = "recording.rrd"
FEATURE_CLASSES = ("tracked", "lost", "seed")
TIMELINE = "frame"
MISSING = "--record needs the Rerun SDK: pip install 'dsnvo[viz]' (or pip install rerun-sdk)"

COLORS = {
    "tracked": (40, 220, 60),
    "lost": (235, 50, 50),
    "seed": (60, 140, 255),
    "estimate": (255, 140, 0),
    "gt": (120, 120, 120),
    "keyframe": (0, 170, 255),
}


@dataclass
class RecordOptions:
    """What a :class:`Recorder` logs and how often.

    image_every : Log the camera image and its features every N frames (JPEG; 0: never).
    jpeg_quality : JPEG quality (0-100) of the logged camera images.
    depth_every : Log the depth map every N frames where the provider computed one (0: never).
    map_every : Log the map points every N keyframes (and at the end).
    path_every : Log the estimated path every N frames (and at the end).
    flush_every : Frames of pose and scalar series sent together as columns.
    """

    image_every: int = 5
    jpeg_quality: int = 60
    depth_every: int = 10
    map_every: int = 5
    path_every: int = 10
    flush_every: int = 50


def _import_rerun():
    try:
        import rerun as rr
    except ImportError:
        raise ConfigError(MISSING) from None
    return rr


def _status_value(status) -> int:
    return int(TrackStatus(status))


def _turbo(values: np.ndarray) -> np.ndarray:
    """(N,) values -> (N, 3) uint8 colours (turbo, 5th to 95th percentile)."""
    import cv2

    v = np.asarray(values, float)
    if len(v) == 0:
        return np.zeros((0, 3), np.uint8)
    lo, hi = np.percentile(v, [5, 95])
    x = (np.clip((v - lo) / max(hi - lo, 1e-9), 0, 1) * 255).astype(np.uint8)
    return cv2.applyColorMap(x.reshape(-1, 1), cv2.COLORMAP_TURBO).reshape(-1, 3)[:, ::-1].copy()


def frustum_strip(T_w_c: np.ndarray, camera, scale: float) -> np.ndarray:
    """One line strip drawing a camera frustum: the image rectangle at depth ``scale`` and the
    four edges to the apex (10 points, one strip per keyframe keeps logging cheap)."""
    w, h = camera.width, camera.height
    corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], float)
    rays = np.column_stack([(corners[:, 0] - camera.cx) / camera.fx, (corners[:, 1] - camera.cy) / camera.fy,
                            np.ones(4)]) * scale
    R, t = T_w_c[:3, :3], T_w_c[:3, 3]
    c = rays @ R.T + t
    return np.stack([c[0], c[1], c[2], c[3], c[0], t, c[1], c[2], t, c[3]])


def frame_features(vo, res, prev: dict | None) -> tuple[dict[str, np.ndarray], dict]:
    """Pixels of this frame's features by status, read from the front end's state (see module doc).

    Returns ({"tracked": (N,2), "lost": (M,2), "seed": (K,2)}, state for the next frame).
    Works on the semi-direct front end (``vo.last``, ``vo.map``, ``vo.df``) and the classical
    baseline (``vo.pts``, ``vo.pid``); anything else gives empty sets.
    """
    out = {k: np.zeros((0, 2)) for k in ("tracked", "lost", "seed")}
    state: dict = {"pid": np.zeros(0, np.int64)}
    last = getattr(vo, "last", None)
    if last is not None and hasattr(last, "uv") and getattr(last, "index", None) == res.index:
        out["tracked"] = np.asarray(last.uv, float).reshape(-1, 2)
        pid = np.asarray(last.pid, np.int64)
        state["pid"] = pid
        mp = getattr(vo, "map", None)
        if prev is not None and mp is not None and len(prev["pid"]) and TrackStatus(res.status).tracked:
            gone = np.setdiff1d(np.asarray(prev["pid"], np.int64), pid)
            gone = np.array([p for p in gone if int(p) in mp.points], np.int64)
            if len(gone):
                T_c_w = np.linalg.inv(res.T_w_c)
                p = mp.positions(gone) @ T_c_w[:3, :3].T + T_c_w[:3, 3]
                cam = vo.camera
                ok = p[:, 2] > 1e-6
                uv = np.column_stack([cam.fx * p[ok, 0] / p[ok, 2] + cam.cx, cam.fy * p[ok, 1] / p[ok, 2] + cam.cy])
                inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
                out["lost"] = uv[inside]
        df = getattr(vo, "df", None)
        if res.is_keyframe and mp is not None and df is not None and len(getattr(df, "kf_id", ())):
            kf = getattr(mp, "last_keyframe", None)
            kf = kf() if callable(kf) else kf
            if kf is not None:
                out["seed"] = np.asarray(df.uv, float)[np.asarray(df.kf_id) == kf.id]
    elif hasattr(vo, "pts") and hasattr(vo, "pid"):  # classical baseline
        pts, pid = np.asarray(vo.pts, float).reshape(-1, 2), np.asarray(vo.pid)
        out["tracked"], out["seed"] = pts[pid >= 0], pts[pid < 0]
    return out, state


def _safe(name: str) -> str:
    """An entity-path friendly stage name (``reproject+pose`` -> ``reproject_pose``)."""
    return "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in str(name))


def _blueprint():
    """Default layout: the 3-D world large, the image with its features, the series beside it."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="trajectory, keyframes, map"),
            rrb.Vertical(
                rrb.Tabs(rrb.Spatial2DView(origin="world/camera/image",
                                           name="image: tracked (green), lost (red), new seeds (blue)"),
                         rrb.Spatial2DView(origin="world/camera/depth", name="depth")),
                rrb.TimeSeriesView(origin="stats", contents=["stats/tracked"], name="tracked features"),
                rrb.TimeSeriesView(origin="stats/ms", name="ms per stage"),
                rrb.TimeSeriesView(origin="stats", contents=["stats/status", "stats/ba_reprojection_px"],
                                   name="status, BA reprojection px"),
                row_shares=[3, 2, 2, 2]),
            column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"), rrb.TimePanel(state="collapsed"),
    )


def feature_state(vo, res) -> dict:
    """What :func:`frame_features` needs of the previous frame (the ids it tracked); no copy."""
    last = getattr(vo, "last", None)
    if last is not None and getattr(last, "index", None) == res.index and hasattr(last, "pid"):
        return {"pid": last.pid}
    return {"pid": np.zeros(0, np.int64)}


class NullRecorder:
    """No ``--record``: every hook is a no-op."""

    enabled = False

    def frame(self, *a, **k) -> None:
        """Ignore a frame (no recording)."""
        pass

    def finish(self, *a, **k) -> dict:
        """Nothing to finish: an empty summary."""
        return {}


class Recorder:
    """Streams one run into ``RUN_DIR/recording.rrd`` (written by Rerun's file sink while running)."""

    enabled = True

    def __init__(self, run_dir: Path, camera, gt=None, options: RecordOptions | None = None, name: str = "dsnvo"):
        rr = _import_rerun()
        self.rr = rr
        self.o = options or RecordOptions()
        self.camera = camera
        self.path = Path(run_dir) / RRD_NAME
        self.path.unlink(missing_ok=True)
        # few, large chunks: the batcher wakes up rarely and its work stays off the tracking thread
        batcher = rr.ChunkBatcherConfig(flush_tick=1.0, flush_num_bytes=8 << 20, flush_num_rows=1 << 16)
        self.rec = rr.RecordingStream("dsnvo", recording_id=name, batcher_config=batcher)
        self.rec.save(str(self.path), default_blueprint=_blueprint())
        rr.set_log_time_enabled(False, recording=self.rec)  # one timeline: the frame index
        self.positions: list[np.ndarray] = []
        self.indices: list[int] = []
        self.n_frames = 0
        self.n_kf = 0
        self.prev: dict | None = None
        self.gt = gt
        self.time_s = 0.0
        self.frustum_scale = 1.0
        self.error = ""
        rec = self.rec
        rec.log("world", rr.ViewCoordinates.RDF, static=True)
        for ent in ("world/camera/image", "world/camera/depth"):
            rec.log(ent, rr.Pinhole(focal_length=[camera.fx, camera.fy], principal_point=[camera.cx, camera.cy],
                                    width=camera.width, height=camera.height, camera_xyz=rr.ViewCoordinates.RDF,
                                    image_plane_distance=1.0), static=True)
        rec.log("world/camera/image/features", rr.AnnotationContext(
            [(j, k, COLORS[k]) for j, k in enumerate(FEATURE_CLASSES)]), static=True)
        self._pose_buf: tuple[list, list, list] = ([], [], [])
        self._scalar_buf: dict[str, tuple[list, list]] = {}
        rec.log("stats/status", rr.SeriesPoints(names="status (0 INIT 1 GOOD 2 WEAK 3 RELOC 4 NEW_MAP 5 LOST "
                                                      "6 DROPPED 7 INITIALIZING 8 RECOVERED)"), static=True)

    # ------------------------------------------------------------------ per frame
    def frame(self, item, depth, res, vo, *, times_s: dict | None = None, ba: dict | None = None) -> None:
        """Log one processed frame (``item``: the Frame, or the pipeline's DroppedFrame)."""
        if not self.enabled:
            return
        t0 = time.perf_counter()
        try:
            self._frame(item, depth, res, vo, times_s, ba)
        except Exception as e:  # a logging failure stops the recording, never the run
            self.enabled = False
            self.error = f"recording stopped at frame {res.index}: {type(e).__name__}: {e}"
            print(f"dsnvo: warning: {self.error}", file=sys.stderr)
        self.time_s += time.perf_counter() - t0

    def _frame(self, item, depth, res, vo, times_s, ba) -> None:
        rr, rec, o = self.rr, self.rec, self.o
        i = int(res.index)
        rec.set_time(TIMELINE, sequence=i)
        T = np.asarray(res.T_w_c, float)
        fb, tb, rb = self._pose_buf
        fb.append(i), tb.append(T[:3, 3].copy()), rb.append(T[:3, :3].copy())
        status = TrackStatus(res.status)
        self.positions.append(T[:3, 3].copy())
        self.indices.append(i)
        image = getattr(item, "image", None)  # None on a dropped frame
        if image is not None and o.image_every > 0 and self.n_frames % o.image_every == 0:
            # the image and its features together (features of other frames would not match the image shown)
            self._log_image(image)
            feats, _ = frame_features(vo, res, self.prev)
            uv = np.concatenate([feats[k] for k in FEATURE_CLASSES])
            cls = np.concatenate([np.full(len(feats[k]), j, np.uint16) for j, k in enumerate(FEATURE_CLASSES)])
            rec.log("world/camera/image/features", rr.Points2D(uv, class_ids=cls, radii=2.5))
        self.prev = feature_state(vo, res)
        if (depth is not None and o.depth_every > 0 and self.n_frames % o.depth_every == 0):
            d = np.asarray(getattr(depth, "depth", depth), np.float32)
            mm = np.where(np.isfinite(d) & (d > 0), np.clip(d * 1000.0, 0, 65535), 0).astype(np.uint16)
            rec.log("world/camera/depth", rr.DepthImage(mm, meter=1000.0))
        self._scalar(i, "stats/tracked", res.n_tracked)
        self._scalar(i, "stats/status", status.value)
        stages = dict(times_s or {})
        for k, v in (res.timings or {}).items():
            stages[f"frontend/{_safe(k)}"] = v
        for k, v in stages.items():
            self._scalar(i, f"stats/ms/{k}", 1000.0 * float(v))
        if ba:
            self._scalar(i, "stats/ba_reprojection_px", ba["final_error"])
        if res.is_keyframe:
            self.n_kf += 1
            self._log_keyframes(vo)
            if self.n_kf % max(o.map_every, 1) == 0:
                self._log_map(vo, T)
        if self.n_frames % max(o.path_every, 1) == 0:
            self._log_paths(upto=i)
        self.n_frames += 1
        if len(fb) >= max(self.o.flush_every, 1):
            self._flush_columns()

    def _scalar(self, i: int, entity: str, value) -> None:
        f, v = self._scalar_buf.setdefault(entity, ([], []))
        f.append(i)
        v.append(float(value))

    def _flush_columns(self) -> None:
        """Send the buffered poses and scalar series as columns on the frame timeline."""
        rr, rec = self.rr, self.rec
        fb, tb, rb = self._pose_buf
        if fb:
            rec.send_columns("world/camera", indexes=[rr.TimeColumn(TIMELINE, sequence=fb)],
                             columns=rr.Transform3D.columns(translation=np.stack(tb), mat3x3=np.stack(rb)))
        for entity, (f, v) in self._scalar_buf.items():
            if f:
                rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, sequence=f)],
                                 columns=rr.Scalars.columns(scalars=np.asarray(v)))
        self._pose_buf = ([], [], [])
        self._scalar_buf = {}

    def _log_image(self, img) -> None:
        import cv2

        ok, buf = cv2.imencode(".jpg", np.asarray(img), [cv2.IMWRITE_JPEG_QUALITY, int(self.o.jpeg_quality)])
        if ok:
            self.rec.log("world/camera/image", self.rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"))

    def _log_keyframes(self, vo) -> None:
        poses = vo.keyframe_poses() if hasattr(vo, "keyframe_poses") else {}
        if not poses:
            return
        C = np.stack([p[:3, 3] for p in poses.values()])
        if len(C) >= 2:  # frusta a fraction of the typical keyframe spacing
            step = np.median(np.linalg.norm(np.diff(C, axis=0), axis=1))
            self.frustum_scale = float(max(step * 0.6, 1e-3))
        # one (K, 10, 3) array: Rerun's numpy fast path (a list of strips is converted one by one)
        strips = np.stack([frustum_strip(poses[k], self.camera, self.frustum_scale) for k in sorted(poses)])
        self.rec.log("world/keyframes", self.rr.LineStrips3D(strips, colors=[COLORS["keyframe"]], radii=-1.0))

    def _log_map(self, vo, T_w_c: np.ndarray) -> int:
        pts = np.asarray(vo.map_points(), float).reshape(-1, 3) if hasattr(vo, "map_points") else np.zeros((0, 3))
        T_c_w = np.linalg.inv(T_w_c)
        z = pts @ T_c_w[2, :3] + T_c_w[2, 3]
        self.rec.log("world/map", self.rr.Points3D(pts, colors=_turbo(np.abs(z)), radii=-1.5))
        return len(pts)

    def _log_paths(self, upto: int, gt_aligned: np.ndarray | None = None) -> None:
        rr = self.rr
        if len(self.positions) >= 2:
            self.rec.log("world/trajectory/estimate",
                         rr.LineStrips3D([np.stack(self.positions)], colors=[COLORS["estimate"]], radii=-2.0))
        if gt_aligned is not None:
            self.rec.log("world/trajectory/gt", rr.LineStrips3D([gt_aligned], colors=[COLORS["gt"]], radii=-2.0))
        elif self.gt is not None and len(self.gt):
            P = self.gt.positions[: upto + 1]
            if len(P) >= 2:
                self.rec.log("world/trajectory/gt", rr.LineStrips3D([P], colors=[COLORS["gt"]], radii=-2.0))

    # ------------------------------------------------------------------ end
    def finish(self, vo, run_dir: Path, gt, metrics: dict) -> dict:
        """Final map, keyframes after BA, the estimate and the Sim(3)-aligned GT; closes the file."""
        t0 = time.perf_counter()
        rec = self.rec
        self._flush_columns()
        last = self.indices[-1] if self.indices else 0
        rec.set_time(TIMELINE, sequence=last)
        gt_al = None
        if gt is not None and len(gt) and self.indices:
            gt_al = gt_onto_estimate(run_dir, gt)
        self._log_keyframes(vo)
        n_map = self._log_map(vo, np.eye(4) if not self.indices else _last_pose(run_dir))
        self._log_paths(upto=last, gt_aligned=gt_al)
        rec.flush()
        rec.disconnect()
        self.time_s += time.perf_counter() - t0
        frames = max(self.n_frames, 1)
        return {"path": str(self.path), "bytes": self.path.stat().st_size if self.path.exists() else 0,
                "frames": self.n_frames, "map_points": n_map, "ms_per_frame": 1000.0 * self.time_s / frames,
                "gt_aligned": gt_al is not None, "error": self.error}


def _last_pose(run_dir: Path) -> np.ndarray:
    from dsnvo.data.rundir import read_run_trajectory

    est, _ = read_run_trajectory(Path(run_dir))
    return est.poses[-1] if len(est) else np.eye(4)


def gt_onto_estimate(run_dir: Path, gt) -> np.ndarray | None:
    """Ground-truth positions mapped into the estimate's frame by the inverse of the Sim(3) that
    aligns the tracked estimate onto the ground truth (so camera, map and GT share one frame)."""
    import warnings

    from dsnvo.eval.metrics import associate_tracked
    from evo.core import geometry

    from dsnvo.data.rundir import read_run_trajectory

    est, _ = read_run_trajectory(Path(run_dir))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            g, e = associate_tracked(gt, est)
        if len(g) < 3:
            return None
        R, t, s = geometry.umeyama_alignment(e.positions.T, g.positions.T, True)
    except Exception:
        return None
    if not np.isfinite(s) or s <= 0:
        return None
    # gt ~ s R e + t  ->  e ~ R^T (gt - t) / s
    return ((gt.positions - t) @ R) / s


def open_recorder(enabled: bool, run_dir: Path, camera, ds=None, name: str = "dsnvo",
                  options: RecordOptions | None = None):
    """A :class:`Recorder` when ``enabled`` (raises ConfigError when rerun-sdk is missing), else a no-op."""
    if not enabled:
        return NullRecorder()
    if isinstance(enabled, RecordOptions):
        options = enabled
    _import_rerun()
    gt = None
    if ds is not None:
        try:
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                gt = ds.gt_trajectory()
        except Exception:
            gt = None
    return Recorder(run_dir, camera, gt=gt, options=options, name=name)


def require_rerun() -> None:
    """Fail early (before a run) with one line when ``--record`` cannot work."""
    _import_rerun()


# ---------------------------------------------------------------------- view
def _has_display() -> bool:
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def view(run_dir: str | Path, spawn: bool = True) -> str:
    """Open ``RUN_DIR/recording.rrd`` in the Rerun viewer, or say how to (no viewer or no display)."""
    p = Path(run_dir)
    rrd = p if p.suffix == ".rrd" else p / RRD_NAME
    if not rrd.is_file():
        from dsnvo.core.errors import DataError

        raise DataError(f"no recording at {rrd}: run with --record first (dsnvo run ... --record)")
    cmd = f"rerun {rrd.resolve()}"
    viewer = shutil.which("rerun")
    if viewer is None:
        try:
            import rerun_cli  # noqa: F401  (ships the viewer binary with rerun-sdk)

            viewer = shutil.which("rerun", path=str(Path(sys.executable).parent))
        except ImportError:
            viewer = None
    if viewer is None:
        return f"Rerun viewer not installed here (pip install 'dsnvo[viz]'); on a machine with it run:\n  {cmd}"
    if not _has_display():
        return f"no display here ($DISPLAY unset); copy the file and run elsewhere:\n  {cmd}"
    if spawn:
        subprocess.Popen([viewer, str(rrd), "--bind", "127.0.0.1"], start_new_session=True, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
        return f"opened {rrd} in the Rerun viewer ({viewer})"
    return cmd
