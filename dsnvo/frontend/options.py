"""Options of the semi-direct front end (one dataclass, documented defaults).

Defaults follow rpg_svo's ``config.cpp`` / ``DepthFilter::Options`` where SVO
has the parameter, and CNN-SVO (Loo et al., ICRA 2019) for the depth-prior
seed initialisation. Pixel quantities are at pyramid level 0 unless a field
says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from dsnvo.core.errors import ConfigError

SEED_RULES = ("cnn", "provider", "none")
ROBUST_KERNELS = ("tukey", "huber")
BA_PRIOR_MODES = ("keyframe", "point", "none")


@dataclass
class FrontendOptions:
    """Every front-end parameter.

    Pyramid and sparse image alignment (Forster et al. 2014, sec. IV-A)
    -------------------------------------------------------------------
    n_pyr_levels : pyramid levels (level 0 = full image), each a 2x2 box
        half-sampling of the previous one.
    align_max_level, align_min_level : coarsest / finest level of sparse
        image alignment (coarse to fine, both inclusive).
    align_patch_size : side of the square patch (px at the level) whose
        photometric error sparse alignment minimises (SVO: 4).
    align_max_iter : Gauss-Newton iterations per level.
    align_eps : stop a level when the update norm (xi, 6-vector) is below this.
    align_max_points : at most this many reference features are used (evenly
        subsampled), bounding the cost per frame.
    align_affine_brightness : estimate gain and bias (I_cur = g I_ref + b) so
        exposure changes do not break tracking.

    Reprojection and feature alignment (sec. IV-B)
    ----------------------------------------------
    grid_size : cell side in px; one feature per cell is matched.
    max_features : maximum number of matched features per frame.
    reproject_n_keyframes : candidates come from the map points of this many
        nearest active keyframes only.
    feature_patch_size : side of the patch of 2-D feature alignment (SVO: 8).
    feature_align_max_iter : iterations of the 2-D inverse-compositional alignment.
    feature_align_max_shift : a match that moved farther than this from its
        prediction (px at level 0) is rejected.
    point_max_failures : a map point that failed to match this many times more
        often than it succeeded is deleted.

    Pose and structure optimisation (sec. IV-C)
    --------------------------------------------
    pose_max_iter : Gauss-Newton iterations of motion-only optimisation.
    robust_kernel : "tukey" or "huber" weights on reprojection errors,
        scale from the median absolute deviation (MAD).
    pose_scale_rule : "svo" (default): the robust scale is the MAD of the initial
        errors, kept fixed, forced to 0.85 px after 5 iterations, and a step that
        raises the robust cost is rolled back (SVO ``pose_optimizer``); "irls":
        the MAD scale re-estimated every iteration, no rollback (dsnvo before issue 12).
    pose_fix_scale_iter : with "svo", the iteration from which the scale is 0.85 px.
    pose_outlier_px : reprojection error (px at level 0, times 2**level of the
        measurement) above which a match is an outlier after optimisation.
    structure_n_points : points whose position is refined from all their
        observations after each frame (SVO: 20).
    structure_max_iter : Gauss-Newton iterations per refined point.

    Keyframes and mapping (sec. V)
    ------------------------------
    kf_min_dist : a new keyframe is taken when the camera is farther than this
        fraction of the mean scene depth from every nearby keyframe (SVO
        ``kfselect_mindist``).
    kf_min_tracked : ... or when fewer features than this are tracked.
    kf_window : active keyframes kept in the map (older ones and their points
        are retired), so the cost per frame stays flat on long runs.
    fast_threshold : FAST-9 intensity threshold (grey levels).
    corner_score : how new features are chosen per grid cell: "fast" (default:
        the strongest FAST response on level 0) or "shi_tomasi" (SVO: FAST
        corners on the ``corner_n_levels`` finest pyramid levels, the best
        Shi-Tomasi score per cell, kept above ``corner_min_score``; rejects
        edge-like corners along which 2-D alignment slides; used by ``--preset
        paper``). Not the default because it measured worse here (docs/benchmarks/frontend_issue12.md:
        KITTI 06 stereo 0.025 -> 0.058 m, 07 none 0.170 -> 0.329 m).
    corner_n_levels : pyramid levels searched for corners ("shi_tomasi").
    corner_min_score : Shi-Tomasi threshold (SVO ``triang_min_corner_score``: 20;
        CNN-SVO's vo_kitti.yaml: 30), grey levels squared scale of SVO.

    Depth filter (Vogiatzis & Hernandez 2011 as in SVO; CNN-SVO seeds)
    ------------------------------------------------------------------
    seed_rule : "cnn" (sigma_rho = mu / seed_cnn_divisor, CNN-SVO), "provider"
        (the provider's depth sigma propagated, sigma_rho = sigma_d / d**2;
        falls back to "cnn" where the provider has no sigma) or "none" (SVO's
        default: mu = 1 / median scene depth, sigma = z_range / 6, depth ignored).
    seed_cnn_divisor : divisor of the CNN-SVO rule (6).
    none_seed_neighbours : without depth, a new seed's mean is the median depth
        of this many nearest tracked features of the keyframe (within 3 grid
        cells) with sigma_rho = mu / none_seed_divisor; 0 = SVO's default seed
        (median scene depth) everywhere. Not a depth prior for BA.
    none_seed_divisor : see ``none_seed_neighbours``.
    seeds_without_depth : when depth is given, also start seeds (with SVO's
        default prior) at corners where it is invalid (sky, no stereo match);
        off by default: their long epipolar searches cost time and rarely converge.
    seed_a0, seed_b0 : initial Beta parameters (inlier / outlier evidence).
    seed_convergence_rule : "cnn" (default) or "svo". With "cnn", seeds started
        from a predicted depth (rules "cnn"/"provider") converge as in CNN-SVO:
        sigma_rho < z_range / ``seed_convergence_cnn`` with z_range = 1 / (0.5 *
        minimum scene depth) (CNN-SVO's ``addKeyframe(..., 0.5 * depth_min)``);
        seeds without a predicted depth (``--depth none``, invalid pixels) always
        use SVO's rule below. "svo" applies SVO's rule to every seed.
    seed_convergence_cnn : divisor of the CNN-SVO rule (CNN-SVO: 50).
    seed_convergence : SVO's rule: a seed converges when sigma_rho < z_range /
        this (SVO: 200), z_range = 1 / minimum scene depth ...
    seed_convergence_rel : ... or when sigma_rho < this * mu (relative depth
        uncertainty; SVO's absolute rule alone is too strict for the short
        baselines of forward motion, where near points rarely reach it).
    depth_sample_radius : the predicted depth of a corner is the minimum over a
        (2r+1)^2 window (px): corners lie on occluding contours and belong to
        the nearer surface.
    seed_max_kf_age : seeds of keyframes older than this many keyframes are dropped.
    seed_px_noise : measurement noise of the epipolar match (px, level 0).
    seed_zmssd_thresh : best ZMSSD per pixel of the epipolar search above which
        the search fails (grey levels squared).
    seed_search_sigmas : the epipolar segment covers mu +- this many sigma (inverse depth).
    seed_match_ratio : the best ZMSSD along the segment must be below this
        fraction of the best score more than 2 px away (a distinctiveness test
        against repeated texture; 1 disables it).
    seed_max_epi_length : longest epipolar segment searched (px at the search level).
    seed_epi_step : step along the epipolar segment (px at the search level).
    weak_depth_points : on a keyframe taken while tracking is WEAK and depth is
        given, new corners with valid depth become map points at once (as at
        initialisation) instead of seeds. Off by default: CNN-SVO puts
        unfiltered network depths into the map only at (re)initialisation.
    weak_seed_convergence_rel : relative convergence threshold used instead
        of ``seed_convergence_rel`` while tracking is WEAK (0 = no relaxation,
        the default).
    n_backward_keyframes : a new keyframe's seeds are also updated from this
        many previous keyframes (backward filtering, CNN-SVO / SVO Pro).
    seed_max_per_frame : at most this many seeds are updated per frame.

    Tracking quality and recovery
    -----------------------------
    quality_min_good : at least this many inliers for GOOD.
    quality_min_tracked : fewer inliers than this is LOST.
    quality_max_drop_fts : a frame is WEAK when it tracks more than this many
        features fewer than the previous frame (CNN-SVO ``quality_max_drop_fts``: 150) ...
    quality_max_drop : ... or when the relative drop of inliers from the
        previous frame exceeds this (1 = off, the default; dsnvo used 0.6).
    reloc_n_keyframes : relocalisation tries this many recent keyframes.
    reloc_max_frames : the map is kept (the frames are LOST, the pose coasts at
        constant velocity) for at most this many consecutive failed frames
        when the frame is unusable (too few corners) or there is no depth;
        then a new map is started.
    mono_standby_init : without depth, start a two-view initialisation as soon
        as fewer than ``mono_standby_below`` features are tracked and switch to
        its map (scaled to the old map's measured motion) when it succeeds
        while tracking is still that weak, before the map is lost.
    mono_standby_below : see ``mono_standby_init``.
    init_min_disparity : two-view initialisation (no depth) waits for this median
        feature disparity (px, level 0).
    init_min_inliers : minimum RANSAC inliers of the two-view initialisation.
    init_ransac_thresh : RANSAC threshold of the essential matrix (px).
    init_max_frames : give up a two-view attempt after this many frames and
        restart it from the current frame.
    rng_seed : seed of the two-view initialisation's RANSAC (a seeded order of
        the correspondences; 0 = detection order); the pipeline sets it from
        ``run.seed`` (a value in a config file is overridden by the run seed), so
        runs with different seeds differ and runs with the same seed are identical.

    Depth priors of bundle adjustment (built by ``SemiDirectVO.ba_problem``)
    -------------------------------------------------------------------------
    ba_prior_mode : "keyframe" (default): the per-point priors of one keyframe
        together carry the information of ONE scale prior: each sigma is
        inflated by sqrt(number of priors of that keyframe), since network
        errors are spatially correlated and converged seeds already contain
        the prior (no double counting); "point": independent per-point priors
        (dsnvo before issue 12); "none": no depth priors.
    ba_prior_range_ref : metres; without a provider sigma, a prior's sigma is
        d / seed_cnn_divisor * max(1, d / this), so far points (where networks
        are biased short) weigh less (0 disables the range weighting).
    """

    # pyramid / sparse alignment
    n_pyr_levels: int = 5
    align_max_level: int = 4
    align_min_level: int = 2
    align_patch_size: int = 4
    align_max_iter: int = 30
    align_eps: float = 1e-6
    align_max_points: int = 300
    align_affine_brightness: bool = True
    # reprojection / feature alignment
    grid_size: int = 30
    max_features: int = 200
    reproject_n_keyframes: int = 5
    feature_patch_size: int = 8
    feature_align_max_iter: int = 10
    feature_align_max_shift: float = 6.0
    point_max_failures: int = 12
    # pose / structure
    pose_max_iter: int = 10
    robust_kernel: str = "tukey"
    pose_outlier_px: float = 2.0
    pose_scale_rule: str = "svo"
    pose_fix_scale_iter: int = 5
    structure_n_points: int = 20
    structure_max_iter: int = 5
    # keyframes / features
    kf_min_dist: float = 0.12
    kf_min_tracked: int = 50
    kf_window: int = 10
    fast_threshold: int = 15
    corner_score: str = "fast"
    corner_n_levels: int = 3
    corner_min_score: float = 20.0
    # depth filter
    seed_rule: str = "cnn"
    seed_cnn_divisor: float = 6.0
    none_seed_neighbours: int = 3
    none_seed_divisor: float = 2.0
    seeds_without_depth: bool = False
    seed_a0: float = 10.0
    seed_b0: float = 10.0
    seed_convergence_rule: str = "cnn"
    seed_convergence_cnn: float = 50.0
    seed_convergence: float = 200.0
    seed_convergence_rel: float = 0.03
    depth_sample_radius: int = 0
    seed_max_kf_age: int = 5
    seed_px_noise: float = 1.0
    seed_zmssd_thresh: float = 2000.0
    seed_search_sigmas: float = 2.0
    seed_match_ratio: float = 0.8
    seed_max_epi_length: float = 200.0
    seed_epi_step: float = 0.7
    n_backward_keyframes: int = 2
    weak_depth_points: bool = False
    weak_seed_convergence_rel: float = 0.0
    seed_max_per_frame: int = 400
    # quality / recovery
    quality_min_good: int = 50
    quality_min_tracked: int = 20
    quality_max_drop_fts: int = 150
    quality_max_drop: float = 1.0
    reloc_n_keyframes: int = 3
    reloc_max_frames: int = 3
    mono_standby_init: bool = True
    mono_standby_below: int = 60
    init_min_disparity: float = 20.0
    init_min_inliers: int = 50
    init_ransac_thresh: float = 1.0
    init_max_frames: int = 30
    rng_seed: int = 0
    # bundle-adjustment depth priors
    ba_prior_mode: str = "keyframe"
    ba_prior_range_ref: float = 20.0

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise :class:`ConfigError` on an inconsistent value."""
        if self.n_pyr_levels < 1:
            raise ConfigError("frontend.n_pyr_levels must be >= 1")
        if not (0 <= self.align_min_level <= self.align_max_level < self.n_pyr_levels):
            raise ConfigError(
                "frontend: need 0 <= align_min_level <= align_max_level < n_pyr_levels, got "
                f"{self.align_min_level}, {self.align_max_level}, {self.n_pyr_levels}"
            )
        if self.align_patch_size < 2 or self.align_patch_size % 2:
            raise ConfigError("frontend.align_patch_size must be even and >= 2")
        if self.feature_patch_size < 4 or self.feature_patch_size % 2:
            raise ConfigError("frontend.feature_patch_size must be even and >= 4")
        if self.seed_rule not in SEED_RULES:
            raise ConfigError(f"frontend.seed_rule must be one of {SEED_RULES}, got {self.seed_rule!r}")
        if self.seed_convergence_rule not in ("cnn", "svo"):
            raise ConfigError(f"frontend.seed_convergence_rule must be 'cnn' or 'svo', got {self.seed_convergence_rule!r}")
        if self.pose_scale_rule not in ("svo", "irls"):
            raise ConfigError(f"frontend.pose_scale_rule must be 'svo' or 'irls', got {self.pose_scale_rule!r}")
        if self.corner_score not in ("shi_tomasi", "fast"):
            raise ConfigError(f"frontend.corner_score must be 'shi_tomasi' or 'fast', got {self.corner_score!r}")
        if not (1 <= self.corner_n_levels <= self.n_pyr_levels):
            raise ConfigError("frontend.corner_n_levels must be in [1, n_pyr_levels]")
        if self.ba_prior_mode not in BA_PRIOR_MODES:
            raise ConfigError(f"frontend.ba_prior_mode must be one of {BA_PRIOR_MODES}, got {self.ba_prior_mode!r}")
        if self.robust_kernel not in ROBUST_KERNELS:
            raise ConfigError(f"frontend.robust_kernel must be one of {ROBUST_KERNELS}, got {self.robust_kernel!r}")
        for name in ("grid_size", "max_features", "kf_window", "align_max_iter", "pose_max_iter"):
            if getattr(self, name) < 1:
                raise ConfigError(f"frontend.{name} must be >= 1")
        if self.kf_window < 3:
            raise ConfigError("frontend.kf_window must be >= 3")
        if self.quality_min_tracked > self.quality_min_good:
            raise ConfigError("frontend.quality_min_tracked must be <= quality_min_good")

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]
