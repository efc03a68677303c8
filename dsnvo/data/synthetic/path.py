"""Camera path of a synthetic sequence: a road centreline and a camera driving along it.

The centreline is integrated from a heading profile ``theta(s)`` (straight,
S-curve, 90-degree turns, a closed rounded-rectangle loop, or a highway with
gentle curves); the camera drives a lane beside it at a varying speed with a
smooth pitch/roll/yaw wobble. Poses are in the KITTI convention (world = first
camera, x right, y down, z forward; see :mod:`dsnvo.data.synthetic`).
"""

from __future__ import annotations

import math

import numpy as np

from dsnvo.core.lie import SE3

from .presets import SynthOptions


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


def camera_path(config: SynthOptions) -> list[SE3]:
    """Camera poses ``T_w_c`` of the sequence (world = first camera, KITTI axes).

    The camera drives ``lane_offset`` m right of the centreline at
    ``camera_height`` m, ``speed`` m/frame on average (a slow +-25 % speed
    variation, clipped to [0.5, 1.5] m/frame unless ``speed`` itself is
    outside), heading along the road tangent, with a smooth pitch/roll/yaw
    wobble of ``wobble_deg`` and a 1 cm height bump, all zero at frame 0.

    Parameters
    ----------
    config : SynthOptions
        Path shape, ``n_frames``, speed, lane offset, height, wobble and seed.

    Returns
    -------
    list of SE3
        ``n_frames`` camera-to-world poses; ``[0]`` is the identity.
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
