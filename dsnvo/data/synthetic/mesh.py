"""Triangle-mesh accumulation for the street world: quads, boxes, prisms and a unit sphere.

Every triangle carries a material id and an object id; every vertex carries
texture coordinates in metres along the surface, which the shading kernel
(:mod:`dsnvo.data.synthetic.shading`) turns into procedural texture.
"""

from __future__ import annotations

import math

import numpy as np


class MeshBuilder:
    """Accumulates triangles with per-vertex texture coords (metres) and per-triangle material/object."""

    def __init__(self):
        self.v: list[np.ndarray] = []
        self.uv: list[np.ndarray] = []
        self.t: list[np.ndarray] = []
        self.mat: list[np.ndarray] = []
        self.obj: list[np.ndarray] = []
        self.nv = 0

    def add(self, verts, tris, uv, mat: int, obj: int):
        """Append vertices (V, 3) m, triangles (T, 3) local indices, texture coords (V, 2) m, one material/object."""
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
        """Vertical ``sides``-gon prism (no caps) of ``radius`` m around ``centre`` (x, z) from ``y_top`` to ``y_bot``."""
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
        """Vertices (N, 3), triangles (T, 3), texture coords (N, 2), materials (T,), objects (T,)."""
        return (
            np.concatenate(self.v),
            np.concatenate(self.t),
            np.concatenate(self.uv),
            np.concatenate(self.mat),
            np.concatenate(self.obj),
        )


def unit_sphere():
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
