"""Procedural street world rendered by ray casting (Open3D / Embree).

A seeded generator lays a road ribbon (asphalt, lane markings) along a camera
path, with kerbs, sidewalks, building facades with windows on both sides,
poles, parked cars (boxes), trees (prism trunk + jittered sphere crown) and a
sky. Each frame is rendered by casting one ray per pixel with
``open3d.t.geometry.RaycastingScene``; the hit's texture coordinates (metres,
interpolated from per-vertex attributes with Embree's barycentric ``(u, v)``)
drive procedural shading in one compiled (numba) per-pixel kernel: a 1/f
("pink", natural-image spectrum) periodic noise tile sampled bilinearly (a
blurred copy for distant, aliasing-prone hits) plus brick, window, paving-slab
and lane-marking patterns, lit by a Lambert sun + ambient term. Rays that hit
nothing are sky and get depth 0 (invalid, as in KITTI depth).

Frames
------
*map* frame: x right, y down, z forward at the start of the path, road plane
``y = 0``. The camera starts at height ``camera_height`` (1.65 m, the KITTI
car) looking along the road. Poses are returned in the KITTI convention: the
*world* frame is the first camera frame (``poses[0] == identity``; the first
pose has no wobble, so world ``y`` is down and the road is at
``y_w = +camera_height``), camera axes x right, y down, z forward.

Default preset size is 640x192 (KITTI intrinsics 718.856/607.19/185.22 at
1241x376 resized to that size) to keep tests and the demo fast; any size can be
asked for (``SynthConfig.width/height``, ``--size``).
"""

from __future__ import annotations

import json
import math
import os
import shutil
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Iterator

import cv2
import numba
import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError, DataError
from dsnvo.core.lie import SE3

__all__ = [
    "PhotometricFaults",
    "SynthConfig",
    "PRESETS",
    "StreetWorld",
    "camera_path",
    "synth_camera",
    "render_frames",
    "synthesize_sequence",
    "ensure_preset",
    "default_cache_dir",
]

#: KITTI odometry intrinsics (sequences 00-02) at the full 1241x376 size.
KITTI_FX, KITTI_FY, KITTI_CX, KITTI_CY = 718.856, 718.856, 607.1928, 185.2157
KITTI_W, KITTI_H = 1241, 376

# material ids ------------------------------------------------------------------
M_ROAD, M_SIDEWALK, M_KERB, M_GROUND, M_FACADE, M_ROOF, M_POLE, M_CAR, M_CARGLASS, M_TRUNK, M_CROWN = range(11)
#: texture-noise frequency (texels of the 512-texel tile per metre) per material
_MAT_TEX_SCALE = np.array([60.0, 40.0, 50.0, 12.0, 25.0, 10.0, 40.0, 20.0, 10.0, 30.0, 18.0], np.float32)
#: contrast of the fine noise (grey levels per unit noise) per material
_MAT_FINE_AMP = np.array([16.0, 10.0, 8.0, 22.0, 9.0, 8.0, 6.0, 4.0, 4.0, 18.0, 34.0], np.float32)
#: contrast of the coarse (0.07x frequency) noise per material
_MAT_COARSE_AMP = np.array([10.0, 10.0, 6.0, 22.0, 12.0, 8.0, 6.0, 6.0, 4.0, 10.0, 22.0], np.float32)


# ------------------------------------------------------------------------------- config
@dataclass
class PhotometricFaults:
    """Seeded photometric disturbances for robustness tests.

    All changes act on linear radiance before the 1/2.2 gamma:

    exposure_jumps : list of ``(frame, stops)``: from ``frame`` on, the exposure
        is multiplied by ``2**stops`` (cumulative), e.g. ``(80, +2.0)``.
    gain_steps : list of ``(frame, factor)``: sensor gain multiplied by
        ``factor`` from ``frame`` on (cumulative).
    black_frames : frame indices rendered all black (sensor drop-out); depth
        and pose stay valid.
    exposure_drift : amplitude in stops of a slow sinusoidal exposure drift.
    noise_sigma : std of additive Gaussian sensor noise, grey levels (0-255).
    vignetting : relative brightness loss in the image corners (0 = none,
        0.3 = corners 30 % darker), ``1 - k r^2`` with r = 1 at the corner.
    """

    exposure_jumps: list = field(default_factory=list)
    gain_steps: list = field(default_factory=list)
    black_frames: list = field(default_factory=list)
    exposure_drift: float = 0.0
    noise_sigma: float = 0.0
    vignetting: float = 0.0


@dataclass
class SynthConfig:
    """One synthetic sequence: camera path, world generator and image settings.

    path : "straight" | "scurve" | "turns" | "loop" (rounded 320 m x 220 m
        rectangle, perimeter 1045.7 m) | "highway" (long straight with gentle
        curves: heading 0.06 rad * sin(2 pi s / 800 m)).
    n_frames : number of frames (10 Hz, timestamps 0.1 s apart).
    width, height : image size, px. Intrinsics are KITTI's at 1241x376 resized
        to this size (:func:`synth_camera`).
    speed : mean distance travelled per frame, metres (varies +-25 %, clipped
        to 0.5-1.5 m/frame).
    seed : seeds the world, the path wobble and the photometric noise.
    photometric : optional :class:`PhotometricFaults`.
    baseline : stereo baseline, metres (KITTI 0.54).
    camera_height : camera height above the road, metres (KITTI 1.65).
    lane_offset : lateral offset of the camera from the road centreline, metres
        (positive = right lane).
    wobble_deg : amplitude of the pitch/roll/yaw wobble, degrees.
    building_gap, tree_prob, car_prob, pole_spacing : world density knobs
        (mean gap between buildings in metres, probability of a tree / parked
        car per slot, distance between poles in metres).
    guard_rail : a steel guard rail (0.45-0.80 m high) 0.6 m outside both kerbs.
    """

    path: str = "straight"
    n_frames: int = 200
    width: int = 640
    height: int = 192
    speed: float = 1.0
    seed: int = 0
    photometric: PhotometricFaults | None = None
    baseline: float = 0.54
    camera_height: float = 1.65
    lane_offset: float = 1.75
    wobble_deg: float = 0.4
    building_gap: float = 2.0
    tree_prob: float = 0.5
    car_prob: float = 0.35
    pole_spacing: float = 25.0
    guard_rail: bool = False

    def __post_init__(self):
        if self.path not in ("straight", "scurve", "turns", "loop", "highway"):
            raise ConfigError(f"SynthConfig.path must be straight|scurve|turns|loop|highway, got {self.path!r}")
        if self.n_frames < 1:
            raise ConfigError(f"SynthConfig.n_frames must be >= 1, got {self.n_frames}")
        if self.width < 8 or self.height < 8:
            raise ConfigError(f"SynthConfig size must be at least 8x8, got {self.width}x{self.height}")
        if not (0.1 <= self.speed <= 3.0):
            raise ConfigError(f"SynthConfig.speed must be in [0.1, 3] m/frame, got {self.speed}")


