"""Synthetic BA windows with ground truth, for the back-end tests and benchmark.

A KITTI-like forward-driving camera (x right, y down, z forward) moves
``step_m`` metres per keyframe with a slow yaw; every point is spawned at a
random pixel and z-depth in ``depth_range_m`` of a random keyframe and is
observed (with Gaussian pixel noise) in every keyframe that sees it in front
and inside the image. Each point gets one depth prior in its spawning keyframe.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dsnvo.core.bundle import BAProblem
from dsnvo.core.camera import PinholeCamera
from dsnvo.core.lie import so3_exp

#: KITTI odometry sequence 00 left grey camera (P0), 1241 x 376.
KITTI_CAMERA = PinholeCamera(718.856, 718.856, 607.1928, 185.2157, 1241, 376)


@dataclass
class SyntheticScene:
    """Ground truth and the noisy-measurement problem at the true state.

    problem : BAProblem whose poses / points are the truth (perturb before use).
    poses_gt : (K, 4, 4) true ``T_w_c``; points_gt : (P, 3) true points, metres.
    """

    problem: BAProblem
    poses_gt: np.ndarray
    points_gt: np.ndarray


def make_scene(
    seed: int = 0,
    n_keyframes: int = 10,
    n_points: int = 600,
    noise_px: float = 0.7,
    step_m: float = 1.0,
    depth_range_m: tuple[float, float] = (5.0, 40.0),
    prior_rel_noise: float = 0.05,
    prior_rel_sigma: float = 1.0 / 6.0,
    camera: PinholeCamera = KITTI_CAMERA,
    levels: int = 1,
    max_track: int | None = None,
) -> SyntheticScene:
    """Build a seeded scene; depth priors are ``d_true * (1 + N(0, prior_rel_noise))``
    with sigma ``prior_rel_sigma * d_prior`` (``mu / 6`` by default, as CNN-SVO seeds).
    ``levels > 1`` draws each observation's pyramid level uniformly in
    ``[0, levels)`` and scales its noise by ``2**level``. ``max_track`` limits
    each point to the keyframes ``spawn - max_track + 1 .. spawn + max_track - 1``
    (SVO-like short tracks; None: every keyframe that sees it).
    """
    rng = np.random.default_rng(seed)
    K = n_keyframes
    poses = np.tile(np.eye(4), (K, 1, 1))
    for k in range(K):
        yaw = 0.01 * k
        poses[k, :3, :3] = so3_exp(np.array([0.0, yaw, 0.0]))
        poses[k, :3, 3] = [0.2 * np.sin(0.3 * k), 0.02 * k, step_m * k]
    spawn = rng.integers(0, K, n_points)
    uv0 = np.stack([rng.uniform(0, camera.width - 1, n_points), rng.uniform(0, camera.height - 1, n_points)], 1)
    z0 = rng.uniform(*depth_range_m, n_points)
    p_c = camera.backproject(uv0, z0)
    R = poses[spawn, :3, :3]
    points = np.einsum("nij,nj->ni", R, p_c) + poses[spawn, :3, 3]
    obs_kf, obs_pt, obs_uv, obs_lvl = [], [], [], []
    for k in range(K):
        q = (points - poses[k, :3, 3]) @ poses[k, :3, :3]
        ok = q[:, 2] > 1.0
        uv = camera.project(np.where(ok[:, None], q, 1.0))
        ok &= camera.in_image(uv)
        if max_track is not None:
            ok &= np.abs(spawn - k) < max_track
        idx = np.flatnonzero(ok)
        lvl = rng.integers(0, levels, len(idx))
        obs_kf.append(np.full(len(idx), k))
        obs_pt.append(idx)
        obs_uv.append(uv[idx] + rng.normal(0, noise_px, (len(idx), 2)) * (2.0**lvl)[:, None])
        obs_lvl.append(lvl)
    obs_kf, obs_pt = np.concatenate(obs_kf), np.concatenate(obs_pt)
    obs_uv, obs_lvl = np.concatenate(obs_uv), np.concatenate(obs_lvl)
    d_prior = z0 * (1.0 + prior_rel_noise * rng.standard_normal(n_points))
    problem = BAProblem(
        camera=camera,
        kf_ids=np.arange(K) + 100,
        kf_poses=poses.copy(),
        kf_fixed=np.zeros(K, bool),
        point_ids=np.arange(n_points),
        points=points.copy(),
        point_fixed=np.zeros(n_points, bool),
        obs_kf=obs_kf,
        obs_point=obs_pt,
        obs_uv=obs_uv,
        obs_level=obs_lvl,
        prior_point=np.arange(n_points),
        prior_kf=spawn,
        prior_depth=d_prior,
        prior_sigma=prior_rel_sigma * d_prior,
    )
    return SyntheticScene(problem, poses, points)


def perturb(
    scene: SyntheticScene,
    seed: int = 1,
    pose_m: float = 0.3,
    pose_deg: float = 2.0,
    point_m: float = 0.5,
    keep: np.ndarray | None = None,
) -> BAProblem:
    """Copy of ``scene.problem`` with the poses (except ``keep``, (K,) bool) and
    points perturbed: translations by N(0, pose_m) per axis, rotations by a
    random axis at ``pose_deg`` degrees, points by N(0, point_m) per axis."""
    rng = np.random.default_rng(seed)
    p = scene.problem
    K = p.num_keyframes
    keep = np.zeros(K, bool) if keep is None else keep
    poses = p.kf_poses.copy()
    for k in np.flatnonzero(~keep):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        poses[k, :3, :3] = poses[k, :3, :3] @ so3_exp(axis * np.deg2rad(pose_deg))
        poses[k, :3, 3] += rng.normal(0, pose_m, 3)
    points = p.points + rng.normal(0, point_m, p.points.shape)
    return replace(p, kf_poses=poses, points=points)
