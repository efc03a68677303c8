"""The procedural street world (:class:`StreetWorld`): geometry, textures, ray-cast rendering.

The world and how a frame is rendered are described in the package docstring
(:mod:`dsnvo.data.synthetic`); the per-pixel shading kernel is in
:mod:`dsnvo.data.synthetic.shading`.
"""

from __future__ import annotations

import math

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError
from dsnvo.core.lie import SE3

from .mesh import MeshBuilder, unit_sphere
from .path import camera_path
from .presets import SynthOptions
from .shading import (
    M_CAR,
    M_CARGLASS,
    M_CROWN,
    M_FACADE,
    M_GROUND,
    M_KERB,
    M_POLE,
    M_ROAD,
    M_ROOF,
    M_SIDEWALK,
    M_TRUNK,
    fill_rays,
    periodic_blur,
    pink_tile,
    shade_kernel,
)


class StreetWorld:
    """Procedural street around a camera path, renderable by ray casting.

    Parameters
    ----------
    config : :class:`SynthOptions` or an int seed (default config with that seed).
    path_poses : camera poses ``T_w_c`` the world must cover (default
        :func:`camera_path` of ``config``). The road centreline is the camera
        track shifted ``lane_offset`` m to the left, extended 30 m before the
        first and 150 m after the last pose; the road plane lies
        ``camera_height`` m below the first camera (world ``y = +camera_height``).
    """

    def __init__(self, config: SynthOptions | int | None = None, path_poses: list[SE3] | None = None):
        import open3d as o3d

        if config is None:
            config = SynthOptions()
        elif isinstance(config, (int, np.integer)):
            config = SynthOptions(seed=int(config))
        self.config = config
        if path_poses is None:
            path_poses = camera_path(config)
        self._rng = np.random.default_rng([config.seed, 7])
        self.road_half_width = 5.2  #: metres, centreline to kerb
        self.sidewalk_width = 3.5  #: metres
        self.kerb_height = 0.15  #: metres
        self.ground_y = float(config.camera_height)  #: road plane height in world y (down)
        self._build_centreline(path_poses)
        mb = MeshBuilder()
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
        self._tile = pink_tile(trng)
        self._tile_blur = periodic_blur(self._tile, 3.0)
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

    def _build_road(self, mb: MeshBuilder):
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

    def _build_objects(self, mb: MeshBuilder):
        rng = self._rng
        cfg = self.config
        gy, hw, sw, kh = self.ground_y, self.road_half_width, self.sidewalk_width, self.kerb_height
        pts, dirs, s, keep = self.centre, self.centre_dir, self.centre_s, self.centre_keep
        smax = s[keep].max()
        smin = s[keep].min()
        obj = 2
        sph_v, sph_t = unit_sphere()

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
        fill_rays(b, T_w_c.R.astype(np.float32), T_w_c.t.astype(np.float32), rays)
        ans = self._scene.cast_rays(self._o3d.core.Tensor.from_numpy(rays), nthreads=0)
        return rays[:, 3:], ans

    def render(self, T_w_c: SE3, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
        """Grey image and z-depth seen from ``T_w_c`` (no photometric faults).

        The ray of pixel (u, v) has direction ``R_w_c @ ((u-cx)/fx, (v-cy)/fy, 1)``,
        so Embree's hit distance is the z-depth directly.

        Parameters
        ----------
        T_w_c : SE3
            Camera-to-world pose.
        camera : PinholeCamera
            Intrinsics and image size.

        Returns
        -------
        (ndarray, ndarray)
            Image (H, W) uint8 and depth (H, W) float32 metres, 0 = sky.
        """
        lin, depth = self._render_linear(T_w_c, camera)
        img = np.clip(np.rint(lin), 0, 255).astype(np.uint8)
        return img, depth

    def render_stereo(self, T_w_c: SE3, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Left image, right image (camera ``baseline`` m along +x) and left depth.

        Parameters
        ----------
        T_w_c : SE3
            Left camera-to-world pose.
        camera : PinholeCamera
            Intrinsics, image size and ``baseline`` (m, > 0).

        Returns
        -------
        (ndarray, ndarray, ndarray)
            Left and right (H, W) uint8 images and the left depth (H, W) float32
            metres, 0 = sky.

        Raises
        ------
        ConfigError
            When the camera has no positive baseline.
        """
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
        shade_kernel(
            t, prim, bary, nrm, dirs, self.triangles, self.vertex_uv, self.tri_material, self.tri_object,
            self.obj_albedo, self.obj_win_dx, self.obj_floor_h, self.obj_win_w, self.obj_brick, self.obj_offset,
            self._tile2, self.sun, float(camera.fx), float(self.road_half_width), out, depth,
        )
        return out.reshape(H, W), depth.reshape(H, W)