PRESETS: dict[str, SynthConfig] = {
    # straight street, 200 frames (~200 m)
    "sim00": SynthConfig(path="straight", n_frames=200, speed=1.0, seed=0),
    # S-curve, denser trees
    "sim01": SynthConfig(path="scurve", n_frames=300, speed=1.0, seed=1, tree_prob=0.7),
    # 90-degree turns (radius 18 m) between 60 m straights
    "sim02": SynthConfig(path="turns", n_frames=400, speed=0.9, seed=2, car_prob=0.5),
    # closed loop > 1 km (1045.7 m perimeter), 1150 frames revisit the start
    "sim03": SynthConfig(path="loop", n_frames=1150, speed=1.0, seed=3),
    # photometric faults: exposure jumps +-2 stops, black frames, gain steps, noise, vignetting
    "sim04": SynthConfig(
        path="scurve",
        n_frames=250,
        speed=1.1,
        seed=4,
        photometric=PhotometricFaults(
            exposure_jumps=[(60, 2.0), (90, -2.0), (150, -2.0), (180, 2.0)],
            gain_steps=[(120, 1.5), (200, 1 / 1.5)],
            black_frames=[100, 101, 210],
            exposure_drift=0.3,
            noise_sigma=2.0,
            vignetting=0.3,
        ),
    ),
    # faster, sparser street with mild sensor noise and vignetting
    "sim05": SynthConfig(
        path="turns",
        n_frames=300,
        speed=1.4,
        seed=5,
        building_gap=6.0,
        tree_prob=0.3,
        car_prob=0.2,
        pole_spacing=18.0,
        photometric=PhotometricFaults(noise_sigma=1.0, vignetting=0.15),
    ),
    # highway: 27 m/s at 10 Hz (2.7 m/frame), long straight with gentle curves, guard rails,
    # sparse roadside (few buildings, trees, cars, poles), mild sensor noise
    "sim06": SynthConfig(
        path="highway",
        n_frames=300,
        speed=2.7,
        seed=6,
        building_gap=40.0,
        tree_prob=0.15,
        car_prob=0.1,
        pole_spacing=40.0,
        guard_rail=True,
        photometric=PhotometricFaults(noise_sigma=1.0),
    ),
}


def synth_camera(config: SynthConfig) -> PinholeCamera:
    """KITTI intrinsics (1241x376) resized to ``config``'s size, with its baseline."""
    full = PinholeCamera(KITTI_FX, KITTI_FY, KITTI_CX, KITTI_CY, KITTI_W, KITTI_H, config.baseline)
    if (config.width, config.height) == (KITTI_W, KITTI_H):
        return full
    return full.resized(config.width, config.height)


# ------------------------------------------------------------------------------- paths
def _heading_profile(kind: str, length: float, ds: float) -> tuple[np.ndarray, np.ndarray]:
    """Arc length grid ``s`` (m) and heading ``theta(s)`` (rad, 0 = +z, + = right turn)."""
    s = np.arange(0.0, length + ds, ds)
    if kind == "straight":
        return s, np.zeros_like(s)
    if kind == "scurve":
        return s, 0.55 * np.sin(2 * np.pi * s / 160.0)
    if kind == "highway":
        return s, 0.06 * np.sin(2 * np.pi * s / 800.0)
    if kind == "turns":
        segs = []  # (length, curvature)
        r = 18.0
        turn_dirs = [1, -1, -1, 1]
        k = 0
        while sum(x[0] for x in segs) < length:
            segs.append((60.0, 0.0))
            segs.append((np.pi / 2 * r, turn_dirs[k % 4] / r))
            k += 1
        return s, _integrate_curvature(s, segs)
    # loop: rounded rectangle 320 x 220 m, corner radius 20 m, all right turns
    r = 20.0
    one = [(280.0, 0.0), (np.pi / 2 * r, 1 / r), (180.0, 0.0), (np.pi / 2 * r, 1 / r)] * 2
    segs = []
    while sum(x[0] for x in segs) < length:
        segs.extend(one)
    return s, _integrate_curvature(s, segs)


def _integrate_curvature(s: np.ndarray, segs: list) -> np.ndarray:
    ends = np.cumsum([x[0] for x in segs])
    kappa = np.array([x[1] for x in segs])
    idx = np.minimum(np.searchsorted(ends, s, side="right"), len(segs) - 1)
    k = kappa[idx]
    theta = np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * np.diff(s))])
    return theta


