"""Depth filter: Gaussian x Beta in inverse depth (Vogiatzis & Hernandez, IVC 2011), as in SVO.

Each seed is a feature of a keyframe whose inverse range ``rho`` (1 / distance
along the unit bearing) is modelled by the parametric posterior

    q(rho, pi | a, b, mu, sigma^2) = Beta(pi | a, b) N(rho | mu, sigma^2)

(Vogiatzis & Hernandez eq. 19; Forster et al. 2014 eq. 14). A measurement
``x`` with variance ``tau^2`` comes from the inlier Gaussian with probability
``pi`` or from a uniform outlier density ``1 / z_range``; :func:`update_seeds`
is the moment-matching update of the paper's supplementary material (SVO
``DepthFilter::updateSeed``). The update is deterministic: CNN-SVO's random
outlier draws are not used.

Seed initialisation (:func:`init_seeds`), the point of dsnvo:

* ``cnn`` — CNN-SVO (Loo et al., ICRA 2019, sec. III-B): ``mu = 1 / d_pred``,
  ``sigma = mu / 6`` (in inverse depth);
* ``provider`` — the provider's own one-sigma depth uncertainty, propagated
  to inverse depth to first order: ``sigma_rho = sigma_d / d^2``;
* ``none`` — SVO's form of the seed without depth: ``mu = 1 / median scene depth``,
  ``sigma = z_range / 6`` with ``z_range = 1 / minimum scene depth`` (dsnvo's range: SVO passes
  half the minimum depth, a range and a starting sigma twice as large, and a convergence test
  twice as loose).

Convergence (``seed_convergence_rule``): a seed started from a predicted depth
converges as in CNN-SVO, ``sigma < z_range / seed_convergence_cnn`` (50) with
``z_range = 1 / (0.5 * minimum scene depth)``; a seed without one (``none``, or
an invalid pixel) as in SVO, ``sigma < z_range / seed_convergence`` (200) with
``z_range = 1 / minimum scene depth``, or ``sigma < seed_convergence_rel * mu``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError
from dsnvo.core.lie import inverse_matrix, transform_points

from .kernels.seeds import update_seed_group, update_seeds_batch
from .matcher import PATCH_HALF

if TYPE_CHECKING:  # the filter reads the patch / pyramid and BA-prior fields of other stages too
    from .options import FrontendOptions

#: ``seed_rule`` values.
SEED_RULES = ("cnn", "provider", "none")

#: ``seed_outlier_model`` values, in the order of the kernel's ``outlier_model`` codes
OUTLIER_MODELS = ("uniform", "cnnsvo")


@dataclass
class SeedOptions:
    """Depth filter and seeds (Vogiatzis & Hernandez 2011 as in SVO; CNN-SVO seeds).

    seed_rule : "provider" (default: the provider's depth sigma propagated,
        sigma_rho = sigma_d / d**2; falls back to "cnn" where the provider has no
        sigma, e.g. ``gt``), "cnn" (sigma_rho = mu / seed_cnn_divisor, CNN-SVO) or "none" (SVO's
        default: mu = 1 / median scene depth, sigma = z_range / 6, depth ignored).
        The shipped DSN's sigma grows with range and where it is unsure, so its far
        and doubtful seeds start wide. Measured with it, BA on, median Sim(3) ATE over
        seeds 0-4, cnn -> provider: KITTI 06 0.066 -> 0.044 m, 07 0.441 -> 0.369 m
        (``none``: 0.059 / 0.296 m); synthetic, seed 0: sim01 0.91 -> 0.40, sim02 0.84
        -> 0.62, sim03 8.52 -> 7.39, sim04 1.22 -> 1.05 m; seeds 0-2: sim00 0.176 ->
        0.234, sim05 1.50 -> 1.71 m; ``stereo`` (corner sigma z^2 / (f b) * 0.5 px,
        ``sigma_rel=0``) on 06: 0.021 -> 0.022 m. Inflating or shrinking the provider's sigma by 2 made
        06 and 07 worse (docs/design.md).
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
        this (SVO: 200), z_range = 1 / minimum scene depth (SVO: 1 / (0.5 minimum depth)) ...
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
    seed_outlier_model : the outlier density of the seed update: "uniform" (default, SVO:
        1 / z_range over the inverse-range interval) or "cnnsvo" (CNN-SVO's C++ draws a depth in
        metres uniformly between the seed's 1-sigma bounds, the far one capped at 150 m, and
        uses it as the density, a unit mix-up that makes the outlier term far larger; here the
        expected value of that draw, so runs stay deterministic).
    n_backward_keyframes : after a new keyframe, seeds are also updated from this
        many previous keyframes (backward filtering; CNN-SVO: 5, ``core_n_kfs_df``) ...
    backward_seeds : ... "new" (default): only the new keyframe's seeds; "all": every seed but
        those of the keyframe that updates them (CNN-SVO).
    weak_depth_points : on a keyframe taken while tracking is WEAK and depth is
        given, new corners with valid depth become map points at once (as at
        initialisation) instead of seeds. Off by default: CNN-SVO puts
        unfiltered network depths into the map only at (re)initialisation.
    depth_point_max_rel_sigma : map points placed at their predicted depth at once (a
        map from depth, ``weak_depth_points``) only where the provider's sigma / depth is at
        most this; the other corners become seeds (0 = every corner with a depth; providers
        without a sigma: every corner). See :func:`dsnvo.frontend.mapping.confident_depth`.
    depth_point_min_count : ... topped up with the most confident others to this many points.
    weak_seed_convergence_rel : relative convergence threshold used instead
        of ``seed_convergence_rel`` while tracking is WEAK (0 = no relaxation,
        the default).
    seed_max_per_frame : at most this many seeds are updated per frame: the least-updated of
        those whose mean depth projects into the frame (``seed_budget_in_view``) ...
    seed_budget_in_view : ... when True (default); False: the least-updated of all, in view or
        not. Seeds that left the view are never searched, so
        they stay least-updated and, in a turn, took the whole budget: on the 4 km synthetic
        drive at 1241x376 a non-keyframe frame selected 400 of ~1,000 seeds, searched ~100 and
        updated 2-11 of them.
    """

    seed_rule: str = "provider"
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
    seed_outlier_model: str = "uniform"
    n_backward_keyframes: int = 2
    backward_seeds: str = "new"
    weak_depth_points: bool = False
    depth_point_max_rel_sigma: float = 0.0
    depth_point_min_count: int = 100
    weak_seed_convergence_rel: float = 0.0
    seed_max_per_frame: int = 400
    seed_budget_in_view: bool = True

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise :class:`~dsnvo.core.errors.ConfigError` on an inconsistent value."""
        if self.seed_rule not in SEED_RULES:
            raise ConfigError(f"frontend.seed_rule must be one of {SEED_RULES}, got {self.seed_rule!r}")
        if self.backward_seeds not in ("new", "all"):
            raise ConfigError(f"frontend.backward_seeds must be 'new' or 'all', got {self.backward_seeds!r}")
        if self.seed_outlier_model not in OUTLIER_MODELS:
            raise ConfigError(f"frontend.seed_outlier_model must be one of {OUTLIER_MODELS}, got "
                              f"{self.seed_outlier_model!r}")
        if self.seed_convergence_rule not in ("cnn", "svo"):
            raise ConfigError(f"frontend.seed_convergence_rule must be 'cnn' or 'svo', got {self.seed_convergence_rule!r}")


