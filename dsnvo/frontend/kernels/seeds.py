"""Numba kernels of the depth filter (:mod:`dsnvo.frontend.depth_filter`): triangulation of a
match, its range uncertainty, the Gaussian x Beta seed update, and the update of one reference
keyframe's seeds with a frame (:func:`update_seed_group`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .patches import epi_match_one


@njit(cache=True, inline="always")
def triangulate_range(T, f0, f1, f2, g0, g1, g2):
    """Range along the reference bearing ``f`` minimising ``|z_r R f + t - z_c g|`` (SVO; ``g``: the
    current bearing, T = T_cur_ref): ``(z_r, ok)``, ok when the system is regular and both ranges > 0."""
    r0 = T[0, 0] * f0 + T[0, 1] * f1 + T[0, 2] * f2
    r1 = T[1, 0] * f0 + T[1, 1] * f1 + T[1, 2] * f2
    r2 = T[2, 0] * f0 + T[2, 1] * f1 + T[2, 2] * f2
    t0, t1, t2 = T[0, 3], T[1, 3], T[2, 3]
    a11 = r0 * r0 + r1 * r1 + r2 * r2
    a12 = -(r0 * g0 + r1 * g1 + r2 * g2)
    a22 = g0 * g0 + g1 * g1 + g2 * g2
    b1 = -(r0 * t0 + r1 * t1 + r2 * t2)
    b2 = g0 * t0 + g1 * t1 + g2 * t2
    det = a11 * a22 - a12 * a12
    if not abs(det) > 1e-12:
        return 0.0, False
    z_r = (a22 * b1 - a12 * b2) / det
    z_c = (a11 * b2 - a12 * b1) / det
    return z_r, z_r > 0 and z_c > 0


@njit(cache=True, inline="always")
def range_error(T_ref_cur, f0, f1, f2, z, px_error_angle):
    """Range uncertainty of the range ``z`` along the unit reference bearing ``f`` for a one-pixel error
    (SVO ``computeTau``; Forster et al. 2014, sec. V, the angle construction of fig. 5)."""
    t0, t1, t2 = T_ref_cur[0, 3], T_ref_cur[1, 3], T_ref_cur[2, 3]
    tn = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    if tn < 1e-12:
        return np.inf
    a0, a1, a2 = f0 * z - t0, f1 * z - t1, f2 * z - t2
    an = max(np.sqrt(a0 * a0 + a1 * a1 + a2 * a2), 1e-12)
    alpha = np.arccos(min(max((f0 * t0 + f1 * t1 + f2 * t2) / tn, -1.0), 1.0))
    beta = np.arccos(min(max(-(a0 * t0 + a1 * t1 + a2 * t2) / (tn * an), -1.0), 1.0))
    beta_plus = beta + px_error_angle
    gamma_plus = np.pi - alpha - beta_plus
    return tn * np.sin(beta_plus) / max(np.sin(gamma_plus), 1e-12) - z


@njit(cache=True, inline="always")
def update_seed(mu, sigma2, a, b, z_range, x, tau2, outlier_model=0):
    """One Gaussian x Beta update of a seed with the inverse-range measurement ``x`` of variance
    ``tau2`` (Vogiatzis & Hernandez 2011, moment matching as SVO ``updateSeed``): (mu, sigma2, a, b).

    ``outlier_model`` 0: the outlier density is uniform over the inverse-range interval, 1 / z_range
    (SVO). 1: CNN-SVO's term, which draws a depth in metres uniformly between the seed's
    1-sigma bounds (the far one capped at 150 m) and uses it as the density; here its expected
    value, the midpoint of those bounds, so the update stays deterministic.
    """
    norm_scale = np.sqrt(sigma2 + tau2)
    s2 = 1.0 / (1.0 / sigma2 + 1.0 / tau2)
    m = s2 * (mu / sigma2 + x / tau2)
    gauss = np.exp(-0.5 * ((x - mu) / norm_scale) ** 2) / (norm_scale * np.sqrt(2.0 * np.pi))
    C1 = a / (a + b) * gauss
    if outlier_model == 1:
        sig = np.sqrt(sigma2)
        C2 = b / (a + b) * 0.5 * (1.0 / (mu + sig) + 1.0 / max(mu - sig, 1.0 / 150.0))
    else:
        C2 = b / (a + b) / z_range
    nrm = C1 + C2
    C1 = C1 / nrm
    C2 = C2 / nrm
    f = C1 * (a + 1.0) / (a + b + 1.0) + C2 * a / (a + b + 1.0)
    e = C1 * (a + 1.0) * (a + 2.0) / ((a + b + 1.0) * (a + b + 2.0)) + C2 * a * (a + 1.0) / (
        (a + b + 1.0) * (a + b + 2.0))
    mu_new = C1 * m + C2 * mu
    sigma2_new = C1 * (s2 + m * m) + C2 * (sigma2 + mu * mu) - mu_new * mu_new
    a_new = (e - f) / (f - e / f)
    b_new = a_new * (1.0 - f) / f
    return mu_new, max(sigma2_new, 1e-30), a_new, b_new


@njit(cache=True)
def update_seeds_batch(mu, sigma2, a, b, z_range, x, tau2, outlier_model=0):
    """:func:`update_seed` of N seeds (all (N,) arrays): the new (mu, sigma2, a, b)."""
    n = mu.shape[0]
    out = np.empty((4, n))
    for i in range(n):
        out[0, i], out[1, i], out[2, i], out[3, i] = update_seed(mu[i], sigma2[i], a[i], b[i], z_range[i], x[i],
                                                                  tau2[i], outlier_model)
    return out[0], out[1], out[2], out[3]


@njit(cache=True)
def update_seed_group(cur_pyr, ref_pyr, T_cur_ref, T_ref_cur, idx, uv, level, f, mu, sigma2, a, b, z_range, n_upd,
                      search_sigmas, fx, fy, cx, cy, patch_size, max_level, step, zmssd_thresh, max_epi_length,
                      ratio, half, px_error_angle, outlier_model=0):
    """Update the seeds ``idx`` of one reference keyframe with the current frame, in place
    (:meth:`dsnvo.frontend.depth_filter.DepthFilter.update`).

    ``ref_pyr``: the keyframe's pyramid (tuple); ``level``: each seed's feature level in it.
    Per seed: the epipolar match (:func:`epi_match_one`) over the ranges of ``mu +- search_sigmas
    sigma`` in inverse range (the far end capped at 1e4 / the group's mean mu); a search without a
    match adds 1 to ``b`` (evidence for the outlier model, SVO); a match is triangulated, its
    inverse-range variance taken from the one-pixel range error (:func:`range_error`), and the seed updated
    (:func:`update_seed`). Returns the counts (searched, found, updated).
    """
    n = idx.shape[0]
    if n == 0:
        return 0, 0, 0
    pb = np.empty((patch_size + 2, patch_size + 2), np.float32)
    mean_mu = 0.0
    for j in range(n):
        mean_mu += mu[idx[j]]
    far_cap = 1e4 / max(mean_mu / n, 1e-9)
    n_searched = 0
    n_found = 0
    n_updated = 0
    for j in range(n):
        i = idx[j]
        sig = np.sqrt(sigma2[i])
        r_near = 1.0 / (mu[i] + search_sigmas * sig)
        r_far = min(1.0 / max(mu[i] - search_sigmas * sig, 1e-8), far_cap)
        f0, f1, f2 = f[i, 0], f[i, 1], f[i, 2]
        x, y, found, searched = epi_match_one(
            cur_pyr, ref_pyr, level[i], T_cur_ref, uv[i, 0], uv[i, 1], f0, f1, f2, 1.0 / mu[i], r_near, r_far, fx, fy,
            cx, cy, patch_size, max_level, step, zmssd_thresh, max_epi_length, ratio, half, pb)
        n_searched += searched
        n_found += found
        if not found:
            if searched:
                b[i] += 1.0
            continue
        g0 = (x - cx) / fx
        g1 = (y - cy) / fy
        gn = np.sqrt(g0 * g0 + g1 * g1 + 1.0)
        z, ok = triangulate_range(T_cur_ref, f0, f1, f2, g0 / gn, g1 / gn, 1.0 / gn)
        if not ok:
            continue
        tau = range_error(T_ref_cur, f0, f1, f2, z, px_error_angle)
        tau_inv = 0.5 * (1.0 / max(z - tau, 1e-7) - 1.0 / (z + tau))
        if not (np.isfinite(tau_inv) and tau_inv > 0):
            continue
        mu[i], sigma2[i], a[i], b[i] = update_seed(mu[i], sigma2[i], a[i], b[i], z_range[i], 1.0 / z,
                                                    tau_inv * tau_inv, outlier_model)
        n_upd[i] += 1
        n_updated += 1
    return n_searched, n_found, n_updated