def _centreline(kind: str, length: float, ds: float = 0.25):
    s, th = _heading_profile(kind, length, ds)
    dx, dz = np.sin(th), np.cos(th)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (dx[1:] + dx[:-1]) * ds)])
    z = np.concatenate([[0.0], np.cumsum(0.5 * (dz[1:] + dz[:-1]) * ds)])
    return s, x, z, th


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def camera_path(config: SynthConfig) -> list[SE3]:
    """Camera poses ``T_w_c`` of the sequence (world = first camera, KITTI axes).

    The camera drives ``lane_offset`` m right of the centreline at
    ``camera_height`` m, ``speed`` m/frame on average (a slow +-25 % speed
    variation, clipped to [0.5, 1.5] m/frame unless ``speed`` itself is
    outside), heading along the road tangent, with a smooth pitch/roll/yaw
    wobble of ``wobble_deg`` and a 1 cm height bump, all zero at frame 0.
    """
    rng = np.random.default_rng([config.seed, 101])
    n = config.n_frames
    i = np.arange(n, dtype=float)
    ph = rng.uniform(0, 2 * np.pi, 8)
    lo, hi = min(0.5, config.speed), max(1.5, config.speed)
    step = np.clip(config.speed * (1 + 0.25 * np.sin(2 * np.pi * i / 97.0 + ph[0])), lo, hi)
    s_cam = np.concatenate([[0.0], np.cumsum(step[:-1])])
    # the camera track is the centreline offset by lane_offset; frames are spaced by arc
    # length along the track itself (on a curve it is longer/shorter than the centreline)
    s, x, z, th = _centreline(config.path, 1.3 * float(s_cam[-1]) + 20.0)
    tx = x + np.cos(th) * config.lane_offset
    tz = z - np.sin(th) * config.lane_offset
    s_track = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(tx), np.diff(tz)))])
    xc, zc, thc = np.interp(s_cam, s_track, tx), np.interp(s_cam, s_track, tz), np.interp(s_cam, s_track, th)

    def wob(period, phase):
        return np.sin(2 * np.pi * i / period + phase) - np.sin(phase)

    a = np.radians(config.wobble_deg)
    pitch = a * (0.7 * wob(23.0, ph[1]) + 0.3 * wob(7.3, ph[2]))
    roll = a * (0.7 * wob(31.0, ph[3]) + 0.3 * wob(9.1, ph[4]))
    yaw = a * 0.5 * wob(41.0, ph[5])
    bump = 0.01 * wob(13.0, ph[6])
    poses_map = []
    for k in range(n):
        R = _rot_y(thc[k] + yaw[k]) @ _rot_x(pitch[k]) @ _rot_z(roll[k])
        t = np.array([xc[k], -config.camera_height + bump[k], zc[k]])
        poses_map.append(SE3(R, t))
    T_c0_map = poses_map[0].inverse()
    out = [T_c0_map @ T for T in poses_map]
    out[0] = SE3.identity()
    return out