def init_seeds(
    range_pred: np.ndarray,
    sigma_pred: np.ndarray | None,
    rule: str,
    range_median: float,
    range_min: float,
    cnn_divisor: float = 6.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Initial ``(mu, sigma2, z_range)`` of N seeds (inverse metres / map units).

    range_pred : (N,) predicted range along the bearing (NaN where the provider
        has no depth; those seeds fall back to the ``none`` rule).
    sigma_pred : (N,) one-sigma of the predicted range (same units), NaN / None if unknown.
    range_median, range_min : scene statistics of the keyframe (SVO's default seed).
    """
    z_range0 = 1.0 / max(range_min, 1e-6)
    d = np.asarray(range_pred, dtype=float)
    n = len(d)
    mu = np.full(n, 1.0 / max(range_median, 1e-6))
    z_range = np.full(n, z_range0)
    sigma2 = np.full(n, (z_range0 / 6.0) ** 2)
    if rule == "none":
        return mu, sigma2, z_range
    have = np.isfinite(d) & (d > 0)
    rho = np.where(have, 1.0 / np.where(have, d, 1.0), np.nan)
    s_rho = rho / cnn_divisor
    if rule == "provider" and sigma_pred is not None:
        sd = np.asarray(sigma_pred, dtype=float)
        ok = have & np.isfinite(sd) & (sd > 0)
        s_rho = np.where(ok, sd / np.where(have, d, 1.0) ** 2, s_rho)
    mu = np.where(have, rho, mu)
    sigma2 = np.where(have, s_rho**2, sigma2)
    z_range = np.where(have, np.maximum(z_range, 1.5 * np.nan_to_num(rho)), z_range)
    return mu, sigma2, z_range


def prior_sigma_from_range(d: np.ndarray, options: "FrontendOptions", sigma: np.ndarray | None = None) -> np.ndarray:
    """One-sigma (metres) of a BA depth prior of depth ``d``.

    Without a provider sigma (``sigma`` None, or NaN / <= 0 there): ``d / seed_cnn_divisor``
    (CNN-SVO's mu/6 to first order), times ``max(1, d / ba_prior_range_ref)`` so that far
    points, where learned depth is least reliable, weigh less (``ba_prior_range_ref`` 0: off).
    With one: the provider's sigma, range-weighted the same way when
    ``ba_prior_range_provider == "always"``.
    """
    d = np.asarray(d, float)
    w = np.maximum(1.0, d / options.ba_prior_range_ref) if options.ba_prior_range_ref > 0 else np.ones_like(d)
    s = d / options.seed_cnn_divisor * w
    if sigma is None:
        return s
    sz = np.asarray(sigma, float)
    if options.ba_prior_range_provider == "always":
        sz = sz * w
    return np.where(np.isfinite(sz) & (sz > 0), sz, s)


def update_seeds(mu, sigma2, a, b, z_range, x, tau2, outlier_model: str = "uniform"):
    """One Gaussian x Beta update of seeds with measurements ``x`` (inverse range) of variance ``tau2``.

    All arguments are (N,) arrays; returns the new ``(mu, sigma2, a, b)``. ``outlier_model`` is
    :attr:`SeedOptions.seed_outlier_model`. Moment matching of Vogiatzis & Hernandez (2011), supplementary eqs. (as SVO ``updateSeed``);
    :meth:`DepthFilter.update` applies the same per seed inside its kernel (:func:`.kernels.seeds.update_seed`).
    """
    args = [np.ascontiguousarray(v, dtype=np.float64) for v in (mu, sigma2, a, b, z_range, x, tau2)]
    return update_seeds_batch(*args, OUTLIER_MODELS.index(outlier_model))


def converged(sigma2: np.ndarray, z_range: np.ndarray, threshold: float, mu: np.ndarray | None = None,
              rel: float = 0.0) -> np.ndarray:
    """(N,) bool: ``sqrt(sigma2) < z_range / threshold`` (SVO) or ``sqrt(sigma2) < rel * mu``."""
    s = np.sqrt(sigma2)
    out = s < z_range / threshold
    if mu is not None and rel > 0:
        out |= s < rel * mu
    return out


@dataclass
class ConvergedSeeds:
    """Seeds that became map points in one update.

    kf_id : (M,) keyframe id of each seed.
    uv : (M, 2) level-0 pixel in that keyframe.
    level : (M,) pyramid level of its feature there.
    p_ref : (M, 3) point in the keyframe's camera frame (metres, or map units without depth).
    prior_depth : (M,) predicted z-depth (NaN when none).
    prior_sigma : (M,) its one-sigma (metres, NaN when none).
    """

    kf_id: np.ndarray
    uv: np.ndarray
    level: np.ndarray
    p_ref: np.ndarray
    prior_depth: np.ndarray
    prior_sigma: np.ndarray


class DepthFilter:
    """Seeds of the recent keyframes (struct of arrays), updated by every frame."""

    _FIELDS = ("kf_id", "kf_seq", "uv", "level", "f", "mu", "sigma2", "a", "b", "z_range", "n_upd", "prior_depth",
               "prior_sigma", "conv_div", "conv_rel")

    def __init__(self, camera: PinholeCamera, options: "FrontendOptions"):
        self.camera = camera
        self.o = options
        self.px_error_angle = 2.0 * np.arctan(options.seed_px_noise / (2.0 * camera.fx))
        #: cumulative counters of the run (seed updates selected / searched / matched / applied, ...)
        self.stats = {"selected": 0, "searched": 0, "found": 0, "updated": 0, "converged": 0, "removed": 0}
        self.clear()

    def clear(self) -> None:
        """Drop every seed (a new map starts)."""
        self.kf_id = np.zeros(0, np.int64)
        self.kf_seq = np.zeros(0, np.int64)
        self.uv = np.zeros((0, 2))
        self.level = np.zeros(0, np.int64)  #: pyramid level of each seed's feature (its reference patch's)
        self.f = np.zeros((0, 3))
        self.mu = np.zeros(0)
        self.sigma2 = np.zeros(0)
        self.a = np.zeros(0)
        self.b = np.zeros(0)
        self.z_range = np.zeros(0)
        self.n_upd = np.zeros(0, np.int64)
        self.prior_depth = np.zeros(0)
        self.prior_sigma = np.zeros(0)
        self.conv_div = np.zeros(0)  #: per seed: converged when sigma < z_range / conv_div ...
        self.conv_rel = np.zeros(0)  #: ... or sigma < conv_rel * mu

    def __len__(self) -> int:
        return len(self.mu)

    def _keep(self, m: np.ndarray) -> None:
        for name in self._FIELDS:
            setattr(self, name, getattr(self, name)[m])

    def add_seeds(self, kf_id: int, kf_seq: int, uv: np.ndarray, depth_z, sigma_z, depth_median: float,
                  depth_min: float, rule: str, divisor: float | None = None, is_prediction: bool = True,
                  level=None) -> None:
        """New seeds at level-0 pixels ``uv`` (N, 2) of a keyframe.

        depth_z / sigma_z : (N,) predicted z-depth and its sigma (NaN = none) or None.
        depth_median / depth_min : the keyframe's scene depth statistics (z-depth).
        divisor : the "cnn" rule's divisor (default ``seed_cnn_divisor``).
        is_prediction : False when ``depth_z`` is only a map-based guess: it is then
            not kept as a depth prior for bundle adjustment.
        level : (N,) pyramid levels of the corners (None: 0).
        """
        divisor = self.o.seed_cnn_divisor if divisor is None else divisor
        n = len(uv)
        if n == 0:
            return
        ray = self.camera.bearing(uv)
        norm = np.linalg.norm(ray, axis=1)
        f = ray / norm[:, None]
        r_pred = np.full(n, np.nan) if depth_z is None else np.asarray(depth_z, float) * norm
        s_pred = None if sigma_z is None else np.asarray(sigma_z, float) * norm
        mu, s2, zr = init_seeds(r_pred, s_pred, rule, depth_median * float(np.median(norm)), depth_min, divisor)
        pd = np.full(n, np.nan) if depth_z is None or not is_prediction else np.asarray(depth_z, float)
        # convergence rule per seed: CNN-SVO's for seeds started from a predicted depth
        cnn = np.isfinite(pd) & (pd > 0) & (rule != "none") & (self.o.seed_convergence_rule == "cnn")
        zr = np.where(cnn, np.maximum(2.0 / max(depth_min, 1e-6), zr), zr)
        conv_div = np.where(cnn, self.o.seed_convergence_cnn, self.o.seed_convergence)
        conv_rel = np.where(cnn, 0.0, self.o.seed_convergence_rel)
        if depth_z is None or not is_prediction:
            ps = np.full(n, np.nan)
        else:
            # the provider's sigma where it has one, else sigma_rho = mu/6 -> sigma_d ~ d/6; range-weighted
            ps = prior_sigma_from_range(pd, self.o, sigma_z if rule == "provider" else None)
        add = dict(
            kf_id=np.full(n, kf_id, np.int64),
            kf_seq=np.full(n, kf_seq, np.int64),
            uv=np.asarray(uv, float),
            level=np.zeros(n, np.int64) if level is None else np.asarray(level, np.int64).reshape(n),
            f=f,
            mu=mu,
            sigma2=s2,
            a=np.full(n, self.o.seed_a0),
            b=np.full(n, self.o.seed_b0),
            z_range=zr,
            n_upd=np.zeros(n, np.int64),
            prior_depth=pd,
            prior_sigma=ps,
            conv_div=conv_div,
            conv_rel=conv_rel,
        )
        for name in self._FIELDS:
            setattr(self, name, np.concatenate([getattr(self, name), add[name]]))

    def remove_old(self, current_kf_seq: int) -> None:
        """Drop seeds whose keyframe is more than ``seed_max_kf_age`` keyframes old."""
        self._keep(current_kf_seq - self.kf_seq <= self.o.seed_max_kf_age)

    def remove_keyframe(self, kf_id: int) -> None:
        """Drop the seeds of keyframe ``kf_id``."""
        self._keep(self.kf_id != kf_id)

    def _in_view(self, idx: np.ndarray, T_c_w: np.ndarray, keyframes: dict) -> np.ndarray:
        """(len(idx),) True where seed ``idx``'s mean-depth point, seen from its keyframe, lies in
        front of the camera ``T_c_w`` and projects inside the image (patch border kept)."""
        ok = np.zeros(len(idx), bool)
        kid = self.kf_id[idx]
        for k in np.unique(kid):
            kf = keyframes.get(int(k))
            if kf is None or kf.pyr is None:
                continue
            m = np.flatnonzero(kid == k)
            i = idx[m]
            pc = transform_points(T_c_w @ kf.T_w_c, self.f[i] / self.mu[i, None])
            front = pc[:, 2] > 1e-6
            uv = self.camera.project(np.where(front[:, None], pc, 1.0))
            ok[m] = front & self.camera.in_image(uv, border=self.o.feature_patch_size)
        return ok

    def update(self, pyr: list[np.ndarray], T_w_c: np.ndarray, keyframes: dict, only_kf: int | None = None,
               skip_kf: int | None = None, rel: float | None = None) -> ConvergedSeeds:
        """Update the seeds with one frame (pyramid + pose) and pop the converged ones.

        keyframes : id -> Keyframe (for the reference images and poses).
        only_kf : update only the seeds of this keyframe (backward filtering).
        skip_kf : do not update the seeds of this keyframe (the frame itself).
        rel : relative convergence threshold applied to every seed in addition to its own
            rule (relaxation while tracking is weak; None or 0: none).
        """
        o = self.o
        T_c_w = inverse_matrix(T_w_c)
        sel = np.ones(len(self), bool)
        if only_kf is not None:
            sel &= self.kf_id == only_kf
        if skip_kf is not None:
            sel &= self.kf_id != skip_kf
        idx_all = np.flatnonzero(sel)
        if len(idx_all) > o.seed_max_per_frame and o.seed_budget_in_view:
            idx_all = idx_all[self._in_view(idx_all, T_c_w, keyframes)]
        if len(idx_all) > o.seed_max_per_frame:
            # prefer the least-updated seeds (deterministic)
            order = np.lexsort((idx_all, self.n_upd[idx_all]))
            idx_all = np.sort(idx_all[order[: o.seed_max_per_frame]])
        pyr_t = tuple(pyr)
        c = self.camera
        for kid in np.unique(self.kf_id[idx_all]):
            kf = keyframes.get(int(kid))
            if kf is None or kf.pyr is None:
                continue
            idx = idx_all[self.kf_id[idx_all] == kid]
            T_cur_ref = T_c_w @ kf.T_w_c
            if np.linalg.norm(T_cur_ref[:3, 3]) < 1e-9:
                continue
            # epipolar match, triangulation and the Gaussian x Beta update of each seed, in place
            searched, found, updated = update_seed_group(
                pyr_t, tuple(kf.pyr), T_cur_ref, inverse_matrix(T_cur_ref), idx, self.uv, self.level, self.f, self.mu,
                self.sigma2, self.a, self.b, self.z_range, self.n_upd, o.seed_search_sigmas, c.fx, c.fy, c.cx, c.cy,
                o.feature_patch_size, o.n_pyr_levels - 1, o.seed_epi_step, o.seed_zmssd_thresh,
                o.seed_max_epi_length, o.seed_match_ratio, PATCH_HALF, self.px_error_angle,
                OUTLIER_MODELS.index(o.seed_outlier_model))
            self.stats["selected"] += len(idx)
            self.stats["searched"] += int(searched)
            self.stats["found"] += int(found)
            self.stats["updated"] += int(updated)
        # bad seeds: inlier ratio collapsed or invalid inverse depth
        bad = ~np.isfinite(self.mu) | (self.mu <= 0) | (self.a / (self.a + self.b) < 0.15)
        s = np.sqrt(self.sigma2)
        conv = (s < self.z_range / self.conv_div) | (s < self.conv_rel * self.mu)
        if rel:
            conv |= s < rel * self.mu
        conv &= ~bad & (self.n_upd > 0)
        out = ConvergedSeeds(
            self.kf_id[conv],
            self.uv[conv],
            self.level[conv],
            self.f[conv] / self.mu[conv, None],
            self.prior_depth[conv],
            self.prior_sigma[conv],
        )
        self.stats["converged"] += int(conv.sum())
        self.stats["removed"] += int(bad.sum())
        self._keep(~(conv | bad))
        return out