# ------------------------------------------------------------------------------- meshes
class _MeshBuilder:
    """Accumulates triangles with per-vertex texture coords (metres) and per-triangle material/object."""

    def __init__(self):
        self.v: list[np.ndarray] = []
        self.uv: list[np.ndarray] = []
        self.t: list[np.ndarray] = []
        self.mat: list[np.ndarray] = []
        self.obj: list[np.ndarray] = []
        self.nv = 0

    def add(self, verts, tris, uv, mat: int, obj: int):
        verts = np.asarray(verts, np.float64).reshape(-1, 3)
        tris = np.asarray(tris, np.int64).reshape(-1, 3)
        self.v.append(verts)
        self.uv.append(np.asarray(uv, np.float64).reshape(-1, 2))
        self.t.append(tris + self.nv)
        self.mat.append(np.full(len(tris), mat, np.int16))
        self.obj.append(np.full(len(tris), obj, np.int32))
        self.nv += len(verts)

    def quad(self, p0, p1, p2, p3, uv, mat, obj):
        """Quad p0-p1-p2-p3 (in order around it) as two triangles."""
        self.add(np.stack([p0, p1, p2, p3]), [[0, 1, 2], [0, 2, 3]], uv, mat, obj)

    def box(self, centre, heading, half, mat_side, mat_top, obj, y_top, y_bot):
        """Box oriented by ``heading`` around the vertical, ``half`` = (along, across) half sizes."""
        c, s = math.cos(heading), math.sin(heading)
        ta = np.array([s, 0.0, c])  # along
        tn = np.array([c, 0.0, -s])  # across (right)
        base = np.array([centre[0], 0.0, centre[1]])
        corners = [base + ta * ea * half[0] + tn * en * half[1] for ea, en in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        run = 0.0
        for k in range(4):
            a, b = corners[k], corners[(k + 1) % 4]
            L = float(np.linalg.norm(b - a))
            pa_t, pb_t = a + [0, y_top, 0], b + [0, y_top, 0]
            pa_b, pb_b = a + [0, y_bot, 0], b + [0, y_bot, 0]
            h = y_bot - y_top
            self.quad(pa_b, pb_b, pb_t, pa_t, [[run, 0], [run + L, 0], [run + L, h], [run, h]], mat_side, obj)
            run += L
        top = [p + [0, y_top, 0] for p in corners]
        self.quad(*top, [[p[0], p[2]] for p in top], mat_top, obj)

    def prism(self, centre, radius, y_top, y_bot, sides, mat, obj):
        ang = np.linspace(0, 2 * np.pi, sides + 1)
        for k in range(sides):
            a0, a1 = ang[k], ang[k + 1]
            p0 = np.array([centre[0] + radius * math.cos(a0), 0, centre[1] + radius * math.sin(a0)])
            p1 = np.array([centre[0] + radius * math.cos(a1), 0, centre[1] + radius * math.sin(a1)])
            h = y_bot - y_top
            u0, u1 = a0 * radius, a1 * radius
            self.quad(
                p0 + [0, y_bot, 0], p1 + [0, y_bot, 0], p1 + [0, y_top, 0], p0 + [0, y_top, 0],
                [[u0, 0], [u1, 0], [u1, h], [u0, h]], mat, obj,
            )

    def arrays(self):
        return (
            np.concatenate(self.v),
            np.concatenate(self.t),
            np.concatenate(self.uv),
            np.concatenate(self.mat),
            np.concatenate(self.obj),
        )


def _unit_sphere():
    """Icosphere-like unit sphere (vertices (V,3), triangles (T,3)), built once."""
    # UV sphere: 8 rings x 12 segments
    rings, segs = 7, 12
    verts = [[0, -1, 0]]
    for r in range(1, rings):
        phi = np.pi * r / rings
        for k in range(segs):
            a = 2 * np.pi * k / segs
            verts.append([math.sin(phi) * math.cos(a), -math.cos(phi), math.sin(phi) * math.sin(a)])
    verts.append([0, 1, 0])
    tris = []
    for k in range(segs):
        tris.append([0, 1 + (k + 1) % segs, 1 + k])
    for r in range(rings - 2):
        b0, b1 = 1 + r * segs, 1 + (r + 1) * segs
        for k in range(segs):
            k1 = (k + 1) % segs
            tris.append([b0 + k, b0 + k1, b1 + k1])
            tris.append([b0 + k, b1 + k1, b1 + k])
    last = len(verts) - 1
    b0 = 1 + (rings - 2) * segs
    for k in range(segs):
        tris.append([b0 + k, b0 + (k + 1) % segs, last])
    return np.array(verts, float), np.array(tris, np.int64)


def _pink_tile(rng: np.random.Generator, n: int = 512, beta: float = 1.0) -> np.ndarray:
    """Periodic ``n x n`` noise with amplitude spectrum ``1/f**beta`` (natural-image statistics), std 1."""
    fx = np.fft.fftfreq(n)[None, :]
    fy = np.fft.fftfreq(n)[:, None]
    f = np.sqrt(fx**2 + fy**2)
    f[0, 0] = 1.0
    amp = 1.0 / f**beta
    amp[0, 0] = 0.0
    amp[f > 0.35] *= 0.3  # keep texel-level aliasing down
    spec = amp * np.exp(2j * np.pi * rng.random((n, n)))
    tile = np.real(np.fft.ifft2(spec))
    tile = (tile - tile.mean()) / tile.std()
    return tile.astype(np.float32)


def _periodic_blur(tile: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur (``sigma`` texels) with wrap-around, renormalised to std 1."""
    n = tile.shape[0]
    f = np.fft.fftfreq(n)
    g = np.exp(-2 * (np.pi * sigma) ** 2 * (f[None, :] ** 2 + f[:, None] ** 2))
    out = np.real(np.fft.ifft2(np.fft.fft2(tile) * g))
    return (out / max(float(out.std()), 1e-6)).astype(np.float32)


# ------------------------------------------------------------------------------- world
class StreetWorld:
    """Procedural street around a camera path, renderable by ray casting.

    Parameters
    ----------
    config : :class:`SynthConfig` or an int seed (default config with that seed).
    path_poses : camera poses ``T_w_c`` the world must cover (default
        :func:`camera_path` of ``config``). The road centreline is the camera
        track shifted ``lane_offset`` m to the left, extended 30 m before the
        first and 150 m after the last pose; the road plane lies
        ``camera_height`` m below the first camera (world ``y = +camera_height``).
    """

    def __init__(self, config: SynthConfig | int | None = None, path_poses: list[SE3] | None = None):
        import open3d as o3d

        if config is None:
            config = SynthConfig()
        elif isinstance(config, (int, np.integer)):
            config = SynthConfig(seed=int(config))
        self.config = config
        if path_poses is None:
            path_poses = camera_path(config)
        self._rng = np.random.default_rng([config.seed, 7])
        self.road_half_width = 5.2  #: metres, centreline to kerb
        self.sidewalk_width = 3.5  #: metres
        self.kerb_height = 0.15  #: metres
        self.ground_y = float(config.camera_height)  #: road plane height in world y (down)
        self._build_centreline(path_poses)
        mb = _MeshBuilder()
        self._build_road(mb)
        self._build_objects(mb)
        V, T, UV, MAT, OBJ = mb.arrays()
        self.vertices = V.astype(np.float32)
        self.triangles = T.astype(np.uint32)
        self.vertex_uv = UV.astype(np.float32)
        self.tri_material = MAT
        self.tri_object = OBJ
        n_obj = int(OBJ.max()) + 1
        orng = np.random.default_rng([config.seed, 11])
        #: per-object shading parameters: albedo, window spacing, floor height, window width, brick flag, offset
        self.obj_albedo = orng.uniform(70, 200, n_obj).astype(np.float32)
        self.obj_win_dx = orng.uniform(2.2, 3.6, n_obj).astype(np.float32)
        self.obj_floor_h = orng.uniform(2.8, 3.6, n_obj).astype(np.float32)
        self.obj_win_w = orng.uniform(0.9, 1.6, n_obj).astype(np.float32)
        self.obj_brick = (orng.random(n_obj) < 0.4)
        self.obj_offset = orng.uniform(0, 3, n_obj).astype(np.float32)
        trng = np.random.default_rng([config.seed, 13])
        self._tile = _pink_tile(trng)
        self._tile_blur = _periodic_blur(self._tile, 3.0)
        self._tile2 = np.ascontiguousarray(np.stack([self._tile, self._tile_blur], axis=-1))  # (n, n, 2)
        sun = np.array([0.4, -0.8, 0.35])
        self.sun = sun / np.linalg.norm(sun)  #: unit vector towards the sun, world frame
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=1)
        self._scene.add_triangles(o3d.core.Tensor(self.vertices), o3d.core.Tensor(self.triangles))
        self._o3d = o3d
        self._ray_cache: dict = {}

    # -- construction --------------------------------------------------------------
    def _build_centreline(self, poses: list[SE3]):
        off = self.config.lane_offset
        P = np.array([T.t for T in poses]).reshape(-1, 3)
        xz = P[:, [0, 2]]
        if len(P) >= 2:
            d = np.gradient(xz, axis=0)
            nrm = np.linalg.norm(d, axis=1, keepdims=True)
            bad = nrm[:, 0] < 1e-9
            fwd = np.array([[T.R[0, 2], T.R[2, 2]] for T in poses])
            d = np.where(bad[:, None], fwd, d / np.maximum(nrm, 1e-12))
        else:
            d = np.array([[poses[0].R[0, 2], poses[0].R[2, 2]]])
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        right = np.stack([d[:, 1], -d[:, 0]], axis=1)
        c = xz - off * right
        # arc-length resampling at 1 m, extended straight at both ends
        seg = np.linalg.norm(np.diff(c, axis=0), axis=1) if len(c) > 1 else np.zeros(0)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        keep = np.concatenate([[True], seg > 1e-6])
        c, s, d = c[keep], s[keep], d[keep]
        L = s[-1]
        sg = np.arange(-30.0, L + 150.0 + 1e-9, 1.0)
        cx = np.interp(sg, s, c[:, 0])
        cz = np.interp(sg, s, c[:, 1])
        before, after = sg < 0, sg > L
        cx[before] = c[0, 0] + d[0, 0] * sg[before]
        cz[before] = c[0, 1] + d[0, 1] * sg[before]
        cx[after] = c[-1, 0] + d[-1, 0] * (sg[after] - L)
        cz[after] = c[-1, 1] + d[-1, 1] * (sg[after] - L)
        pts = np.stack([cx, cz], axis=1)
        # drop samples revisiting an earlier part of the road (loop closure), so the
        # road surface is never doubled
        keep = np.ones(len(pts), bool)
        for k in range(len(pts)):
            far = sg[k] - sg > 60.0
            if far.any():
                dd = np.linalg.norm(pts[far & keep] - pts[k], axis=1)
                if dd.size and dd.min() < 2 * self.road_half_width:
                    keep[k] = False
        self.centre_s = sg
        self.centre = pts  #: (N, 2) centreline x, z in world metres, 1 m spacing
        self.centre_keep = keep
        tang = np.gradient(pts, axis=0)
        self.centre_dir = tang / np.linalg.norm(tang, axis=1, keepdims=True)
        from scipy.spatial import cKDTree

        dense = [pts]
        for f in (0.25, 0.5, 0.75):
            dense.append(pts[:-1] + f * (pts[1:] - pts[:-1]))
        self._kd = cKDTree(np.concatenate(dense))

    def _clear(self, pts_xz: np.ndarray, min_dist: float) -> bool:
        dist, _ = self._kd.query(pts_xz)
        return bool(dist.min() >= min_dist)

    def _build_road(self, mb: _MeshBuilder):
        gy = self.ground_y
        hw, sw, kh = self.road_half_width, self.sidewalk_width, self.kerb_height
        pts, dirs, s, keep = self.centre, self.centre_dir, self.centre_s, self.centre_keep
        right = np.stack([dirs[:, 1], -dirs[:, 0]], axis=1)
        # contiguous runs of kept samples
        runs, start = [], None
        for k in range(len(pts)):
            if keep[k] and start is None:
                start = k
            if (not keep[k] or k == len(pts) - 1) and start is not None:
                end = k if keep[k] else k - 1
                if end > start:
                    runs.append((start, end))
                start = None
        for a, b in runs:
            idx = np.arange(a, b + 1)
            n = len(idx)
            strips = [
                # (d0, d1, y0, y1, material) lateral offsets in metres, y in world (down)
                (-hw, hw, gy, gy, M_ROAD),
                (hw, hw, gy, gy - kh, M_KERB),
                (-hw, -hw, gy - kh, gy, M_KERB),
                (hw, hw + sw, gy - kh, gy - kh, M_SIDEWALK),
                (-hw - sw, -hw, gy - kh, gy - kh, M_SIDEWALK),
            ]
            if self.config.guard_rail:  # vertical steel bands beyond both kerbs
                strips += [(hw + 0.6, hw + 0.6, gy - 0.45, gy - 0.80, M_POLE),
                           (-hw - 0.6, -hw - 0.6, gy - 0.80, gy - 0.45, M_POLE)]
            for d0, d1, y0, y1, mat in strips:
                p0 = pts[idx] + d0 * right[idx]
                p1 = pts[idx] + d1 * right[idx]
                V = np.concatenate(
                    [np.stack([p0[:, 0], np.full(n, y0), p0[:, 1]], 1), np.stack([p1[:, 0], np.full(n, y1), p1[:, 1]], 1)]
                )
                if mat in (M_KERB, M_POLE):
                    h = abs(y1 - y0)
                    uv = np.concatenate([np.stack([s[idx], np.zeros(n)], 1), np.stack([s[idx], np.full(n, h)], 1)])
                else:
                    uv = np.concatenate([np.stack([s[idx], np.full(n, d0)], 1), np.stack([s[idx], np.full(n, d1)], 1)])
                k0 = np.arange(n - 1)
                tris = np.concatenate([np.stack([k0, k0 + 1, n + k0 + 1], 1), np.stack([k0, n + k0 + 1, n + k0], 1)])
                mb.add(V, tris, uv, mat, 0)
        # ground plane (grass/dirt) slightly below the road, covering the path bbox + 150 m
        lo = pts.min(axis=0) - 150.0
        hi = pts.max(axis=0) + 150.0
        y = gy + 0.03
        corners = [[lo[0], y, lo[1]], [hi[0], y, lo[1]], [hi[0], y, hi[1]], [lo[0], y, hi[1]]]
        mb.quad(*[np.array(c) for c in corners], [[c[0], c[2]] for c in corners], M_GROUND, 1)

    def _build_objects(self, mb: _MeshBuilder):
        rng = self._rng
        cfg = self.config
        gy, hw, sw, kh = self.ground_y, self.road_half_width, self.sidewalk_width, self.kerb_height
        pts, dirs, s, keep = self.centre, self.centre_dir, self.centre_s, self.centre_keep
        smax = s[keep].max()
        smin = s[keep].min()
        obj = 2
        sph_v, sph_t = _unit_sphere()

        def frame_at(sq):
            k = int(np.clip(np.searchsorted(s, sq), 0, len(s) - 1))
            d = dirs[k]
            return k, pts[k], d, np.array([d[1], -d[0]])

        def heading_of(d):
            return math.atan2(d[0], d[1])

        for side in (1.0, -1.0):
            # buildings
            sq = smin + rng.uniform(0, 5)
            while sq < smax:
                length = rng.uniform(8, 25)
                depth = rng.uniform(8, 15)
                height = rng.uniform(6, 22)
                setback = rng.uniform(0.0, 2.5)
                k, c, d, r = frame_at(sq + length / 2)
                if keep[k]:
                    dist = hw + sw + setback + depth / 2
                    ctr = c + side * dist * r
                    ta, tn = d, r
                    gu, gv = np.meshgrid(np.linspace(-1, 1, 7), np.linspace(-1, 1, 5))
                    foot = ctr + (gu.reshape(-1, 1) * length / 2) * ta + (gv.reshape(-1, 1) * depth / 2) * tn
                    if self._clear(foot, hw + sw - 0.05):
                        mb.box(ctr, heading_of(d), (length / 2, depth / 2), M_FACADE, M_ROOF, obj, gy - height, gy - kh)
                        obj += 1
                sq += length + rng.exponential(cfg.building_gap)
            # trees, cars, poles in 6 m slots
            sq = smin + rng.uniform(0, 6)
            next_pole = smin + rng.uniform(0, cfg.pole_spacing)
            while sq < smax:
                k, c, d, r = frame_at(sq)
                if keep[k]:
                    if rng.random() < cfg.tree_prob:
                        p = c + side * (hw + rng.uniform(1.5, 2.5)) * r
                        if self._clear(p[None], hw + 0.8):
                            th = rng.uniform(2.5, 4.0)
                            mb.prism(p, rng.uniform(0.12, 0.22), gy - kh - th, gy - kh, 6, M_TRUNK, obj)
                            rad = rng.uniform(1.6, 2.8)
                            jit = 1.0 + 0.18 * rng.standard_normal(len(sph_v))
                            v = sph_v * jit[:, None] * np.array([rad, rad * rng.uniform(0.8, 1.2), rad])
                            v = v + np.array([p[0], gy - kh - th - rad * 0.7, p[1]])
                            uv = np.stack([v[:, 0] + 0.7 * v[:, 2], v[:, 1] + 0.3 * v[:, 2]], 1)
                            mb.add(v, sph_t, uv, M_CROWN, obj)
                            obj += 1
                    if rng.random() < cfg.car_prob:
                        p = c + side * (hw - 1.0) * r
                        clen, cw = rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.9)
                        foot = p + np.array([[a * clen / 2] for a in (-1, 0, 1)]) * d
                        foot = np.concatenate([foot + side * cw / 2 * r * sg for sg in (-1, 1)])
                        if self._clear(foot, hw - 2.0):
                            h = self._car_heading(d, rng)
                            mb.box(p, h, (clen / 2, cw / 2), M_CAR, M_CAR, obj, gy - 0.95, gy - 0.25)
                            q = p - 0.1 * clen * d
                            mb.box(q, h, (clen * 0.28, cw / 2 - 0.08), M_CARGLASS, M_CAR, obj, gy - 1.45, gy - 0.95)
                            obj += 1
                if sq >= next_pole and keep[k]:
                    p = c + side * (hw + 0.5) * r
                    if self._clear(p[None], hw + 0.3):
                        mb.prism(p, 0.08, gy - kh - rng.uniform(5.0, 7.5), gy - kh, 6, M_POLE, obj)
                        obj += 1
                    next_pole = sq + cfg.pole_spacing * rng.uniform(0.8, 1.2)
                sq += 6.0

    @staticmethod
    def _car_heading(d, rng):
        return math.atan2(d[0], d[1]) + rng.normal(0, 0.03)

    # -- rendering ------------------------------------------------------------------
    def _bearings(self, camera: PinholeCamera) -> np.ndarray:
        key = (camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height)
        b = self._ray_cache.get(key)
        if b is None:
            b = camera.bearing(camera.pixel_grid()).reshape(-1, 3).astype(np.float32)
            self._ray_cache = {key: b}
        return b

    def _cast(self, T_w_c: SE3, camera: PinholeCamera):
        b = self._bearings(camera)
        rays = np.empty((len(b), 6), np.float32)
        _fill_rays(b, T_w_c.R.astype(np.float32), T_w_c.t.astype(np.float32), rays)
        ans = self._scene.cast_rays(self._o3d.core.Tensor.from_numpy(rays), nthreads=0)
        return rays[:, 3:], ans

    def render(self, T_w_c: SE3, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
        """Grey image (H, W) uint8 and z-depth (H, W) float32 metres (0 = sky) seen from ``T_w_c``.

        The ray of pixel (u, v) has direction ``R_w_c @ ((u-cx)/fx, (v-cy)/fy, 1)``,
        so Embree's hit distance is the z-depth directly.
        """
        lin, depth = self._render_linear(T_w_c, camera)
        img = np.clip(np.rint(lin), 0, 255).astype(np.uint8)
        return img, depth

    def render_stereo(self, T_w_c: SE3, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Left image, right image (camera ``baseline`` m along +x) and left depth."""
        if camera.baseline <= 0:
            raise ConfigError("render_stereo needs a camera with a positive baseline")
        left, depth = self.render(T_w_c, camera)
        right, _ = self.render(T_w_c @ SE3(t=[camera.baseline, 0.0, 0.0]), camera)
        return left, right, depth

    def _render_linear(self, T_w_c: SE3, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
        """Float grey image (0-255 display scale, before quantisation) and depth."""
        H, W = camera.height, camera.width
        dirs, ans = self._cast(T_w_c, camera)
        t = ans["t_hit"].numpy().reshape(-1)
        prim = ans["primitive_ids"].numpy().reshape(-1)
        bary = ans["primitive_uvs"].numpy().reshape(-1, 2)
        nrm = ans["primitive_normals"].numpy().reshape(-1, 3)
        out = np.empty(H * W, np.float32)
        depth = np.empty(H * W, np.float32)
        _shade_kernel(
            t, prim, bary, nrm, dirs, self.triangles, self.vertex_uv, self.tri_material, self.tri_object,
            self.obj_albedo, self.obj_win_dx, self.obj_floor_h, self.obj_win_w, self.obj_brick, self.obj_offset,
            self._tile2, self.sun, float(camera.fx), float(self.road_half_width), out, depth,
        )
        return out.reshape(H, W), depth.reshape(H, W)


# ------------------------------------------------------------------------------- shading kernel
_BASE_ALBEDO = np.array([85, 150, 170, 105, 0, 95, 120, 0, 40, 70, 80], np.float32)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _samp2(tile2, u, v):
    """Bilinear periodic lookup of both channels (fine, blurred) at texel coords (u = column, v = row)."""
    n = tile2.shape[0]
    u = u - math.floor(u / n) * n
    v = v - math.floor(v / n) * n
    i0 = int(math.floor(u))
    j0 = int(math.floor(v))
    fu = u - i0
    fv = v - j0
    i0 %= n
    j0 %= n
    i1 = (i0 + 1) % n
    j1 = (j0 + 1) % n
    w00 = (1 - fu) * (1 - fv)
    w10 = fu * (1 - fv)
    w01 = (1 - fu) * fv
    w11 = fu * fv
    a = w00 * tile2[j0, i0, 0] + w10 * tile2[j0, i1, 0] + w01 * tile2[j1, i0, 0] + w11 * tile2[j1, i1, 0]
    b = w00 * tile2[j0, i0, 1] + w10 * tile2[j0, i1, 1] + w01 * tile2[j1, i0, 1] + w11 * tile2[j1, i1, 1]
    return a, b


@numba.njit(cache=True)
def _fill_rays(b, R, t, rays):  # pragma: no cover - compiled
    """rays[i] = (t, R @ b[i]): origins and world directions of the pixel rays (z-component 1 in camera)."""
    for i in range(b.shape[0]):
        x, y, z = b[i, 0], b[i, 1], b[i, 2]
        rays[i, 0] = t[0]
        rays[i, 1] = t[1]
        rays[i, 2] = t[2]
        rays[i, 3] = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z
        rays[i, 4] = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z
        rays[i, 5] = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z


@numba.njit(cache=True, error_model="numpy")
def _shade_kernel(t, prim, bary, nrm, dirs, tris, vuv, tmat, tobj, alb_o, wdx_o, fh_o, ww_o, brick_o, off_o,
                  tile2, sun, fx, hwid, out, depth):  # pragma: no cover - compiled
    """Per-pixel procedural shading (see module docstring); writes ``out`` (grey) and ``depth`` (0 = sky)."""
    n = t.shape[0]
    for i in range(n):
        dx, dy, dz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        dn = math.sqrt(dx * dx + dy * dy + dz * dz)
        th = t[i]
        if not math.isfinite(th):
            depth[i] = 0.0
            up = -dy / dn
            e = min(max(up, 0.02), 1.0)
            den = dy - 1e-3
            cl = _samp2(tile2, dx / den * 40.0, dz / den * 40.0)[1]
            cl = min(max(cl, -1.5), 2.5)
            out[i] = 215.0 - 55.0 * e + 10.0 * cl * min(e * 4.0, 1.0)
            continue
        depth[i] = th
        p = prim[i]
        w1 = bary[i, 0]
        w2 = bary[i, 1]
        w0 = 1.0 - w1 - w2
        a0, a1, a2 = tris[p, 0], tris[p, 1], tris[p, 2]
        tu = w0 * vuv[a0, 0] + w1 * vuv[a1, 0] + w2 * vuv[a2, 0]
        tv = w0 * vuv[a0, 1] + w1 * vuv[a1, 1] + w2 * vuv[a2, 1]
        mat = tmat[p]
        obj = tobj[p]
        nx, ny, nz = nrm[i, 0], nrm[i, 1], nrm[i, 2]
        if nx * dx + ny * dy + nz * dz > 0:
            nx, ny, nz = -nx, -ny, -nz
        lam = max(nx * sun[0] + ny * sun[1] + nz * sun[2], 0.0)
        light = 0.55 + 0.5 * lam + 0.08 * min(max(-ny, 0.0), 1.0)
        scale = _MAT_TEX_SCALE[mat]
        footprint = th * dn / fx  # metres per pixel, frontal
        mip = min(max(footprint * scale / 3.0, 0.0), 1.0)
        off = (obj % 97) * 37.0
        su = tu * scale + off
        sv = tv * scale
        fine, blur = _samp2(tile2, su, sv)
        coarse = _samp2(tile2, tu * scale * 0.07 + 101.0, tv * scale * 0.07 + off)[1]
        noise = fine * (1 - mip) + blur * mip * 0.6
        if mat == M_FACADE or mat == M_CAR:
            alb = alb_o[obj]
        else:
            alb = _BASE_ALBEDO[mat]
        alb += _MAT_FINE_AMP[mat] * noise + _MAT_COARSE_AMP[mat] * coarse
        aa = 1.0 - min(max(footprint / 0.06, 0.0), 1.0)  # fade of fine patterns where they alias
        if mat == M_ROAD:
            ad = abs(tv)
            mark = (ad < 0.08 and (tu - math.floor(tu / 9.0) * 9.0) < 3.0) or abs(ad - (hwid - 0.25)) < 0.1
            if abs(ad - 3.5) < 0.07 and ((tu + 1.5) - math.floor((tu + 1.5) / 6.0) * 6.0) < 1.0:
                mark = True
            if mark:
                alb = 215.0 * (0.8 + 0.2 * fine)
        elif mat == M_SIDEWALK:
            fu = tu - math.floor(tu / 0.5) * 0.5
            fv = tv - math.floor(tv / 0.5) * 0.5
            if min(fu, 0.5 - fu) < 0.012 or min(fv, 0.5 - fv) < 0.012:
                alb -= 45.0 * aa
        elif mat == M_FACADE:
            wdx = wdx_o[obj]
            fh = fh_o[obj]
            ww = ww_o[obj]
            x = tu + off_o[obj]
            fu = x - math.floor(x / wdx) * wdx
            fv = tv - math.floor(tv / fh) * fh
            wh = 0.45 * fh
            win = fu < ww and fv > 0.9 and fv < 0.9 + wh and tv > 1.0
            frame = (not win) and fu < ww + 0.09 and fv > 0.81 and fv < 0.99 + wh and tv > 1.0
            if win:
                alb = 38.0 + 22.0 * coarse + 30.0 * (fv - 0.9) / wh + 8.0 * noise
            elif frame:
                alb = 225.0 + 5.0 * noise
            elif brick_o[obj]:
                row = math.floor(tv / 0.075)
                xb = tu + 0.12 * (row % 2)
                bu = xb - math.floor(xb / 0.24) * 0.24
                bv = tv - row * 0.075
                if bu < 0.012 or bv < 0.012:
                    alb += 35.0 * aa
        elif mat == M_CARGLASS:
            alb = 30.0 + 25.0 * min(max(tv / 0.5, 0.0), 1.0) + 6.0 * noise
        ao = 1.0
        if abs(ny) < 0.5 and mat != M_CROWN:
            ao = 0.75 + 0.25 * min(max(tv / 1.2, 0.0), 1.0)
        out[i] = min(max(alb, 0.0), 255.0) * light * ao


# ------------------------------------------------------------------------------- photometry
def _photometric(img: np.ndarray, index: int, faults: PhotometricFaults | None, seed: int, cam: int) -> np.ndarray:
    """Apply exposure/gain/vignetting/noise to a float display-scale image, return uint8."""
    if faults is None:
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if index in set(int(b) for b in faults.black_frames):
        return np.zeros(img.shape, np.uint8)
    stops = sum(float(st) for f, st in faults.exposure_jumps if index >= f)
    stops += faults.exposure_drift * math.sin(2 * math.pi * index / 150.0)
    gain = 1.0
    for f, g in faults.gain_steps:
        if index >= f:
            gain *= float(g)
    lin = (np.clip(img, 0, 255) / 255.0) ** 2.2 * (2.0**stops) * gain
    if faults.vignetting > 0:
        H, W = img.shape
        yy, xx = np.mgrid[0:H, 0:W]
        r2 = ((xx - (W - 1) / 2) / ((W - 1) / 2)) ** 2 + ((yy - (H - 1) / 2) / ((H - 1) / 2)) ** 2
        lin = lin * (1.0 - faults.vignetting * r2 / 2.0)
    out = 255.0 * np.clip(lin, 0, 1) ** (1 / 2.2)
    if faults.noise_sigma > 0:
        rng = np.random.default_rng([seed, 5, index, cam])
        out = out + rng.normal(0.0, faults.noise_sigma, out.shape)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


# ------------------------------------------------------------------------------- sequences
def _resolve(name_or_config, n_frames=None, size=None, seed=None) -> tuple[str, SynthConfig]:
    if isinstance(name_or_config, SynthConfig):
        name, cfg = f"synth_{name_or_config.path}_{name_or_config.seed}", name_or_config
    else:
        name = str(name_or_config)
        if name not in PRESETS:
            raise ConfigError(f"unknown synthetic preset {name!r}; presets: {', '.join(sorted(PRESETS))}")
        cfg = PRESETS[name]
    kw = {}
    if n_frames is not None:
        kw["n_frames"] = int(n_frames)
    if size is not None:
        kw["width"], kw["height"] = int(size[0]), int(size[1])
    if seed is not None:
        kw["seed"] = int(seed)
    return name, (replace(cfg, **kw) if kw else cfg)


def render_frames(config: SynthConfig | str) -> Iterator[tuple[int, SE3, np.ndarray, np.ndarray, np.ndarray]]:
    """Render a sequence in memory: yields ``(index, T_w_c, left, right, depth)``.

    ``left``/``right`` are (H, W) uint8 grey images (photometric faults
    applied), ``depth`` the left z-depth (H, W) float32 metres, 0 = sky. A
    preset name is accepted too.
    """
    if not isinstance(config, SynthConfig):
        config = _resolve(config)[1]
    poses = camera_path(config)
    world = StreetWorld(config, poses)
    cam = synth_camera(config)
    right_off = SE3(t=[cam.baseline, 0.0, 0.0])
    for i, T in enumerate(poses):
        lf, depth = world._render_linear(T, cam)
        rf, _ = world._render_linear(T @ right_off, cam)
        left = _photometric(lf, i, config.photometric, config.seed, 0)
        right = _photometric(rf, i, config.photometric, config.seed, 1)
        yield i, T, left, right, depth


_MARKER = ".complete"


def _config_json(cfg: SynthConfig) -> str:
    d = asdict(cfg)
    if not d.get("guard_rail"):
        d.pop("guard_rail", None)  # unchanged JSON (and caches) for the older presets
    return json.dumps(d, sort_keys=True)


def synthesize_sequence(name_or_config, root, n_frames=None, size=None, seed=None) -> Path:
    """Render a sequence into ``ROOT`` in the KITTI Odometry layout; returns the sequence dir.

    Writes ``ROOT/sequences/<name>/{image_0,image_1,depth_0}/NNNNNN.png`` (grey
    left/right, KITTI-depth uint16 metres x 256), ``calib.txt`` (P0..P3),
    ``times.txt`` (0.1 s steps), ``config.json`` and ``ROOT/poses/<name>.txt``.
    The sequence is rendered into a hidden ``.<name>.partial-PID`` folder, renamed
    into place (replacing an older copy), then the poses and last the
    ``.complete`` marker are written, so a crash never leaves a half sequence
    under the real name or one that looks complete.
    A preset name, or a :class:`SynthConfig` (named ``synth_<path>_<seed>``), is
    accepted; ``n_frames``/``size`` ``(W, H)``/``seed`` override it. Depths beyond
    255.99 m (KITTI-depth range) are stored as 0. Same config -> byte-identical files.
    """
    from .kitti_depth import write_depth_png
    from .trajio import atomic_write_text, write_kitti_poses
    from dsnvo.core.types import Trajectory

    name, cfg = _resolve(name_or_config, n_frames, size, seed)
    root = Path(root)
    seq = root / "sequences" / name
    # render into a private folder, then swap it in: a crash never leaves a
    # half-written sequence under the real name
    tmp = root / "sequences" / f".{name}.partial-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    for sub in ("image_0", "image_1", "depth_0"):
        (tmp / sub).mkdir(parents=True)
    (root / "poses").mkdir(parents=True, exist_ok=True)
    cam = synth_camera(cfg)
    poses = []
    try:
        for i, T, left, right, depth in render_frames(cfg):
            for sub, img in (("image_0", left), ("image_1", right)):
                if not cv2.imwrite(str(tmp / sub / f"{i:06d}.png"), img):
                    raise DataError(f"{seq / sub / f'{i:06d}.png'}: could not write image")
            write_depth_png(tmp / "depth_0" / f"{i:06d}.png", depth)
            poses.append(T)
        P0, P1 = cam.P(), cam.P(right=True)
        calib = [("P0", P0), ("P1", P1), ("P2", P0), ("P3", P1)]
        lines = [f"{k}: " + " ".join("%.17g" % x for x in P.reshape(-1)) for k, P in calib]
        atomic_write_text(tmp / "calib.txt", "\n".join(lines) + "\n")
        times = np.arange(cfg.n_frames) * 0.1
        atomic_write_text(tmp / "times.txt", "".join(f"{t:.6e}\n" for t in times))
        atomic_write_text(tmp / "config.json", _config_json(cfg) + "\n")
        old = None
        if seq.exists():
            old = root / "sequences" / f".{name}.old-{os.getpid()}"
            os.replace(seq, old)
        os.replace(tmp, seq)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        write_kitti_poses(root / "poses" / f"{name}.txt", Trajectory.from_se3(times, poses))
        atomic_write_text(seq / _MARKER, _config_json(cfg) + "\n")  # last: the sequence is complete
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return seq


def default_cache_dir() -> Path:
    """``$DSNVO_CACHE`` or ``~/.cache/dsnvo/synthetic``."""
    env = os.environ.get("DSNVO_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "dsnvo" / "synthetic"


def ensure_preset(name: str, cache_dir=None) -> Path:
    """Return a KITTI root holding preset ``name``, rendering it on first use.

    An existing sequence is reused only when its completion marker exists and
    records the same configuration; otherwise it is (re)rendered.
    """
    _, cfg = _resolve(name)
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    marker = root / "sequences" / name / _MARKER
    if marker.exists() and marker.read_text().strip() == _config_json(cfg):
        return root
    synthesize_sequence(name, root)
    return root
